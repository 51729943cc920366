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
import math
import shutil
import tempfile
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Literal

import lightning as L
import numpy as np
import torch
from lightning.fabric.utilities.exceptions import MisconfigurationException

from racbf import atomic
from racbf.config import config_to_yaml, replace_from_mapping
from racbf.constraints import bounded_gamma
from racbf.data.scene import Scene
from racbf.errors import RacbfError
from racbf.learn.checkpoint import first_non_finite, save_state_dict
from racbf.learn.config import TrainConfig, load_train_config
from racbf.learn.corpus import TrainingData, prepared_data, prepared_fingerprint, scene_data
from racbf.learn.dataset import Split, data_fingerprint, validation_split
from racbf.learn.heldout import (
    add_counts,
    crossing_roles,
    figures_of_counts,
    following_roles,
    group_counts,
    type_pair,
)
from racbf.learn.loss import balance_weights, responsibility_loss, violation_counts
from racbf.learn.model import TYPE_GROUPS, GammaNet
from racbf.learn.resume import (
    CHECKPOINTS,
    RunCheckpoint,
    check_fits,
    latest_checkpoint,
    point_last_at,
    reached_epochs,
)
from racbf.learn.signals import StepBoundarySignals
from racbf.learn.stream import PairStream, stream_loader

COUNT_KEYS = ("learned", "even_split", "worst_case", "sum_negative", "constraints")
DATA_RECORD = "data.json"


class TrainingDiverged(RacbfError):
    """A training or validation loss turned NaN or infinite."""


class GammaModule(L.LightningModule):
    """The γ network with the loss of :mod:`racbf.learn.loss` and validation violation rates."""

    def __init__(self, config: TrainConfig, pair_weights: torch.Tensor | None = None):
        """``pair_weights [T·T]``: the loss weight of a pair whose agents have type codes
        (a, b), at index a·T + b (:func:`pair_weight_table`); None: every pair weighs 1."""
        super().__init__()
        self.config = config
        self.net = GammaNet(config.model, len(config.raster.channels))
        self._val_counts: dict[str, torch.Tensor] = {}
        self.pair_weights: torch.Tensor | None
        # not a checkpointed tensor: rebuilt from the data's counts on every (resumed) run
        self.register_buffer("pair_weights", pair_weights, persistent=False)
        self._types = 0 if pair_weights is None else math.isqrt(pair_weights.numel())

    def _weights(self, batch: dict) -> torch.Tensor | None:
        """``[B]`` loss weights of a batch's pairs (None: unweighted)."""
        if self.pair_weights is None:
            return None
        return self.pair_weights[batch["type_i"] * self._types + batch["type_j"]]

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
        gamma_i, gamma_j = self.net.gate(*self.net.allocate(s_i, s_j), batch["features_i"])
        share = batch["share"] if self.config.model.gamma_bound == "even_share" else None
        terms = responsibility_loss(
            gamma_i,
            gamma_j,
            batch["c_i"],
            batch["c_j"],
            self.config.loss,
            penalised_sum=s_i + s_j,
            weight=self._weights(batch),
            share=share,
        )
        if share is not None:  # the γ that is used, for the validation counts
            gamma_i, gamma_j = bounded_gamma(gamma_i, share), bounded_gamma(gamma_j, share)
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
        keys = (*COUNT_KEYS, "non_finite")
        self._val_counts = {k: torch.zeros((), device=self.device) for k in keys}

    def validation_step(self, batch: dict, batch_idx: int) -> None:
        loss, gamma_i, gamma_j = self._loss(batch, "val")
        # checked at the epoch's end: ranks may hold different numbers of validation batches,
        # so no collective runs per step
        self._val_counts["non_finite"] = self._val_counts["non_finite"] + (
            ~torch.isfinite(loss.detach())
        ).to(self._val_counts["non_finite"].dtype)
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
        if float(total["non_finite"]) > 0:
            raise TrainingDiverged(
                f"training diverged at epoch {self.current_epoch} step "
                f"{self.global_step}: validation loss is not finite in "
                f"{int(total['non_finite'])} batch(es)"
            )
        n = total["constraints"].clamp(min=1)
        for key in ("learned", "even_split", "worst_case"):
            self.log(f"val/violation_{key}", total[key] / n, sync_dist=True)  # equal on all ranks

    def configure_optimizers(self):
        optimizer = torch.optim.Adam(
            self.parameters(), lr=self.config.learning_rate, weight_decay=self.config.weight_decay
        )
        if self.config.lr_schedule == "constant":
            return optimizer
        # "cosine": lr · (1 + cos(π e / epochs)) / 2 in epoch e (TrainConfig.lr_schedule)
        schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=self.config.epochs)
        return {
            "optimizer": optimizer,
            "lr_scheduler": {"scheduler": schedule, "interval": "epoch"},
        }


