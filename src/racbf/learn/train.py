"""Training γ with PyTorch Lightning (paper Sec. IV-B/C, V-B) and the run directory it writes.

``RUN/`` layout::

    config.yaml           the full TrainConfig used (written first; --resume reads it back)
    checkpoints/last.ckpt Lightning checkpoint after every epoch (resume after a kill)
    logs/csv/...          CSVLogger metrics          logs/tensorboard/...  TensorBoard events
    model.pt              tensors-only state dict of the network (written at the end)
    metrics.json          held-out constraint violation rates (Table 1, row 1) and losses

model.pt and metrics.json are written atomically after training, so an interrupted run leaves
neither; the checkpoint lets ``--resume`` continue it. With a fixed seed, shuffling, weights and
the split are reproducible and so are the metrics (CPU, ``deterministic=True``).
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Sequence
from pathlib import Path

import lightning as L
import numpy as np
import torch

from racbf import atomic
from racbf.data.scene import Scene
from racbf.errors import RacbfError
from racbf.learn.checkpoint import save_state_dict
from racbf.learn.config import TrainConfig, config_to_yaml, load_train_config
from racbf.learn.dataset import (
    EpochSampler,
    PairSamples,
    StepDataset,
    build_samples,
    validation_split,
)
from racbf.learn.loss import responsibility_loss, violation_counts
from racbf.learn.model import GammaNet

COUNT_KEYS = ("learned", "even_split", "worst_case", "sum_negative", "constraints")


class GammaModule(L.LightningModule):
    """The γ network with the loss of :mod:`racbf.learn.loss` and validation violation rates."""

    def __init__(self, config: TrainConfig):
        super().__init__()
        self.config = config
        self.net = GammaNet(config.model, len(config.raster.channels))
        self._val_counts: dict[str, torch.Tensor] = {}

    def forward(self, batch: dict) -> tuple[torch.Tensor, torch.Tensor]:
        return self.net(batch["rasters"], batch["raster_i"], batch["raster_j"],
                        batch["features_i"], batch["features_j"])

    def _loss(self, batch: dict, stage: str) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        s_i, s_j = self.net.pair_scores(batch["rasters"], batch["raster_i"], batch["raster_j"],
                                        batch["features_i"], batch["features_j"])
        gamma_i, gamma_j = self.net.allocate(s_i, s_j)
        terms = responsibility_loss(gamma_i, gamma_j, batch["c_i"], batch["c_j"],
                                    self.config.loss, penalised_sum=s_i + s_j)
        n = int(batch["c_i"].shape[0])
        for name in ("total", "constraint", "sum", "likelihood", "norm"):
            self.log(f"{stage}/{name}", getattr(terms, name), batch_size=n,
                     prog_bar=name == "total", sync_dist=True, on_epoch=True,
                     on_step=stage == "train" and name == "total")
        return terms.total, gamma_i, gamma_j

    def training_step(self, batch: dict, batch_idx: int) -> torch.Tensor:
        return self._loss(batch, "train")[0]

    def on_validation_epoch_start(self) -> None:
        self._val_counts = {k: torch.zeros((), device=self.device) for k in COUNT_KEYS}

    def validation_step(self, batch: dict, batch_idx: int) -> None:
        _, gamma_i, gamma_j = self._loss(batch, "val")
        counts = violation_counts(gamma_i, gamma_j, batch["c_i"], batch["c_j"],
                                  batch["worst_i"], batch["worst_j"])
        for key, value in counts.items():
            self._val_counts[key] = self._val_counts[key] + value

    def on_validation_epoch_end(self) -> None:
        total = {k: self.trainer.strategy.reduce(v.float(), reduce_op="sum")
                 for k, v in self._val_counts.items()}
        n = total["constraints"].clamp(min=1)
        for key in ("learned", "even_split", "worst_case"):
            self.log(f"val/violation_{key}", total[key] / n, sync_dist=True)  # equal on all ranks

    def configure_optimizers(self):
        return torch.optim.Adam(self.parameters(), lr=self.config.learning_rate,
                                weight_decay=self.config.weight_decay)


def make_loader(samples: PairSamples, scenes: Sequence[Scene], config: TrainConfig,
                shuffle: bool) -> torch.utils.data.DataLoader:
    """DataLoader of (scene, step) groups, ``steps_per_batch`` per batch."""
    raster = config.raster if config.model.encoder != "none" else None
    dataset = StepDataset(samples, scenes, raster, config.raster_cache_mb)
    return torch.utils.data.DataLoader(
        dataset, batch_size=config.steps_per_batch,
        sampler=EpochSampler(len(dataset), config.seed, shuffle), collate_fn=dataset.collate,
        num_workers=config.num_workers, persistent_workers=config.num_workers > 0)


@torch.no_grad()
def evaluate(net: GammaNet, loader: torch.utils.data.DataLoader) -> dict[str, float]:
    """Violation rates (Table 1 row 1), share of pairs with Σγ < 0 and mean γ over ``loader``."""
    was_training = net.training
    net.eval()
    counts = {k: 0 for k in COUNT_KEYS}
    gamma_sum, pairs = 0.0, 0
    for batch in loader:
        gamma_i, gamma_j = net(batch["rasters"], batch["raster_i"], batch["raster_j"],
                               batch["features_i"], batch["features_j"])
        found = violation_counts(gamma_i, gamma_j, batch["c_i"], batch["c_j"],
                                 batch["worst_i"], batch["worst_j"])
        counts = {k: counts[k] + int(found[k]) for k in COUNT_KEYS}
        gamma_sum += float((gamma_i + gamma_j).sum())
        pairs += int(gamma_i.shape[0])
    net.train(was_training)
    n = max(counts["constraints"], 1)
    return {
        "violation": {k: counts[k] / n for k in ("learned", "even_split", "worst_case")},
        "sum_gamma_negative": counts["sum_negative"] / max(pairs, 1),
        "mean_gamma": gamma_sum / max(2 * pairs, 1),
        "constraints": counts["constraints"],
    }


def prepare_run_dir(out: Path, config: TrainConfig, resume: bool) -> TrainConfig:
    """Check ``out`` for a new run or a resume; returns the config to use (the saved one when
    resuming) after writing ``out/config.yaml`` for a new run."""
    last = out / "checkpoints" / "last.ckpt"
    if resume:
        if not last.is_file():
            raise RacbfError(f"{out}: nothing to resume (no checkpoints/last.ckpt)")
        return load_train_config(out / "config.yaml")
    if (out / "model.pt").exists():
        raise RacbfError(f"{out}: already holds a trained model (choose another --out)")
    if last.exists():
        raise RacbfError(f"{out}: holds an unfinished run (pass --resume to continue it)")
    out.mkdir(parents=True, exist_ok=True)
    atomic.write_text(out / "config.yaml", config_to_yaml(config))
    return config


def _trainer(out: Path, config: TrainConfig, progress: bool, callbacks: list) -> L.Trainer:
    import logging

    from lightning.pytorch.callbacks import ModelCheckpoint, RichProgressBar
    from lightning.pytorch.loggers import CSVLogger, TensorBoardLogger

    # keep Lightning's banner lines (hardware summary, advertising tips) out of the output
    logging.getLogger("lightning.pytorch.utilities.rank_zero").setLevel(logging.WARNING)

    # Lightning writes last.ckpt only after a regular checkpoint: keep the newest one (top_k = 1
    # without a monitor) and link last.ckpt to it
    checkpoint = ModelCheckpoint(dirpath=out / "checkpoints", save_last="link", save_top_k=1,
                                 every_n_train_steps=config.checkpoint_every_steps or None,
                                 every_n_epochs=None if config.checkpoint_every_steps else 1)
    bars = [RichProgressBar()] if progress else []
    # bitwise reproducible on CPU; CUDA lacks deterministic kernels for some backward passes
    # (adaptive average pooling), so there it only warns
    deterministic = True if config.accelerator == "cpu" else "warn"
    return L.Trainer(
        max_epochs=config.epochs, accelerator=config.accelerator, devices=config.devices,
        strategy=config.strategy, num_nodes=config.num_nodes, deterministic=deterministic,
        logger=[CSVLogger(out / "logs", name="csv"),
                TensorBoardLogger(out / "logs", name="tensorboard")],
        callbacks=[checkpoint, *bars, *callbacks], enable_progress_bar=progress,
        enable_model_summary=False, log_every_n_steps=1, num_sanity_val_steps=0)


def fit(scenes: Sequence[Scene], rows: Sequence[np.ndarray], out: str | Path,
        config: TrainConfig | None = None, *, resume: bool = False, epochs: int | None = None,
        progress: bool = True, callbacks: Sequence = (),
        trainer_overrides: dict | None = None) -> dict | None:
    """Train γ on the pairs ``rows[k]`` ``[P_k, 3]`` of ``scenes[k]`` and write ``out/``.

    Args:
        resume: continue the run in ``out`` from ``checkpoints/last.ckpt`` with its saved
            config (``epochs`` may raise the epoch count).
        epochs: overrides ``config.epochs``.
        trainer_overrides: TrainConfig fields that only choose hardware (accelerator, devices,
            strategy, num_nodes), applied to a resumed run's saved config too.
        progress: show the rich progress bar.
        callbacks: extra Lightning callbacks.
    Returns:
        The metrics written to ``out/metrics.json`` (None on the other ranks of a DDP run).
    """
    out = Path(out)
    if not scenes:
        raise RacbfError("no scenes to train on")
    config = prepare_run_dir(out, config or TrainConfig(), resume)
    config = _override(config, {**(trainer_overrides or {}),
                                **({} if epochs is None else {"epochs": epochs})})
    L.seed_everything(config.seed, workers=True, verbose=False)
    samples = build_samples(scenes, rows, config.model, config.barrier, config.loss.alpha)
    train_idx, val_idx, split = validation_split(samples, config.val_fraction, config.seed)
    if len(train_idx) == 0 or len(val_idx) == 0:
        raise RacbfError(f"too few interacting pairs ({len(samples)}) to hold out a validation "
                         "split")
    train_loader = make_loader(samples.subset(train_idx), scenes, config, True)
    val_loader = make_loader(samples.subset(val_idx), scenes, config, False)
    module = GammaModule(config)
    trainer = _trainer(out, config, progress, list(callbacks))
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", ".*does not have many workers.*")
        warnings.filterwarnings("ignore", ".*LeafSpec.*")
        warnings.filterwarnings("ignore", ".*exists and is not empty.*")  # resuming
        trainer.fit(module, train_loader, val_loader,
                    ckpt_path=out / "checkpoints" / "last.ckpt" if resume else None,
                    weights_only=True)
    if not trainer.is_global_zero:
        return None
    metrics = _metrics(module.net.cpu(), train_loader, val_loader, config, split, trainer)
    save_state_dict(module.net, out / "model.pt")
    atomic.write_text(out / "metrics.json", json.dumps(metrics, indent=2) + "\n")
    return metrics


HARDWARE_FIELDS = ("accelerator", "devices", "strategy", "num_nodes")


def _override(config: TrainConfig, values: dict) -> TrainConfig:
    from dataclasses import replace

    bad = sorted(set(values) - {*HARDWARE_FIELDS, "epochs"})
    if bad:
        raise ValueError(f"cannot override {bad}")
    try:
        return replace(config, **values)
    except ValueError as err:
        raise RacbfError(f"bad training option {values}: {err}") from err


def _metrics(net: GammaNet, train_loader, val_loader, config: TrainConfig, split: str,
             trainer: L.Trainer) -> dict:
    """The contents of metrics.json (deterministic: no timings)."""
    val, train = evaluate(net, val_loader), evaluate(net, train_loader)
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
