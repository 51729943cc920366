"""Data-layer speed: prepare (load + fit + pairs + write) and raster renders per second.

    python bench/data.py [--shared ../shared/data] [--repeats 5] [--device cpu] [--threads N]
                         [--workers 2]

Uses the shared Argoverse 2 sensor log (CC BY-NC-SA 4.0). Each figure is compared in the same
run with a straightforward baseline doing the same work one sample / one query at a time:
the fit with one least-squares solve per sample, the raster by drawing every map polygon and
box again for each query with cv2 in the agent's frame.

Per source (av2, scenarionet, commonroad, each when present under --shared): ``racbf data
prepare`` of the whole folder (:func:`racbf.pipelines.prepare.run_prepare`) in scenes/s and
pairs/s with one worker, then with ``--workers`` on a local Ray that is already started and
warm (its start-up, printed once, is a fixed cost per process, not per recording: ``ray.init``,
then the workers' start and imports, which leave torch out), the speed-up, and whether both
outputs are the same bytes.
"""

from __future__ import annotations

import argparse
import io
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from racbf.data import load_scenes, pairs, save_prepared
from racbf.data.fitting import FitConfig, bernstein, fit_tracks, unwrap_yaw
from racbf.data.raster import RasterConfig, SceneRasterizer

SOURCES = ("av2", "scenarionet", "commonroad")
WORKER_IMPORTS = (
    "racbf.pipelines.prepare",
    "racbf.data.sources.av2",
    "racbf.data.sources.commonroad",
    "racbf.data.sources.scenarionet",
    "pandas",
    "av2.geometry.geometry",
    "av2.map.map_api",
    "commonroad.common.file_reader",
)
PAIRS = {"theta_max_deg": 100.0, "radius": 30.0, "vehicles_only": True}  # the CLI defaults


def timed(func, repeats: int) -> tuple[float, object]:
    """Median wall time of ``func()`` over ``repeats`` runs, and its last result."""
    times, out = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        out = func()
        times.append(time.perf_counter() - start)
    return statistics.median(times), out


def naive_fit(positions, yaw, valid, dt, config: FitConfig | None = None) -> np.ndarray:
    """Baseline: one least-squares solve per sample; returns fitted speeds ``[A, T]``."""
    config = config or FitConfig()
    w_full = config.window_samples(dt)
    speed = np.zeros(valid.shape)
    theta = unwrap_yaw(np.where(valid, yaw, 0.0), valid)
    for a in range(valid.shape[0]):
        steps = np.nonzero(valid[a])[0]
        for run in np.split(steps, np.nonzero(np.diff(steps) > 1)[0] + 1):
            n, w = len(run), min(w_full, len(run))
            if w < 2:
                continue
            s = np.linspace(0, 1, w)
            degree = min(config.degree, w - 1)
            basis = bernstein(degree, s)
            for k in range(n):
                lo = min(max(k - (w - 1) // 2, 0), n - w)
                window = run[lo : lo + w]
                data = np.column_stack([positions[a, window], theta[a, window]])
                ctrl = np.linalg.lstsq(basis, data, rcond=None)[0]
                value = bernstein(degree, s[[k - lo]]) @ ctrl
                deriv = bernstein(degree, s[[k - lo]], 1) @ ctrl / ((w - 1) * dt)
                heading = np.array([np.cos(value[0, 2]), np.sin(value[0, 2])])
                speed[a, run[k]] = deriv[0, :2] @ heading
    return speed


def naive_render(scene, config: RasterConfig, i: int, t: int, j: int) -> np.ndarray:
    """Baseline: draw map and boxes with cv2 for one query in agent i's frame."""
    import cv2

    n, res = config.size_px, config.resolution_m_per_px
    x, y, _, th = scene.states[i, t]
    c, s = np.cos(th), np.sin(th)

    def to_px(points):
        d = np.asarray(points)[:, :2] - [x, y]
        local = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], -1)
        col = local[:, 0] / res + n * config.agent_offset[0] - 0.5
        row = n * config.agent_offset[1] - local[:, 1] / res - 0.5
        return np.round(np.stack([col, row], -1) * 16).astype(np.int32)

    out = np.zeros((6, n, n), np.uint8)
    for area in scene.map.drivable_areas:
        cv2.fillPoly(out[0], [to_px(area)], 255, cv2.LINE_AA, 4)
    lines = [
        b
        for lane in scene.map.lanes
        for b in (lane.left_boundary, lane.right_boundary)
        if b is not None
    ]
    cv2.polylines(out[1], [to_px(b) for b in lines], False, 255, 1, cv2.LINE_AA, 4)
    for crossing in scene.map.crossings:
        cv2.fillPoly(out[2], [to_px(crossing)], 255, cv2.LINE_AA, 4)
    for a in np.nonzero(scene.valid[:, t])[0]:
        ax, ay, _, ath = scene.states[a, t]
        half = scene.extents[a] / 2
        corners = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) * half
        rot = np.array([[np.cos(ath), -np.sin(ath)], [np.sin(ath), np.cos(ath)]])
        channel = 3 if a == i else 4 if a == j else 5
        cv2.fillPoly(out[channel], [to_px(corners @ rot.T + [ax, ay])], 255, cv2.LINE_8, 4)
    return out.astype(np.float32) / 255.0


