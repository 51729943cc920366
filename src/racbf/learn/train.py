"""Training γ with PyTorch Lightning (paper Sec. IV-B/C, V-B) and the run directory it writes.

``RUN/`` layout::

    config.yaml           the full TrainConfig used (written once every option, the data and
                          the hardware settings are checked; --resume reads it back)
    data.json             fingerprint of the training data (--resume must get the same data)
    checkpoints/last.ckpt Lightning checkpoint after every epoch (resume after a kill; a
                          link to the newest ``epoch=E-step=S.ckpt``, see
                          :mod:`racbf.learn.resume`)
    logs/csv/...          CSVLogger metrics          logs/tensorboard/...  TensorBoard events
    model.pt              tensors-only state dict of the network (written at the end)
    model.pt.sha256       its SHA-256 (``sha256sum`` format), checked on every load
                          (:mod:`racbf.learn.checkpoint`)
    metrics.json          held-out constraint violation rates (Table 1, row 1) and losses,
                          overall, per source and per agent-type pair
                          (:mod:`racbf.learn.heldout`), and the held-out recordings

model.pt and metrics.json are written atomically after training, so an interrupted run leaves
neither; the checkpoint lets ``--resume`` continue it. A loss that turns NaN or infinite stops
the run with a RacbfError and no model.pt. With a fixed seed, shuffling, weights and the split
are reproducible and so are the metrics (CPU, ``deterministic=True``) and the bytes of model.pt.
"""

from __future__ import annotations

import json
import shutil
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Literal

import lightning as L
import numpy as np
import torch
from lightning.fabric.utilities.exceptions import MisconfigurationException

from racbf import atomic
from racbf.config import config_to_yaml, replace_from_mapping
from racbf.data.scene import Scene
from racbf.data.windows import recording_id
from racbf.errors import RacbfError
from racbf.learn.checkpoint import first_non_finite, save_state_dict
from racbf.learn.config import TrainConfig, load_train_config
from racbf.learn.dataset import (
    EpochSampler,
    PairSamples,
    StepDataset,
    build_samples,
    check_finite_samples,
    data_fingerprint,
    validation_split,
)
from racbf.learn.heldout import crossing_roles, following_roles, grouped_figures, type_pair
from racbf.learn.loss import responsibility_loss, violation_counts
from racbf.learn.model import GammaNet, ModelConfig
from racbf.learn.resume import (
    CHECKPOINTS,
    RunCheckpoint,
    check_fits,
    latest_checkpoint,
    point_last_at,
    reached_epochs,
)

COUNT_KEYS = ("learned", "even_split", "worst_case", "sum_negative", "constraints")
DATA_RECORD = "data.json"


class TrainingDiverged(RacbfError):
    """A training or validation loss turned NaN or infinite."""


