"""The training configuration: a typed dataclass with the paper's defaults, read from YAML.

``racbf train --config FILE`` reads FILE with :func:`racbf.config.load_config`; any key it leaves
out keeps its default. Sections ``model``, ``loss``, ``raster``, ``barrier`` map to
:class:`ModelConfig`, :class:`LossConfig`, :class:`racbf.data.raster.RasterConfig` and
:class:`racbf.barrier.BarrierConfig`; the other keys are the fields of :class:`TrainConfig`. An
unknown key, a value of the wrong type, a non-finite number or an out-of-range value is a
:class:`RacbfError` naming the file and the key. Every run writes the full configuration it used
to ``RUN/config.yaml``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from racbf.barrier import BarrierConfig
from racbf.config import config_from_mapping, config_to_yaml, load_config, validate_finite
from racbf.data.raster import RasterConfig
from racbf.errors import RacbfError
from racbf.learn.loss import LossConfig
from racbf.learn.model import ModelConfig

MAX_NUM_WORKERS = 64  # DataLoader workers of one process: beyond this, a typo, not a machine
#: the learning-rate schedules of :attr:`TrainConfig.lr_schedule`
LR_SCHEDULES = ("constant", "cosine")

# the generic loader used to live here; these names stay importable from this module
__all__ = [
    "LR_SCHEDULES",
    "MAX_NUM_WORKERS",
    "TrainConfig",
    "config_from_mapping",
    "config_to_yaml",
    "every_user_data",
    "export_train_config",
    "load_train_config",
    "preset_for",
]


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run depends on.

    Attributes:
        model, loss, raster, barrier: see their classes (raster unused with ``encoder: none``).
        epochs: training epochs (4, with ``step_stride`` 5 and 8 groups per batch: ≈ 2–5 min
            on the whole shared real corpus on 2 cores; the defaults were chosen there).
        steps_per_batch: (scene, step) groups per batch; a batch holds all of their pairs (on
            the shared real corpus ≈ 600 pairs; γ needs a few thousand optimizer steps to
            climb to the data's envelope, so keep batches small on small data).
        learning_rate, weight_decay: Adam settings.
        lr_schedule: ``"constant"`` (Adam at ``learning_rate`` throughout) or
            ``"cosine"``: the rate falls from ``learning_rate`` along a half cosine,
            ``learning_rate · (1 + cos(π e / epochs)) / 2`` in epoch e = 0 … epochs − 1
            (:class:`torch.optim.lr_scheduler.CosineAnnealingLR`, stepped per epoch), so
            that the last epochs take small steps and the weights that are kept do not
            depend on where one last large step landed.
        seed: seeds weights, shuffling and the validation split.
        weight_seed: seeds the initial weights (and Lightning's global random state) in place
            of ``seed``, so that runs with the same split and data order can start from other
            weights (None: ``seed``).
        val_fraction: held-out share of scenes (of the time span when there is one scene).
        num_workers: DataLoader worker processes (rasters are rendered in them), at most
            :data:`MAX_NUM_WORKERS`.
        raster_cache_mb: rendered rasters kept (uint8) for later epochs, MiB per process.
        shuffle_buffer_groups: (scene, step) groups the training stream's shuffle buffer holds
            (:mod:`racbf.learn.stream`; ≈ 11 KiB each with the default features): memory is
            bounded by it, and an epoch is a uniform permutation of up to this many groups
            (the shared real corpus at ``step_stride`` 5 has ≈ 2,500).
        accelerator, devices, strategy, num_nodes: Lightning Trainer settings (CPU by default).
        checkpoint_every_steps: also checkpoint every this many optimizer steps (0: per epoch).
        step_stride: train and validate on the pairs of every ``step_stride``-th step of each
            scene only (steps ``t`` with ``t % step_stride == 0``): neighbouring steps of a
            10 Hz log are near duplicates, and rendering their rasters is most of the cost of
            training a raster model on CPU (1: every step; default 5, every 0.5 s).
        balance_power: β of class-balanced pairs: each training pair's loss terms weigh
            w_g ∝ n_g^−β, n_g the training pairs of its agent-type pair g (the groups of
            ``metrics.json``'s ``validation_per_type_pair``), with mean weight 1
            (:func:`racbf.learn.loss.balance_weights`). 0: every pair weighs the same (the
            paper); 1: every type pair contributes equally; in between, a capped ratio.
        min_type_pair_samples: with type features, a type pair with fewer training pairs
            gets no learned γ: both agents' γ ≡ 0, the even split
            (:attr:`racbf.learn.model.GammaNet.type_pairs`). None: ⌈λ1/λ3⌉
            (:meth:`type_pair_minimum`), the fewest samples whose λ3/λ1 quantile of c, where
            the loss puts γ, lies above the smallest of them; below it γ can only learn that
            smallest value, or carry another type pair's level over.
    """

    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    raster: RasterConfig = field(default_factory=RasterConfig)
    barrier: BarrierConfig = field(default_factory=BarrierConfig)
    epochs: int = 4
    steps_per_batch: int = 8
    learning_rate: float = 1e-3
    weight_decay: float = 0.0
    lr_schedule: str = "constant"
    seed: int = 0
    weight_seed: int | None = None
    val_fraction: float = 0.2
    num_workers: int = 0
    raster_cache_mb: float = 2048.0
    shuffle_buffer_groups: int = 4096
    accelerator: str = "cpu"
    devices: int = 1
    strategy: str = "auto"
    num_nodes: int = 1
    checkpoint_every_steps: int = 0
    step_stride: int = 5
    balance_power: float = 0.0
    min_type_pair_samples: int | None = None

    def __post_init__(self) -> None:
        validate_finite(self)
        for name in (
            "epochs",
            "steps_per_batch",
            "devices",
            "num_nodes",
            "step_stride",
            "shuffle_buffer_groups",
        ):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be ≥ 1, got {getattr(self, name)}")
        for name in ("num_workers", "checkpoint_every_steps"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be ≥ 0, got {getattr(self, name)}")
        if self.num_workers > MAX_NUM_WORKERS:
            raise ValueError(
                f"num_workers must be ≤ {MAX_NUM_WORKERS} (DataLoader worker processes), "
                f"got {self.num_workers}"
            )
        if not 0.0 < self.val_fraction < 1.0:
            raise ValueError(f"val_fraction must lie in (0, 1), got {self.val_fraction}")
        if not self.learning_rate > 0:
            raise ValueError(f"learning_rate must be > 0, got {self.learning_rate}")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(
                f"lr_schedule must be one of {list(LR_SCHEDULES)}, got {self.lr_schedule!r}"
            )
        if not 0.0 <= self.balance_power <= 1.0:
            raise ValueError(f"balance_power must lie in [0, 1], got {self.balance_power}")
        if self.min_type_pair_samples is not None and self.min_type_pair_samples < 0:
            raise ValueError(f"min_type_pair_samples must be ≥ 0, got {self.min_type_pair_samples}")
        if self.weight_decay < 0 or self.raster_cache_mb < 0:
            raise ValueError("weight_decay and raster_cache_mb must be ≥ 0")
        if not (self.accelerator and self.strategy):
            raise ValueError("accelerator and strategy must be non-empty names")

    def type_pair_minimum(self) -> int:
        """The training pairs a type pair needs for a learned γ: ``min_type_pair_samples``,
        or ⌈λ1/λ3⌉ when it is None (1 when λ3 = 0: γ is then not pushed into c at all)."""
        if self.min_type_pair_samples is not None:
            return self.min_type_pair_samples
        if self.loss.lambda3 <= 0:
            return 1
        return math.ceil(self.loss.lambda1 / self.loss.lambda3 - 1e-9)

    @classmethod
    def paper(cls) -> TrainConfig:
        """The paper's preset: ResNet-18 on the 224 px, 0.5 m/px raster, the paper's state
        features only and its λ3 = 0.01."""
        return cls(
            model=ModelConfig(encoder="resnet18", lane_features=False),
            raster=RasterConfig.paper(),
            loss=LossConfig(lambda3=0.01),
        )

    @classmethod
    def every_user(cls) -> TrainConfig:
        """The preset for corpora of every road user at any relative heading (prepared with
        ``--all-types`` or a θ_max above the paper's 100°): γ also sees the agents' types
        (:data:`racbf.learn.model.TYPE_FEATURES`) and learns only the type pairs training
        has ``type_pair_minimum()`` pairs of; the loss adds the paper's norm term at
        λ0 = 2 λ3 = 0.005, where its pull on a γ of the batch's root-mean-square size equals
        λ3's push, and training runs 12 epochs with the learning rate falling along a half
        cosine (``lr_schedule: cosine``). Without the norm term γ is not identified where
        both agents' constraints hold with room to spare, and how far it climbs there
        depended on the initial weights as much as on the data; the norm term picks the
        smallest γ the data support. At a constant rate the kept weights still moved with
        where the last large step of the last epoch landed; the falling rate ends training
        on small steps. γ is bounded by each agent's even share of the pair's CBF budget
        (``gamma_bound: even_share``, :func:`racbf.constraints.bounded_gamma`): an absolute
        γ learned on moving pairs would otherwise exceed the few hundredths of budget that
        two stopped agents have. Chosen by held-out, leave-one-source-out and
        initial-weight figures on the shared real corpus (docs/results.md, "Every road user
        at any heading"). ``racbf train`` without ``--config`` uses it on such data
        (:func:`preset_for`)."""
        return cls(
            model=ModelConfig(type_features=True, gamma_bound="even_share"),
            loss=LossConfig(lambda0=0.005),
            epochs=12,
            lr_schedule="cosine",
        )


#: θ_max of the paper's vehicle pairs, deg: prepared data beyond it get the every-user preset
PAPER_THETA_MAX_DEG = 100.0


def every_user_data(pairs_options: dict) -> bool:
    """Whether a prepared corpus's ``summary.json`` ``pairs_options`` (:func:`racbf.data.pairs`
    keywords) let in pairs beyond the paper's: other road users than vehicles, or relative
    headings above :data:`PAPER_THETA_MAX_DEG`."""
    theta = float(pairs_options.get("theta_max_deg", PAPER_THETA_MAX_DEG))
    return not pairs_options.get("vehicles_only", True) or theta > PAPER_THETA_MAX_DEG


def preset_for(pairs_options: list[dict]) -> TrainConfig:
    """The default configuration for prepared corpora with these ``pairs_options``:
    :meth:`TrainConfig.every_user` when any of them is :func:`every_user_data`, else
    :class:`TrainConfig`'s defaults (vehicle pairs within the paper's θ_max)."""
    if any(every_user_data(options) for options in pairs_options):
        return TrainConfig.every_user()
    return TrainConfig()


def load_train_config(path: str | Path) -> TrainConfig:
    """Read a YAML training configuration (see the module docstring)."""
    return load_config(TrainConfig, path)


def export_train_config(manifest: dict, source: str | Path) -> TrainConfig:
    """The training configuration under ``"train"`` of a ``racbf export`` manifest (read by
    :func:`racbf.gamma.read_manifest`), checked against its feature spec; RacbfError naming
    ``source``."""
    from racbf.learn.model import feature_names

    if "train" not in manifest:
        raise RacbfError(f"{source}: missing key 'train'")
    config = config_from_mapping(TrainConfig, manifest["train"], str(source), "train.")
    validate_finite(config, str(source))
    spec, model = manifest["features"], config.model
    if (spec.names, spec.position_scale, spec.speed_scale, spec.encoder, spec.gamma_bound) != (
        feature_names(model),
        model.position_scale,
        model.speed_scale,
        model.encoder,
        model.gamma_bound,
    ):
        raise RacbfError(f"{source}: 'features' do not match the model of 'train'")
    return config