def bench_prepare(log_dir: Path, repeats: int) -> None:
    seconds, scenes = timed(lambda: load_scenes("av2", str(log_dir), window_s=0), repeats)
    (scene,) = scenes
    fit_s, _ = timed(lambda: _fit_only(scene), repeats)
    pair_s, found = timed(lambda: pairs(scene), repeats)

    def prepare():
        with tempfile.TemporaryDirectory() as tmp:
            save_prepared(load_scenes("av2", str(log_dir), window_s=0), Path(tmp) / "d")

    prep_s, _ = timed(prepare, repeats)
    print(
        f"AV2 sensor log: {scene.num_agents} agents x {scene.num_steps} steps, {len(found)} pairs"
    )
    print(f"  load + fit        {seconds * 1e3:8.1f} ms   ({1 / seconds:6.2f} scenes/s)")
    print(
        f"  prepare (all)     {prep_s * 1e3:8.1f} ms   ({1 / prep_s:6.2f} scenes/s, "
        f"{len(found) / prep_s:,.0f} pairs/s)"
    )
    print(f"  pairs() alone     {pair_s * 1e3:8.1f} ms   ({len(found) / pair_s:,.0f} pairs/s)")
    positions, yaw, valid = _raw(scene)
    base_s, slow = timed(lambda: naive_fit(positions, yaw, valid, scene.dt), 1)
    fast = fit_tracks(positions, yaw, valid, scene.dt).states[..., 2]
    print(
        f"  fit (batched)     {fit_s * 1e3:8.1f} ms   vs per-sample lstsq {base_s * 1e3:.0f} ms "
        f"({base_s / fit_s:.0f}x), max |Δv| {np.abs(fast - slow).max():.1e} m/s"
    )


def _raw(scene):
    """Fitted positions/yaw of a scene, used as raw input for the fit timings."""
    return scene.states[..., :2].copy(), scene.states[..., 3].copy(), scene.valid.copy()


def _fit_only(scene):
    return fit_tracks(*_raw(scene), scene.dt)


def bench_raster(log_dir: Path, repeats: int, device: str) -> None:
    (scene,) = load_scenes("av2", str(log_dir), window_s=0)
    rows = pairs(scene)
    rng = np.random.default_rng(0)
    configs = (("cpu default 64 px", RasterConfig()), ("paper 224 px", RasterConfig.paper()))
    for name, config in configs:
        build_s, raster = timed(lambda c=config: SceneRasterizer(scene, c, device), repeats)
        for batch in (1, 256):
            q = rows[rng.choice(len(rows), batch)]
            args = (q[:, 0], q[:, 2], q[:, 1])
            _sync(raster.render(*args), device)  # warm up
            render_s, _ = timed(lambda r=raster, a=args: _sync(r.render(*a), device), repeats)
            queries = q[:, [0, 2, 1]]
            base_s, _ = timed(
                lambda c=config, qs=queries: [naive_render(scene, c, *r) for r in qs], 1
            )
            print(
                f"raster {name:18s} batch {batch:4d}: {batch / render_s:9,.0f} renders/s on "
                f"{device}   (per-query cv2 baseline {batch / base_s:7,.0f}/s; "
                f"map drawn once in {build_s * 1e3:.0f} ms)"
            )