class GammaModule(L.LightningModule):
    """The γ network with the loss of :mod:`racbf.learn.loss` and validation violation rates."""

    def __init__(self, config: TrainConfig):
        super().__init__()
        self.config = config
        self.net = GammaNet(config.model, len(config.raster.channels))
        self._val_counts: dict[str, torch.Tensor] = {}

    def forward(self, batch: dict) -> tuple[torch.Tensor, torch.Tensor]:
        return self.net(
            batch["rasters"],
            batch["raster_i"],
            batch["raster_j"],
            batch["features_i"],
            batch["features_j"],
        )

    def _loss(self, batch: dict, stage: str) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        s_i, s_j = self.net.pair_scores(
            batch["rasters"],
            batch["raster_i"],
            batch["raster_j"],
            batch["features_i"],
            batch["features_j"],
        )
        gamma_i, gamma_j = self.net.allocate(s_i, s_j)
        terms = responsibility_loss(
            gamma_i, gamma_j, batch["c_i"], batch["c_j"], self.config.loss, penalised_sum=s_i + s_j
        )
        n = int(batch["c_i"].shape[0])
        for name in ("total", "constraint", "sum", "likelihood", "norm"):
            self.log(
                f"{stage}/{name}",
                getattr(terms, name),
                batch_size=n,
                prog_bar=name == "total",
                sync_dist=True,
                on_epoch=True,
                on_step=stage == "train" and name == "total",
            )
        return terms.total, gamma_i, gamma_j

    def _check_finite(self, loss: torch.Tensor, stage: str) -> None:
        """Stop the run at the first non-finite loss, on every rank at once (a DDP rank that
        raised alone would leave the others waiting in the next all-reduce)."""
        value = loss.detach()
        finite = bool(torch.isfinite(value))
        if self.trainer.strategy.reduce_boolean_decision(not finite, all=False):
            shown = f"{float(value):g}" if not finite else "non-finite on another rank"
            raise TrainingDiverged(
                f"training diverged at epoch {self.current_epoch} step "
                f"{self.global_step}: {stage} loss is {shown}"
            )

    def training_step(self, batch: dict, batch_idx: int) -> torch.Tensor:
        loss = self._loss(batch, "train")[0]
        self._check_finite(loss, "training")
        return loss

    def on_validation_epoch_start(self) -> None:
        self._val_counts = {k: torch.zeros((), device=self.device) for k in COUNT_KEYS}

    def validation_step(self, batch: dict, batch_idx: int) -> None:
        loss, gamma_i, gamma_j = self._loss(batch, "val")
        self._check_finite(loss, "validation")
        counts = violation_counts(
            gamma_i, gamma_j, batch["c_i"], batch["c_j"], batch["worst_i"], batch["worst_j"]
        )
        for key, value in counts.items():
            self._val_counts[key] = self._val_counts[key] + value

    def on_validation_epoch_end(self) -> None:
        total = {
            k: self.trainer.strategy.reduce(v.float(), reduce_op="sum")
            for k, v in self._val_counts.items()
        }
        n = total["constraints"].clamp(min=1)
        for key in ("learned", "even_split", "worst_case"):
            self.log(f"val/violation_{key}", total[key] / n, sync_dist=True)  # equal on all ranks

    def configure_optimizers(self):
        return torch.optim.Adam(
            self.parameters(), lr=self.config.learning_rate, weight_decay=self.config.weight_decay
        )


def make_loader(
    samples: PairSamples, scenes: Sequence[Scene], config: TrainConfig, shuffle: bool
) -> torch.utils.data.DataLoader:
    """DataLoader of (scene, step) groups, ``steps_per_batch`` per batch."""
    raster = config.raster if config.model.encoder != "none" else None
    dataset = StepDataset(samples, scenes, raster, config.raster_cache_mb)
    return torch.utils.data.DataLoader(
        dataset,
        batch_size=config.steps_per_batch,
        sampler=EpochSampler(len(dataset), config.seed, shuffle),
        collate_fn=dataset.collate,
        num_workers=config.num_workers,
        persistent_workers=config.num_workers > 0,
    )


@torch.no_grad()
def predict(
    net: GammaNet, loader: torch.utils.data.DataLoader
) -> tuple[torch.Tensor, torch.Tensor]:
    """(γ_i, γ_j) ``[P]`` of every sample of ``loader``'s dataset, in the samples' order."""
    was_training = net.training
    net.eval()
    n = len(loader.dataset.samples)  # type: ignore[attr-defined]
    gamma_i = torch.full((n,), float("nan"))
    gamma_j = torch.full((n,), float("nan"))
    for batch in loader:
        g_i, g_j = net(
            batch["rasters"],
            batch["raster_i"],
            batch["raster_j"],
            batch["features_i"],
            batch["features_j"],
        )
        gamma_i[batch["index"]], gamma_j[batch["index"]] = g_i.float().cpu(), g_j.float().cpu()
    net.train(was_training)
    return gamma_i, gamma_j


def evaluate(
    net: GammaNet, loader: torch.utils.data.DataLoader
) -> dict[str, float | dict[str, float]]:
    """Violation rates (Table 1 row 1), share of pairs with Σγ < 0 and mean γ over ``loader``."""
    gamma_i, gamma_j = predict(net, loader)
    return _summary(loader.dataset.samples, gamma_i, gamma_j)  # type: ignore[attr-defined]


def _summary(samples: PairSamples, gamma_i: torch.Tensor, gamma_j: torch.Tensor) -> dict:
    found = violation_counts(
        gamma_i, gamma_j, samples.c_i, samples.c_j, samples.worst_i, samples.worst_j
    )
    counts = {k: int(found[k]) for k in COUNT_KEYS}
    n, pairs = max(counts["constraints"], 1), len(samples)
    return {
        "violation": {k: counts[k] / n for k in ("learned", "even_split", "worst_case")},
        "sum_gamma_negative": counts["sum_negative"] / max(pairs, 1),
        "mean_gamma": float((gamma_i + gamma_j).sum()) / max(2 * pairs, 1),
        "constraints": counts["constraints"],
    }


