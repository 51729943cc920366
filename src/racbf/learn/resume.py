"""The Lightning checkpoints of a run folder (``RUN/checkpoints/``) and how ``--resume`` uses them.

A run folder may have been moved or copied since its checkpoints were written: ``last.ckpt``
may then be a copy of an older file instead of a link, or a link to where the run used to be,
and the paths Lightning recorded inside the checkpoint name the old folder. So a resume

- takes the checkpoint that has trained furthest (epoch, then optimizer step) of the files in
  ``checkpoints/`` themselves (:func:`latest_checkpoint`), whatever ``last.ckpt`` says, and
  points ``last.ckpt`` at it (:func:`point_last_at`);
- refuses, in one line, a checkpoint whose weights do not fit the run's network (the checkpoint
  of another model or config) before Lightning tries to load it (:func:`check_fits`);
- reads the recorded paths as paths of the current folder (:class:`RunCheckpoint`), so that
  Lightning keeps its own bookkeeping instead of writing ``last-v1.ckpt`` beside ``last.ckpt``
  and keeping every old epoch's file.

Checkpoints are read with ``torch.load(weights_only=True)``: tensors and plain data only.
"""

from __future__ import annotations

import os
import uuid
from pathlib import Path
from typing import Any

import torch
from lightning.pytorch.callbacks import ModelCheckpoint
from torch import nn

from racbf.errors import RacbfError
from racbf.learn.checkpoint import mismatch

CHECKPOINTS = "checkpoints"
LAST = "last.ckpt"


def read_checkpoint(path: Path) -> dict[str, Any]:
    """The contents of the Lightning checkpoint ``path`` (memory-mapped, weights-only load);
    RacbfError naming the file when it is not one."""
    try:
        state = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
        for key, kind in (("epoch", int), ("global_step", int), ("state_dict", dict)):
            if not isinstance(state[key], kind):
                raise TypeError(f"{key!r} is a {type(state[key]).__name__}")
    except Exception as err:  # any failure of the safe loader: the checkpoint is unusable
        first = " ".join(str(err).split())[:200] or type(err).__name__
        raise RacbfError(f"{path}: not a readable training checkpoint ({first})") from err
    return state


def latest_checkpoint(out: Path) -> tuple[Path, dict[str, Any]] | None:
    """The file of ``out/checkpoints/`` that has trained furthest and its contents (None when
    there is none). Links count only where they lead to a file of that folder; of two files
    with the same state, one that is not ``last.ckpt`` is preferred."""
    folder = out / CHECKPOINTS
    if not folder.is_dir():
        return None
    here = folder.resolve()
    best: tuple[tuple[int, int, bool], Path, dict[str, Any]] | None = None
    seen = set()
    for file in sorted(folder.glob("*.ckpt")):
        target = file.resolve()
        if target.parent != here or not target.is_file() or target in seen:
            continue  # a link out of the folder (where the run used to be) or a dangling one
        seen.add(target)
        state = read_checkpoint(target)
        key = (int(state["epoch"]), int(state["global_step"]), target.name != LAST)
        if best is None or key > best[0]:
            best = (key, target, state)
    return None if best is None else (best[1], best[2])


def reached_epochs(state: dict[str, Any]) -> int:
    """Epochs a checkpoint has reached (1 = saved during or after the first)."""
    return int(state["epoch"]) + 1


def check_fits(path: Path, state: dict[str, Any], module: nn.Module) -> None:
    """RacbfError (one line naming ``path``) unless the checkpoint's weights fit ``module``."""
    weights = dict(state["state_dict"])
    problem = mismatch(weights, module.state_dict())
    if problem is not None:
        raise RacbfError(
            f"{path}: the checkpoint does not match the run's model and config.yaml "
            f"({problem}); it belongs to another run: start a new one or restore this run's "
            "checkpoints"
        )


def point_last_at(out: Path, target: Path) -> Path:
    """Make ``out/checkpoints/last.ckpt`` a relative link to ``target`` (a file of that folder;
    atomically, by ``os.replace``) unless it already is that file or leads to it; returns the
    path to resume from (``target`` itself where links cannot be made)."""
    last = out / CHECKPOINTS / LAST
    if target.name == LAST or (last.is_symlink() and last.resolve() == target):
        return last
    temporary = last.with_name(f".{LAST}.{uuid.uuid4().hex[:8]}")
    try:
        os.symlink(target.name, temporary)
        os.replace(temporary, last)
    except OSError:
        temporary.unlink(missing_ok=True)
        return target
    return last


class RunCheckpoint(ModelCheckpoint):
    """:class:`ModelCheckpoint` that reads the checkpoint paths it recorded as files of its
    current folder: a run resumed after being moved or copied keeps Lightning's bookkeeping
    (the newest checkpoint replaces the previous one, ``last.ckpt`` is relinked, no
    ``-v1`` duplicates)."""

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        here = Path(str(self.dirpath))

        def rebase(path: object) -> object:
            return str(here / Path(path).name) if isinstance(path, str) and path else path

        state = {**state_dict, "dirpath": self.dirpath}
        for key in ("best_model_path", "kth_best_model_path", "last_model_path"):
            if key in state:
                state[key] = rebase(state[key])
        if isinstance(state.get("best_k_models"), dict):
            state["best_k_models"] = {rebase(k): v for k, v in state["best_k_models"].items()}
        super().load_state_dict(state)