def bench_sources(shared: Path, workers: int, repeats: int) -> None:
    """Per source: prepare with 1 and with ``workers`` workers, alternating, ``repeats`` times
    each (the best time of each: the first pass also warms the page cache)."""
    from racbf.data.parallel import ray_map, start_ray

    present = [name for name in SOURCES if (shared / name).is_dir()]
    _warm_worker(0.0)  # the in-process runs too start with everything imported
    start = time.perf_counter()
    start_ray(workers)
    started = time.perf_counter()
    warm = ray_map(_warm_worker, [1.0] * workers, workers)  # every worker started and imported
    ready = time.perf_counter() - started - 1.0  # less the pause that keeps each one busy
    print(
        f"local Ray with {workers} CPUs: ray.init {started - start:.1f} s, then every worker "
        f"started and its imports done in {ready:.1f} s (the imports alone "
        f"{max(w[1] for w in warm):.1f} s; torch imported by a worker: "
        f"{any(w[2] for w in warm)})"
    )
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    print(f"machine: {os.cpu_count()} CPUs, load average {load} (other processes share them)")
    for name in present:
        runs: dict[int, list[tuple[float, dict, dict]]] = {1: [], workers: []}
        for _ in range(repeats):
            for count in (1, workers):
                runs[count].append(_prepare_timed(name, shared / name, count))
        one, summary, files = min(runs[1], key=lambda r: r[0])
        many = min(r[0] for r in runs[workers])
        differ = [d for d in (_same(files, r[2]) for r in runs[1] + runs[workers]) if d != "same"]
        scenes, found = summary["scenes"], summary["pairs"]
        print(
            f"prepare {name:11s} {scenes:3d} scenes, {found:7,d} "
            f"pairs: 1 worker {one:6.1f} s ({scenes / one:5.1f} scenes/s, {found / one:8,.0f} "
            f"pairs/s); {workers} workers {many:6.1f} s ({scenes / many:5.1f} scenes/s, "
            f"{found / many:8,.0f} pairs/s): speed-up {one / many:.2f}x, "
            + (f"{len(differ)} run(s) {differ[0]}" if differ else "all runs the same bytes")
        )


def _same(files: dict[str, bytes], others: dict[str, bytes]) -> str:
    """ "same" when two prepared directories are the same bytes, else how far apart."""
    if files == others:
        return "same"
    if files.keys() != others.keys():
        return "OUTPUTS DIFFER (other files)"
    differ = [name for name in files if files[name] != others[name]]
    gap = 0.0
    for name in differ:
        if name.endswith(".npz"):
            with np.load(io.BytesIO(files[name])) as a, np.load(io.BytesIO(others[name])) as b:
                for key in a.files:
                    if a[key].dtype.kind == "f" and a[key].shape == b[key].shape:
                        gap = max(gap, float(np.abs(a[key] - b[key]).max(initial=0.0)))
    return f"OUTPUTS DIFFER in {len(differ)} of {len(files)} files (max |Δ| {gap:.1e})"


def _prepare_timed(source: str, path: Path, workers: int) -> tuple[float, dict, dict]:
    """Wall time of one ``racbf data prepare`` run, its summary and its files' bytes."""
    from racbf.pipelines.prepare import run_prepare

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "d"
        start = time.perf_counter()
        summary = run_prepare(
            source, str(path), out, {}, FitConfig(), PAIRS, False, progress=False, workers=workers
        )
        seconds = time.perf_counter() - start
        files = {str(f.relative_to(out)): f.read_bytes() for f in out.rglob("*") if f.is_file()}
    return seconds, summary, files


def _warm_worker(pause_s: float) -> tuple[int, float, bool]:
    """Import what prepare tasks import (lazily, on first use); the pause keeps each worker
    busy so that every one of them starts. Returns (pid, seconds the imports took, whether
    torch is imported: data preparation should not need it)."""
    import importlib
    import sys

    start = time.perf_counter()
    for module in WORKER_IMPORTS:
        importlib.import_module(module)
    took = time.perf_counter() - start
    time.sleep(pause_s)
    return os.getpid(), took, "torch" in sys.modules


def _sync(out, device):
    if device != "cpu":
        torch.cuda.synchronize()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--shared", type=Path, default=Path(__file__).resolve().parents[2] / "shared" / "data"
    )
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: default)")
    parser.add_argument("--workers", type=int, default=2, help="Ray workers of the speed-up")
    parser.add_argument(
        "--prepare-repeats", type=int, default=2, help="runs of each whole-source prepare"
    )
    parser.add_argument(
        "--only", choices=("prepare", "raster", "sources"), help="run one section only"
    )
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    log_dir = args.shared / "av2" / "sensor"
    if not log_dir.is_dir():
        raise SystemExit(f"{log_dir}: shared AV2 sensor log not found")
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    if args.only in (None, "prepare"):
        bench_prepare(log_dir, args.repeats)
    if args.only in (None, "raster"):
        bench_raster(log_dir, args.repeats, args.device)
    if args.only in (None, "sources"):
        bench_sources(args.shared, args.workers, args.prepare_repeats)


if __name__ == "__main__":
    main()