def heldout_figures(
    samples: PairSamples,
    gamma_i: torch.Tensor,
    gamma_j: torch.Tensor,
    scenes: Sequence[Scene],
    sources: Sequence[str],
    model: ModelConfig,
) -> dict[str, dict]:
    """:func:`racbf.learn.heldout.group_figures` of ``samples`` overall (``"overall"``), per
    source (``"per_source"``) and per agent-type pair (``"per_type_pair"``)."""
    following, i_follows = following_roles(samples.features_i, samples.features_j, model)
    args = (
        gamma_i,
        gamma_j,
        samples.c_i,
        samples.c_j,
        samples.worst_i,
        samples.worst_j,
        following,
        i_follows,
        *crossing_roles(samples.features_i, samples.features_j, model),
    )
    scene_of = samples.scene.tolist()
    types = [
        type_pair(scenes[s].agent_types[i], scenes[s].agent_types[j])
        for s, i, j in zip(
            scene_of, samples.agent_i.tolist(), samples.agent_j.tolist(), strict=True
        )
    ]
    return {
        "overall": grouped_figures(["all"] * len(samples), *args).get("all", {}),
        "per_source": grouped_figures([sources[s] for s in scene_of], *args),
        "per_type_pair": grouped_figures(types, *args),
    }


def evaluate_run(
    run: str | Path,
    scenes: Sequence[Scene],
    rows: Sequence[np.ndarray],
    sources: Sequence[str] | None = None,
) -> dict[str, dict]:
    """:func:`heldout_figures` of the trained run ``run`` (its config.yaml and model.pt) on
    every pair ``rows[k]`` of ``scenes[k]`` (of the steps the run's ``step_stride`` keeps),
    e.g. scenes of a source it never saw."""
    from racbf.learn.checkpoint import load_state_dict

    run = Path(run)
    config = load_train_config(run / "config.yaml")
    net = load_state_dict(GammaNet(config.model, len(config.raster.channels)), run / "model.pt")
    rows = [strided(r, config.step_stride) for r in rows]
    samples = build_samples(scenes, rows, config.model, config.barrier, config.loss.alpha)
    check_finite_samples(samples, scenes)
    loader = make_loader(samples, scenes, config, False)
    gamma_i, gamma_j = predict(net, loader)
    sources = [str(s) for s in sources] if sources is not None else ["all"] * len(scenes)
    return heldout_figures(samples, gamma_i, gamma_j, scenes, sources, config.model)


def plan_run(
    out: Path, config: TrainConfig, resume: bool, overrides: dict, fingerprint: str
) -> tuple[TrainConfig, tuple[Path, dict] | None]:
    """Check ``out`` for a new run or a resume and return the config to train with (the saved
    one when resuming, with ``overrides`` applied) and, when resuming, the checkpoint to
    resume from and its contents (:func:`racbf.learn.resume.latest_checkpoint`). Reads only:
    nothing is written here."""
    if out.exists() and not out.is_dir():
        raise RacbfError(f"{out}: exists and is not a directory")
    if resume:
        latest = latest_checkpoint(out)
        if latest is None:
            raise RacbfError(f"{out}: nothing to resume (no checkpoint in {CHECKPOINTS}/)")
        config = _override(load_train_config(out / "config.yaml"), overrides)
        recorded = _recorded_fingerprint(out)
        if recorded != fingerprint:
            raise RacbfError(
                f"{out}: --resume with other data than the run was trained on "
                f"(data.json records {recorded}, the data given is {fingerprint})"
                "; pass the same --data or start a new run"
            )
        reached = reached_epochs(latest[1])
        if config.epochs < reached:
            raise RacbfError(
                f"{out}: the run's last checkpoint is from epoch {reached}; "
                f"--epochs {config.epochs} is fewer (pass --epochs ≥ {reached})"
            )
        return config, latest
    config = _override(config, overrides)
    if (out / "model.pt").exists():
        raise RacbfError(f"{out}: already holds a trained model (choose another --out)")
    if any((out / CHECKPOINTS).glob("*.ckpt")):
        raise RacbfError(f"{out}: holds an unfinished run (pass --resume to continue it)")
    if (out / "config.yaml").exists() and not _same_run(out, config, fingerprint):
        raise RacbfError(f"{out}: holds the config.yaml of another run (choose another --out)")
    return config, None