@torch.no_grad()
def score(net: GammaNet, stream: PairStream, types: Sequence[str], sources: Sequence[str]) -> dict:
    """Held-out counts (:func:`racbf.learn.heldout.group_counts`) of ``net`` over every batch
    of ``stream``: ``"overall"``, ``"per_source"`` (``sources[scene]``) and
    ``"per_type_pair"`` (of the agents' type names ``types[code]``), and ``"gamma_sum"``, the
    sum of every γ_i + γ_j."""
    was_training = net.training
    net.eval()
    model = net.config
    overall: dict[str, int] = {}
    per_source: dict[str, dict[str, int]] = {}
    per_type: dict[str, dict[str, int]] = {}
    gamma_sum = 0.0

    def pair_name(code: int) -> str:
        return type_pair(types[code // len(types)], types[code % len(types)])

    for batch in stream_loader(stream, 0):
        g_i, g_j = net(
            batch["rasters"],
            batch["raster_i"],
            batch["raster_j"],
            batch["features_i"],
            batch["features_j"],
        )
        g_i, g_j = g_i.float().cpu(), g_j.float().cpu()
        if model.gamma_bound == "even_share":
            g_i, g_j = bounded_gamma(g_i, batch["share"]), bounded_gamma(g_j, batch["share"])
        gamma_sum += float((g_i + g_j).sum())
        following, i_follows = following_roles(batch["features_i"], batch["features_j"], model)
        args = (g_i, g_j, batch["c_i"], batch["c_j"], batch["worst_i"], batch["worst_j"])
        crossing = crossing_roles(batch["features_i"], batch["features_j"], model)
        roles = (following, i_follows, *crossing)
        values = (*args, *roles)
        add_counts(overall, group_counts(*values))
        _add_by_label(per_source, _names(batch["scene"], lambda k: sources[k]), values)
        pair_codes = batch["type_i"] * len(types) + batch["type_j"]
        _add_by_label(per_type, _names(pair_codes, pair_name), values)
    net.train(was_training)
    return {
        "overall": overall,
        "per_source": dict(sorted(per_source.items())),
        "per_type_pair": dict(sorted(per_type.items())),
        "gamma_sum": gamma_sum,
    }


def type_pair_counts(stream: PairStream, types: Sequence[str]) -> dict[str, int]:
    """Samples of ``stream`` per unordered agent-type pair (:func:`racbf.learn.heldout.type_pair`
    of the type names ``types[code]``), in one pass over its shards; every type pair of
    ``types`` is a key, with 0 where there are none."""
    n = len(types)
    codes = np.zeros(n * n, dtype=np.int64)
    for group in stream.read_groups():
        codes += np.bincount(
            group["type_i"].astype(np.int64) * n + group["type_j"], minlength=n * n
        )
    counts = dict.fromkeys(sorted({type_pair(a, b) for a in types for b in types}), 0)
    for k in range(n * n):
        counts[type_pair(types[k // n], types[k % n])] += int(codes[k])
    return counts


def pair_weight_table(counts: dict[str, int], types: Sequence[str], power: float) -> torch.Tensor:
    """``[T·T]`` float32 loss weights by type codes (a, b) at a·T + b (T = ``len(types)``):
    :func:`racbf.learn.loss.balance_weights` with power ``power`` of the training samples
    ``counts`` per unordered type pair (:func:`type_pair_counts`), so that (a, b) and (b, a)
    share one class."""
    n, names = len(types), sorted(counts)
    class_of = np.array([names.index(type_pair(types[k // n], types[k % n])) for k in range(n * n)])
    weights = balance_weights(np.array([counts[name] for name in names], np.float64), power)
    return torch.from_numpy(weights[class_of].astype(np.float32))


def type_pair_table(counts: dict[str, int], minimum: int) -> torch.Tensor:
    """The ``[4, 4]`` :attr:`racbf.learn.model.GammaNet.type_pairs` table (rows and columns
    :data:`racbf.learn.model.TYPE_GROUPS`, the agent types of :data:`racbf.data.AGENT_TYPES`)
    of the training samples ``counts`` per unordered type pair (:func:`type_pair_counts`):
    1 where the type pair has at least ``minimum`` samples, else 0 (γ ≡ 0 there)."""
    table = torch.zeros(len(TYPE_GROUPS), len(TYPE_GROUPS))
    for a, first in enumerate(TYPE_GROUPS):
        for b, second in enumerate(TYPE_GROUPS):
            table[a, b] = float(counts.get(type_pair(first, second), 0) >= minimum)
    return table


def even_split_type_pairs(net: GammaNet) -> list[str]:
    """The type pairs whose γ ``net`` does not learn (0 in its ``type_pairs``), sorted."""
    if net.type_pairs is None:
        return []
    zero = (net.type_pairs == 0).nonzero().tolist()
    return sorted({type_pair(TYPE_GROUPS[a], TYPE_GROUPS[b]) for a, b in zero})


def _names(keys: torch.Tensor, name_of: Callable[[int], str]) -> np.ndarray:
    """``[B]`` names of the integer ``keys [B]`` (``name_of`` called once per distinct key)."""
    unique, inverse = torch.unique(keys, return_inverse=True)
    return np.array([name_of(int(k)) for k in unique], dtype=object)[inverse.numpy()]


def _add_by_label(table: dict, names: np.ndarray, values: tuple) -> None:
    """Add the :func:`racbf.learn.heldout.group_counts` of the samples of each name of
    ``names [B]`` (``values``: that function's ``[B]`` arguments) to ``table[name]``."""
    for name in sorted(set(names.tolist())):
        m = torch.from_numpy(names == name)
        add_counts(table.setdefault(name, {}), group_counts(*(x[m] for x in values)))


def heldout_figures(scored: dict) -> dict[str, dict]:
    """:func:`racbf.learn.heldout.figures_of_counts` of :func:`score`'s counts, overall,
    per source and per agent-type pair."""
    return {
        "overall": figures_of_counts(scored["overall"]) if scored["overall"] else {},
        "per_source": {k: figures_of_counts(v) for k, v in scored["per_source"].items()},
        "per_type_pair": {k: figures_of_counts(v) for k, v in scored["per_type_pair"].items()},
    }


def _summary(scored: dict) -> dict:
    """Violation rates (Table 1 row 1), share of pairs with Σγ < 0 and mean γ of
    :func:`score`'s counts."""
    counts = scored["overall"] or {k: 0 for k in (*COUNT_KEYS, "pairs")}
    n, pairs = max(counts["constraints"], 1), counts["pairs"]
    return {
        "violation": {k: counts[k] / n for k in ("learned", "even_split", "worst_case")},
        "sum_gamma_negative": counts["sum_negative"] / max(pairs, 1),
        "mean_gamma": scored["gamma_sum"] / max(2 * pairs, 1),
        "constraints": counts["constraints"],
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
    sources = [str(s) for s in sources] if sources is not None else ["all"] * len(scenes)
    with tempfile.TemporaryDirectory(prefix="racbf-samples-") as folder:
        data = scene_data(scenes, rows, sources, None, config, Path(folder))
        everything = Split("recording", frozenset(range(len(scenes))))
        stream = _stream(data, config, everything, held=True, shuffle=False, deal=False)
        return heldout_figures(score(net, stream, data.types, data.sources))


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


def write_run_files(
    out: Path, config: TrainConfig, scenes: int, pair_samples: int, fingerprint: str
) -> None:
    """``config.yaml`` and ``data.json`` of the run (rewritten only when they change: a resume
    that raises the epochs or changes the hardware)."""
    out.mkdir(parents=True, exist_ok=True)
    text = config_to_yaml(config)
    if not (out / "config.yaml").is_file() or (out / "config.yaml").read_text() != text:
        atomic.write_text(out / "config.yaml", text)
    if not (out / DATA_RECORD).is_file():
        record = {"fingerprint": fingerprint, "scenes": scenes, "pair_samples": pair_samples}
        atomic.write_text(out / DATA_RECORD, json.dumps(record, indent=2) + "\n")


def _trainer(
    out: Path, config: TrainConfig, progress: bool, callbacks: list, hardware: dict | None = None
) -> L.Trainer:
    """The Lightning Trainer (touches no file yet); a hardware setting Lightning refuses is a
    RacbfError. ``hardware``: Trainer arguments that replace the config's hardware settings
    (a Ray Train run's strategy and environment, :mod:`racbf.learn.distributed`)."""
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
            **{
                "accelerator": config.accelerator,
                "devices": config.devices,
                "strategy": config.strategy,
                "num_nodes": config.num_nodes,
                **(hardware or {}),
            },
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
    """Train γ on the pairs ``rows[k]`` ``[P_k, 3]`` of ``scenes[k]`` and write ``out/``
    (their samples are written to a temporary folder and streamed, as by
    :func:`fit_prepared`).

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
    sources = [str(s) for s in sources] if sources is not None else ["all"] * len(scenes)
    if len(sources) != len(scenes):
        raise ValueError(f"{len(sources)} sources for {len(scenes)} scenes")
    if recordings is not None and len(recordings) != len(scenes):
        raise ValueError(f"{len(recordings)} recordings for {len(scenes)} scenes")
    fingerprint = data_fingerprint(scenes, rows)
    overrides = {**(trainer_overrides or {}), **({} if epochs is None else {"epochs": epochs})}
    config, latest = plan_run(out, config or TrainConfig(), resume, overrides, fingerprint)
    with tempfile.TemporaryDirectory(prefix="racbf-samples-") as folder:
        data = scene_data(scenes, rows, sources, recordings, config, Path(folder))
        return train_data(data, out, config, latest, fingerprint, progress, callbacks)


def fit_prepared(
    folders: Sequence[Path],
    out: str | Path,
    config: TrainConfig | None = None,
    *,
    resume: bool = False,
    epochs: int | None = None,
    progress: bool = True,
    callbacks: Sequence = (),
    trainer_overrides: dict | None = None,
) -> dict | None:
    """:func:`fit` on the prepared directories ``folders``, streaming their sample shards
    (:func:`racbf.learn.corpus.prepared_data`): memory does not grow with the corpus."""
    out = Path(out)
    fingerprint = prepared_fingerprint(folders)
    overrides = {**(trainer_overrides or {}), **({} if epochs is None else {"epochs": epochs})}
    config, latest = plan_run(out, config or TrainConfig(), resume, overrides, fingerprint)
    parent = out.absolute().parent
    scratch_root = parent if parent.is_dir() else None  # samples of other settings: beside out
    with tempfile.TemporaryDirectory(prefix=f".{out.name}.samples-", dir=scratch_root) as folder:
        data = prepared_data(folders, config, Path(folder))
        return train_data(data, out, config, latest, fingerprint, progress, callbacks)


def _split(data: TrainingData, config: TrainConfig) -> tuple[Split, int, int]:
    """The validation split of ``data``, its scenes with samples and its samples."""
    rows = np.concatenate([p.samples.scene_rows for p in data.parts])
    spans = np.concatenate([p.samples.scene_span for p in data.parts])
    present = np.flatnonzero(rows > 0)
    span = (
        (float(spans[present, 0].min()), float(spans[present, 1].max()))
        if len(present)
        else (0.0, 0.0)
    )
    split = validation_split(
        present.tolist(), config.val_fraction, config.seed, data.recordings, data.sources, span
    )
    return split, len(present), int(rows.sum())


def _stream(
    data: TrainingData,
    config: TrainConfig,
    split: Split,
    held: bool,
    shuffle: bool,
    deal: bool = True,
) -> PairStream:
    raster = config.raster if config.model.encoder != "none" else None
    return PairStream(
        data.parts,
        split,
        held,
        config.steps_per_batch,
        config.seed,
        shuffle,
        config.shuffle_buffer_groups,
        deal=deal,
        num_workers=config.num_workers if deal else 0,
        raster=raster,
        scene_of=data.scene_of,
        cache_mb=config.raster_cache_mb,
    )


def train_data(
    data: TrainingData,
    out: Path,
    config: TrainConfig,
    latest: tuple[Path, dict] | None,
    fingerprint: str,
    progress: bool = True,
    callbacks: Sequence = (),
    hardware: dict | None = None,
    prepare: Callable[[L.Trainer], L.Trainer] | None = None,
) -> dict | None:
    """Train on ``data`` with ``config`` (checked by :func:`plan_run`) into ``out``; see
    :func:`fit`. ``hardware`` and ``prepare``: Trainer arguments replacing the config's
    hardware settings and a function applied to the Trainer (Ray Train's)."""
    weight_seed = config.seed if config.weight_seed is None else config.weight_seed
    L.seed_everything(weight_seed, workers=True, verbose=False)
    split, scenes, pair_samples = _split(data, config)
    train_stream = _stream(data, config, split, held=False, shuffle=True)
    val_stream = _stream(data, config, split, held=True, shuffle=False)
    if train_stream.groups == 0 or val_stream.groups == 0:
        raise RacbfError(
            f"too few interacting pairs ({pair_samples}) to hold out a validation split"
        )
    weights, counts = None, None
    if config.balance_power > 0 or config.model.type_features:
        counts = type_pair_counts(train_stream, data.types)
    if config.balance_power > 0 and counts is not None:
        weights = pair_weight_table(counts, data.types, config.balance_power)
    module = GammaModule(config, weights)
    if config.model.type_features and counts is not None:
        table = type_pair_table(counts, config.type_pair_minimum())
        module.net.type_pairs.copy_(table)  # type: ignore[union-attr]
    if latest is not None:
        check_fits(latest[0], latest[1], module)
    signals = StepBoundarySignals()
    trainer = _trainer(out, config, progress, [*callbacks, signals], hardware)
    if prepare is not None:
        trainer = prepare(trainer)
    created = not out.exists()
    write_run_files(out, config, scenes, pair_samples, fingerprint)
    start = None if latest is None else point_last_at(out, latest[0])
    train_loader = stream_loader(train_stream, config.num_workers)
    val_loader = stream_loader(val_stream, config.num_workers)
    with signals:
        _train(trainer, module, train_loader, val_loader, out, start, created)
    if not trainer.is_global_zero:
        return None
    return finish(module.net, data, config, split, trainer, out)


def finish(
    net: GammaNet,
    data: TrainingData,
    config: TrainConfig,
    split: Split,
    trainer: L.Trainer | None,
    out: Path,
) -> dict:
    """Score the trained ``net`` (one process, every sample), write model.pt and
    metrics.json; returns the metrics."""
    bad = first_non_finite(net.state_dict())
    if bad is not None:
        raise RacbfError(
            f"training diverged in the last step: weight {bad[0]} is {bad[1]}; {_kept(out)}"
        )
    net = net.cpu()
    val = score(
        net, _stream(data, config, split, True, False, deal=False), data.types, data.sources
    )
    train = score(
        net, _stream(data, config, split, False, False, deal=False), data.types, data.sources
    )
    logged = {}
    if trainer is not None:
        logged = {k: float(v) for k, v in trainer.callback_metrics.items() if k.endswith("total")}
    metrics = _metrics(_summary(val), _summary(train), config, split.kind, logged)
    metrics.update({f"validation_{k}": v for k, v in heldout_figures(val).items()})
    metrics["validation_recordings"] = sorted(_held_recordings(data, split))
    metrics["even_split_type_pairs"] = even_split_type_pairs(net)
    save_state_dict(net, out / "model.pt")
    atomic.write_text(out / "metrics.json", json.dumps(metrics, indent=2) + "\n")
    return metrics


def _held_recordings(data: TrainingData, split: Split) -> set[str]:
    if split.kind == "recording":
        return {data.recordings[k] for k in split.held}
    spans = np.concatenate([p.samples.scene_span for p in data.parts])
    rows = np.concatenate([p.samples.scene_rows for p in data.parts])
    return {data.recordings[k] for k in np.flatnonzero((rows > 0) & (spans[:, 1] > split.cut))}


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
        warnings.filterwarnings("ignore", ".*IterableDataset.*has .__len__. defined.*")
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


def _metrics(val: dict, train: dict, config: TrainConfig, split: str, logged: dict) -> dict:
    """The contents of metrics.json (deterministic: no timings); ``val``, ``train``:
    :func:`_summary` of the validation and training samples."""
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
