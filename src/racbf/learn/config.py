"""The training configuration: a typed dataclass with the paper's defaults, read from YAML.

``racbf train --config FILE`` reads FILE with ``yaml.safe_load``; any key it leaves out keeps its
default. Sections ``model``, ``loss``, ``raster``, ``barrier`` map to :class:`ModelConfig`,
:class:`LossConfig`, :class:`racbf.data.raster.RasterConfig` and
:class:`racbf.barrier.BarrierConfig`; the other keys are the fields of :class:`TrainConfig`. An
unknown key or a value of the wrong type is a :class:`RacbfError` naming the file and the key.
Every run writes the full configuration it used to ``RUN/config.yaml``.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from racbf.barrier import BarrierConfig
from racbf.data.raster import RasterConfig
from racbf.errors import RacbfError
from racbf.learn.loss import LossConfig
from racbf.learn.model import ModelConfig


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run depends on.

    Attributes:
        model, loss, raster, barrier: see their classes (raster unused with ``encoder: none``).
        epochs: training epochs.
        steps_per_batch: (scene, step) groups per batch; a batch holds all of their pairs (on
            the AV2 sensor log, 4 groups ≈ 300 pairs and 31 optimizer steps per epoch: γ needs
            a few thousand steps to climb to the data's envelope, so keep batches small).
        learning_rate, weight_decay: Adam settings.
        seed: seeds weights, shuffling and the validation split.
        val_fraction: held-out share of scenes (of the time span when there is one scene).
        num_workers: DataLoader worker processes (rasters are rendered in them).
        raster_cache_mb: rendered rasters kept (uint8) for later epochs, MiB per process.
        accelerator, devices, strategy, num_nodes: Lightning Trainer settings (CPU by default).
        checkpoint_every_steps: also checkpoint every this many optimizer steps (0: per epoch).
    """

    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    raster: RasterConfig = field(default_factory=RasterConfig)
    barrier: BarrierConfig = field(default_factory=BarrierConfig)
    epochs: int = 20
    steps_per_batch: int = 4
    learning_rate: float = 1e-3
    weight_decay: float = 0.0
    seed: int = 0
    val_fraction: float = 0.2
    num_workers: int = 0
    raster_cache_mb: float = 2048.0
    accelerator: str = "cpu"
    devices: int = 1
    strategy: str = "auto"
    num_nodes: int = 1
    checkpoint_every_steps: int = 0

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.steps_per_batch < 1 or self.devices < 1 or self.num_nodes < 1:
            raise ValueError("epochs, steps_per_batch, devices and num_nodes must be ≥ 1")
        if not 0.0 < self.val_fraction < 1.0:
            raise ValueError("val_fraction must lie in (0, 1)")
        if self.learning_rate <= 0 or self.weight_decay < 0 or self.num_workers < 0:
            raise ValueError("learning_rate must be > 0, weight_decay and num_workers ≥ 0")

    @classmethod
    def paper(cls) -> TrainConfig:
        """The paper's preset: ResNet-18 on the 224 px, 0.5 m/px raster."""
        return cls(model=ModelConfig(encoder="resnet18"), raster=RasterConfig.paper())


def load_train_config(path: str | Path) -> TrainConfig:
    """Read a YAML training configuration (see the module docstring)."""
    try:
        data = yaml.safe_load(Path(path).read_text())
    except FileNotFoundError as err:
        raise RacbfError(f"{path}: config file not found") from err
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as err:
        reason = " ".join(str(err).split())
        raise RacbfError(f"{path}: not a readable YAML file ({reason})") from err
    return config_from_mapping(TrainConfig, {} if data is None else data, str(path))


def config_from_mapping(cls: type, data: object, source: str, prefix: str = ""):
    """Build dataclass ``cls`` from a YAML mapping, checking keys and types."""
    if not isinstance(data, dict):
        raise RacbfError(f"{source}: {prefix.rstrip('.') or 'top level'}: expected a mapping")
    hints = typing.get_type_hints(cls)
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(str(k) for k in data if k not in known)
    if unknown:
        raise RacbfError(f"{source}: unknown key '{prefix}{unknown[0]}' "
                         f"(known: {', '.join(sorted(known))})")
    values = {k: _convert(hints[k], v, source, f"{prefix}{k}") for k, v in data.items()}
    try:
        return cls(**values)
    except (ValueError, TypeError) as err:
        raise RacbfError(f"{source}: {prefix.rstrip('.') or 'config'}: {err}") from err


def _convert(kind, value, source: str, key: str):
    """``value`` as type ``kind`` (int, float, str, bool, tuple[...], nested dataclass)."""
    if dataclasses.is_dataclass(kind):
        return config_from_mapping(kind, value, source, f"{key}.")
    origin = typing.get_origin(kind)
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise RacbfError(f"{source}: '{key}': expected a list, got {value!r}")
        args = typing.get_args(kind)
        items = args[:1] * len(value) if args[-1] is Ellipsis else args
        if len(items) != len(value):
            raise RacbfError(f"{source}: '{key}': expected {len(items)} values, got {len(value)}")
        return tuple(_convert(a, v, source, key) for a, v in zip(items, value, strict=True))
    if origin in (typing.Union, types.UnionType):
        raise RacbfError(f"{source}: '{key}': this key cannot be set from a file")
    ok = {bool: isinstance(value, bool), str: isinstance(value, str),
          int: isinstance(value, int) and not isinstance(value, bool),
          float: isinstance(value, int | float) and not isinstance(value, bool)}
    if not ok.get(kind, False):
        raise RacbfError(f"{source}: '{key}': expected {kind.__name__}, got {value!r}")
    return kind(value)


def config_to_yaml(config: TrainConfig) -> str:
    """The full configuration as YAML (tuples as lists), readable by :func:`load_train_config`."""
    def plain(value):
        if isinstance(value, dict):
            return {k: plain(v) for k, v in value.items()}
        if isinstance(value, list | tuple):
            return [plain(v) for v in value]
        return value

    return yaml.safe_dump(plain(dataclasses.asdict(config)), sort_keys=False)