def _same_run(out: Path, config: TrainConfig, fingerprint: str) -> bool:
    """Whether ``out`` holds a run with this config and data that stopped before its first
    checkpoint: starting it again loses nothing."""
    try:
        return (
            load_train_config(out / "config.yaml") == config
            and _recorded_fingerprint(out) == fingerprint
        )
    except RacbfError:
        return False


def _recorded_fingerprint(out: Path) -> str:
    file = out / DATA_RECORD
    try:
        return str(json.loads(file.read_text())["fingerprint"])
    except FileNotFoundError as err:
        raise RacbfError(
            f"{file}: missing, so the run's training data cannot be checked; start a new run"
        ) from err
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise RacbfError(f"{file}: not a data record of `racbf train` ({err})") from err


def write_run_files(out: Path, config: TrainConfig, samples: PairSamples, fingerprint: str) -> None:
    """``config.yaml`` and ``data.json`` of the run (rewritten only when they change: a resume
    that raises the epochs or changes the hardware)."""
    out.mkdir(parents=True, exist_ok=True)
    text = config_to_yaml(config)
    if not (out / "config.yaml").is_file() or (out / "config.yaml").read_text() != text:
        atomic.write_text(out / "config.yaml", text)
    if not (out / DATA_RECORD).is_file():
        record = {
            "fingerprint": fingerprint,
            "scenes": int(torch.unique(samples.scene).numel()),
            "pair_samples": len(samples),
        }
        atomic.write_text(out / DATA_RECORD, json.dumps(record, indent=2) + "\n")


def _trainer(out: Path, config: TrainConfig, progress: bool, callbacks: list) -> L.Trainer:
    """The Lightning Trainer (touches no file yet); a hardware setting Lightning refuses is a
    RacbfError."""
    import logging

    from lightning.pytorch.callbacks import RichProgressBar
    from lightning.pytorch.loggers import CSVLogger, TensorBoardLogger

    # keep Lightning's banner lines (hardware summary, advertising tips) out of the output
    logging.getLogger("lightning.pytorch.utilities.rank_zero").setLevel(logging.WARNING)

    # Lightning writes last.ckpt only after a regular checkpoint: keep the newest one (top_k = 1
    # without a monitor) and link last.ckpt to it
    checkpoint = RunCheckpoint(
        dirpath=out / CHECKPOINTS,
        enable_version_counter=False,  # a name written again is the same epoch and step
        save_last="link",
        save_top_k=1,
        every_n_train_steps=config.checkpoint_every_steps or None,
        every_n_epochs=None if config.checkpoint_every_steps else 1,
    )
    bars = [RichProgressBar()] if progress else []
    # bitwise reproducible on CPU; CUDA lacks deterministic kernels for some backward passes
    # (adaptive average pooling), so there it only warns
    deterministic: bool | Literal["warn"] = True if config.accelerator == "cpu" else "warn"
    try:
        return L.Trainer(
            max_epochs=config.epochs,
            accelerator=config.accelerator,
            devices=config.devices,
            strategy=config.strategy,
            num_nodes=config.num_nodes,
            deterministic=deterministic,
            logger=[
                CSVLogger(out / "logs", name="csv"),
                TensorBoardLogger(out / "logs", name="tensorboard"),
            ],
            callbacks=[checkpoint, *bars, *callbacks],
            enable_progress_bar=progress,
            enable_model_summary=False,
            log_every_n_steps=1,
            num_sanity_val_steps=0,
        )
    except (MisconfigurationException, ValueError) as err:
        raise RacbfError(f"bad training option ({_hardware(config)}): {_one_line(err)}") from err


