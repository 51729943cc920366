"""Data-parallel training on Ray Train: ``racbf train --workers K [--ray-address A]``.

A :class:`ray.train.torch.TorchTrainer` starts K workers (one CPU each, or one GPU each with
``accelerator: gpu``) on a local Ray cluster of K CPUs, or on the cluster at ``--ray-address``
(which must accept a connection within :data:`racbf.data.parallel.CONNECT_TIMEOUT_S`). Each
worker runs the same Lightning training as one process (:func:`racbf.learn.train.train_data`)
with Ray's DDP strategy and environment (:func:`ray.train.lightning.prepare_trainer`), reading
the prepared directories' sample shards itself and keeping its share of every batch
(:mod:`racbf.learn.stream`): K workers with ``steps_per_batch`` groups each take the optimizer
steps of one process with K · ``steps_per_batch`` groups. Rank 0 writes the run directory as one
process would (checkpoints, model.pt, metrics.json), so ``--resume`` works the same. On a
cluster of several machines, the prepared directories and ``--out`` must be at the same path on
every node (a shared file system).
"""

from __future__ import annotations

import json
import shutil
import tempfile
from collections.abc import Sequence
from pathlib import Path

from racbf.errors import RacbfError
from racbf.learn.config import TrainConfig
from racbf.learn.corpus import prepared_data, prepared_fingerprint
from racbf.learn.train import plan_run, train_data


def _worker(job: dict) -> None:
    """One Ray Train worker: :func:`train_data` with Ray's DDP strategy (module docstring)."""
    from ray.train.lightning import RayDDPStrategy, RayLightningEnvironment, prepare_trainer

    from racbf.learn.resume import read_checkpoint

    config: TrainConfig = job["config"]
    out = Path(job["out"])
    latest = None
    if job["start"] is not None:
        start = Path(job["start"])
        latest = (start, read_checkpoint(start))
    hardware = {
        "devices": "auto",
        "num_nodes": 1,
        "strategy": RayDDPStrategy(),
        "plugins": [RayLightningEnvironment()],
    }
    with tempfile.TemporaryDirectory(prefix=f".{out.name}.samples-", dir=out.parent) as folder:
        data = prepared_data([Path(f) for f in job["folders"]], config, Path(folder))
        train_data(
            data, out, config, latest, job["fingerprint"], False, (), hardware, prepare_trainer
        )


def fit_on_ray(
    folders: Sequence[Path],
    out: str | Path,
    config: TrainConfig | None = None,
    *,
    workers: int,
    address: str | None = None,
    resume: bool = False,
    epochs: int | None = None,
    trainer_overrides: dict | None = None,
) -> dict:
    """:func:`racbf.learn.train.fit_prepared` on ``workers`` Ray Train workers (module
    docstring); returns the metrics written to ``out/metrics.json``."""
    from racbf.data.parallel import start_ray

    if workers < 1:
        raise RacbfError(f"--workers must be at least 1, got {workers}")
    out = Path(out).absolute()
    fingerprint = prepared_fingerprint(folders)
    overrides = {**(trainer_overrides or {}), **({} if epochs is None else {"epochs": epochs})}
    config, latest = plan_run(out, config or TrainConfig(), resume, overrides, fingerprint)
    start_ray(workers, address)
    from ray.train import RunConfig, ScalingConfig, TrainingFailedError
    from ray.train.torch import TorchTrainer

    job = {
        "folders": [str(Path(f).absolute()) for f in folders],
        "out": str(out),
        "config": config,
        "fingerprint": fingerprint,
        "start": None if latest is None else str(latest[0]),
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    storage = Path(tempfile.mkdtemp(prefix=f".{out.name}.ray-", dir=out.parent))
    trainer = TorchTrainer(
        _worker,
        train_loop_config=job,
        scaling_config=ScalingConfig(num_workers=workers, use_gpu=config.accelerator == "gpu"),
        run_config=RunConfig(storage_path=str(storage), name="train"),
    )
    try:
        trainer.fit()
    except TrainingFailedError as err:  # a worker's error, as Ray wraps it
        raise RacbfError(_worker_error(err)) from None
    finally:
        shutil.rmtree(storage, ignore_errors=True)
    return json.loads((out / "metrics.json").read_text())


def _worker_error(err: BaseException) -> str:
    """The one line of the RacbfError a worker raised, else of Ray's error."""
    seen: set[int] = set()
    stack: list[BaseException] = [err]
    while stack:
        e = stack.pop()
        if id(e) in seen:
            continue
        seen.add(id(e))
        if isinstance(e, RacbfError):
            return str(e)
        stack += [x for x in (e.__cause__, e.__context__) if x is not None]
        stack += [x for x in getattr(e, "worker_failures", {}).values() if x is not None]
    text = " ".join(str(err).split())
    marker = "RacbfError: "
    if marker in text:
        return text.split(marker, 1)[1][:300]
    return f"training on Ray failed: {text[:300] or type(err).__name__}"