def fit(
    scenes: Sequence[Scene],
    rows: Sequence[np.ndarray],
    out: str | Path,
    config: TrainConfig | None = None,
    *,
    resume: bool = False,
    epochs: int | None = None,
    progress: bool = True,
    callbacks: Sequence = (),
    trainer_overrides: dict | None = None,
    sources: Sequence[str] | None = None,
    recordings: Sequence[str] | None = None,
) -> dict | None:
    """Train γ on the pairs ``rows[k]`` ``[P_k, 3]`` of ``scenes[k]`` and write ``out/``.

    Everything (options, run directory, data, Lightning's hardware settings) is checked before
    the first file is written, so a refused run leaves ``out`` as it was.

    Args:
        resume: continue the run in ``out`` from its newest checkpoint with its saved
            config (``epochs`` may raise the epoch count); the data must be the same
            (``out/data.json`` holds their fingerprint).
        epochs: overrides ``config.epochs``.
        trainer_overrides: TrainConfig fields that only choose hardware (accelerator, devices,
            strategy, num_nodes), applied to a resumed run's saved config too.
        progress: show the rich progress bar.
        callbacks: extra Lightning callbacks.
        sources: the source of each scene (e.g. ``summary.json``'s ``"source"``); the
            validation split holds out recordings of every source in proportion and
            metrics.json reports each source (default: all ``""``, reported as ``"all"``).
        recordings: the recording each scene was cut from, for scenes whose ids do not say
            it (e.g. CommonRoad benchmark ids that are overlapping parts of one recording);
            default: the scene id without its ``@start`` window suffix. Validation never
            splits a recording.
    Returns:
        The metrics written to ``out/metrics.json`` (None on the other ranks of a DDP run).
    Raises:
        RacbfError: a refused option, run directory or data, or a loss / weight that turned
            NaN or infinite during training (then no model.pt is written).
    """
    out = Path(out)
    if not scenes:
        raise RacbfError("no scenes to train on")
    fingerprint = data_fingerprint(scenes, rows)
    overrides = {**(trainer_overrides or {}), **({} if epochs is None else {"epochs": epochs})}
    config, latest = plan_run(out, config or TrainConfig(), resume, overrides, fingerprint)
    L.seed_everything(config.seed, workers=True, verbose=False)
    rows = [strided(r, config.step_stride) for r in rows]
    samples = build_samples(scenes, rows, config.model, config.barrier, config.loss.alpha)
    check_finite_samples(samples, scenes)
    sources = [str(s) for s in sources] if sources is not None else ["all"] * len(scenes)
    if len(sources) != len(scenes):
        raise ValueError(f"{len(sources)} sources for {len(scenes)} scenes")
    if recordings is not None and len(recordings) != len(scenes):
        raise ValueError(f"{len(recordings)} recordings for {len(scenes)} scenes")
    recording_of = (
        [str(r) for r in recordings]
        if recordings is not None
        else [recording_id(s.scene_id) for s in scenes]
    )
    recordings = [f"{src}:{rec}" for src, rec in zip(sources, recording_of, strict=True)]
    times = _sample_times(samples, scenes)
    train_idx, val_idx, split = validation_split(
        samples, config.val_fraction, config.seed, recordings, sources, times
    )
    if len(train_idx) == 0 or len(val_idx) == 0:
        raise RacbfError(
            f"too few interacting pairs ({len(samples)}) to hold out a validation split"
        )
    train_loader = make_loader(samples.subset(train_idx), scenes, config, True)
    val_loader = make_loader(samples.subset(val_idx), scenes, config, False)
    module = GammaModule(config)
    if latest is not None:
        check_fits(latest[0], latest[1], module)
    trainer = _trainer(out, config, progress, list(callbacks))
    created = not out.exists()
    write_run_files(out, config, samples, fingerprint)
    start = None if latest is None else point_last_at(out, latest[0])
    _train(trainer, module, train_loader, val_loader, out, start, created)
    if not trainer.is_global_zero:
        return None
    bad = first_non_finite(module.net.state_dict())
    if bad is not None:
        raise RacbfError(
            f"training diverged in the last step: weight {bad[0]} is {bad[1]}; {_kept(out)}"
        )
    val_samples = val_loader.dataset.samples  # type: ignore[attr-defined]
    gamma_i, gamma_j = predict(module.net.cpu(), val_loader)
    val = _summary(val_samples, gamma_i, gamma_j)
    metrics = _metrics(module.net, train_loader, val, config, split, trainer)
    metrics.update(
        {
            f"validation_{k}": v
            for k, v in heldout_figures(
                val_samples, gamma_i, gamma_j, scenes, sources, config.model
            ).items()
        }
    )
    metrics["validation_recordings"] = sorted(
        {recordings[s] for s in torch.unique(val_samples.scene).tolist()}
    )
    save_state_dict(module.net, out / "model.pt")
    atomic.write_text(out / "metrics.json", json.dumps(metrics, indent=2) + "\n")
    return metrics


def _train(
    trainer: L.Trainer,
    module: GammaModule,
    train_loader,
    val_loader,
    out: Path,
    start: Path | None,
    created: bool,
) -> None:
    """``trainer.fit`` (from the checkpoint ``start``, if any) with divergence and late
    configuration errors as RacbfError."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", ".*does not have many workers.*")
        warnings.filterwarnings("ignore", ".*LeafSpec.*")
        warnings.filterwarnings("ignore", ".*exists and is not empty.*")  # resuming
        try:
            trainer.fit(
                module,
                train_loader,
                val_loader,
                ckpt_path=start,
                weights_only=True,
            )
        except TrainingDiverged as err:
            raise RacbfError(f"{err}; {_kept(out)}") from None
        except MisconfigurationException as err:
            # raised while setting up, before any checkpoint: leave no run directory behind
            if created and not (out / "checkpoints").exists():
                shutil.rmtree(out, ignore_errors=True)
            raise RacbfError(
                f"bad training option ({_hardware(module.config)}): {_one_line(err)}"
            ) from err


def strided(rows: np.ndarray, stride: int) -> np.ndarray:
    """The pair rows ``[P, 3]`` (i, j, t) of the steps ``t % stride == 0``."""
    rows = np.asarray(rows, dtype=np.int64).reshape(-1, 3)
    return rows if stride == 1 else rows[rows[:, 2] % stride == 0]


def _sample_times(samples: PairSamples, scenes: Sequence[Scene]) -> torch.Tensor:
    """``[P]`` time of each sample on its recording's clock (windows keep the recording's)."""
    times = torch.zeros(len(samples), dtype=torch.float64)
    for s in torch.unique(samples.scene).tolist():
        mask = samples.scene == s
        clock = torch.as_tensor(np.asarray(scenes[s].timestamps, dtype=np.float64))
        times[mask] = clock[samples.t[mask]]
    return times


def _kept(out: Path) -> str:
    """What a diverged run leaves in ``out``, for its error message."""
    last = out / "checkpoints" / "last.ckpt"
    kept = "config.yaml, data.json and logs/"
    if last.exists():
        name = last.resolve().name if last.is_symlink() else last.name
        kept += (
            f" and checkpoints/{name} (saved before the divergence; resuming it would "
            "diverge again: lower learning_rate or check the data, and start a new run)"
        )
    return f"nothing else was saved (no model.pt, no metrics.json): {out} keeps {kept}"


HARDWARE_FIELDS = ("accelerator", "devices", "strategy", "num_nodes")


def _hardware(config: TrainConfig) -> str:
    return ", ".join(f"{k}={getattr(config, k)!r}" for k in HARDWARE_FIELDS)


def _override(config: TrainConfig, values: dict) -> TrainConfig:
    bad = sorted(set(values) - {*HARDWARE_FIELDS, "epochs"})
    if bad:
        raise ValueError(f"cannot override {bad}")
    shown = " ".join(f"{k}={v!r}" for k, v in values.items())
    return replace_from_mapping(config, values, f"bad training option {shown}")


def _one_line(err: Exception) -> str:
    return " ".join(str(err).split()) or type(err).__name__


def _metrics(
    net: GammaNet, train_loader, val: dict, config: TrainConfig, split: str, trainer: L.Trainer
) -> dict:
    """The contents of metrics.json (deterministic: no timings); ``val``: :func:`_summary` of
    the validation samples."""
    train = evaluate(net, train_loader)
    logged = {k: float(v) for k, v in trainer.callback_metrics.items() if k.endswith("total")}
    return {
        "validation_constraint_violation": val["violation"],
        "train_constraint_violation": train["violation"],
        "validation_sum_gamma_negative": val["sum_gamma_negative"],
        "validation_mean_gamma": val["mean_gamma"],
        "validation_constraints": val["constraints"],
        "train_constraints": train["constraints"],
        "split": split,
        "epochs": config.epochs,
        "losses": logged,
    }
