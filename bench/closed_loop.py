"""Benchmark: where a closed-loop step's time goes, per stage, method and scene source.

    python bench/closed_loop.py [--sim 8] [--real 8] [--methods none,even_split,worst_case]
                                [--model RUN] [--data ../shared/data/commonroad]
                                [--clock process|wall]

Rolls out the ``racbf evaluate`` settings (10 s at 10 Hz, neighbour radius 30 m, the evaluation
filter config) on simulated highway-env scenes (``make_scenario_set(--sim, 0)``) and on the
first ``--real`` windows of each shared CommonRoad recording set (US101, Peach) found under
``--data``, with a :class:`racbf.agents.timing.StageTimer` (``--clock process``, the default:
CPU time, ``time.process_time``, robust to other load on the machine; ``wall``:
``time.perf_counter``) handed to the rollout and to the filtered ego. Stages per step:
simulator (log replay or highway-env, and reading its agents), recording (the scene so far, the observation), neighbours
(the ego's neighbour search), nominal (u_des), metrics (collision test; off-road and the result
once per rollout), ego step (eq. 10), and inside the filtered ego: road rows, γ (learned only),
neighbour prediction (yaw rates, chord neighbours), pair rows and QP (the filter's own
functions, wrapped here only), filter other (input checks, stacking, keep-braking, outputs).
The learned method runs only with ``--model``.

The reference, measured in the same run: one ``racbf.SafetyFilter().step`` (the even split)
with 8 neighbours (traffic like ``bench/filter.py``'s) and the filter inside it
(``racbf.control.SafetyFilter`` on torch tensors, the "whole filter" of ``bench/filter.py``),
timed 40 times each before every rollout. The table gives ms per step; per column, the
reference's median over the samples taken during that column's rollouts and the ratio of the
whole closed-loop step to each reference; and the CPU s (process time) per scene.
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

import racbf
import racbf.control.filter as filter_module
from racbf.agents.filtered import FilteredEgo
from racbf.agents.timing import StageTimer
from racbf.control import FilterConfig
from racbf.control import SafetyFilter as ControlFilter
from racbf.pipelines.evaluate import DT, HORIZON_S, EvaluationConfig, log_scenarios
from racbf.sim.rollout import RolloutConfig, rollout
from racbf.sim.scenarios import make_scenario_set

STAGES = (
    "simulator",
    "recording",
    "neighbours",
    "nominal",
    "road rows",
    "γ",
    "neighbour prediction",
    "pair rows",
    "QP",
    "filter, other",
    "ego step",
    "metrics",
)


@contextlib.contextmanager
def filter_stages(timer: StageTimer) -> Iterator[None]:
    """Laps around the filter's pair rows and QP (its module's functions, wrapped for the run)."""
    rows, solve = filter_module.row_table, filter_module.solve_arrays

    def timed_rows(*args, **kwargs):
        timer.lap("filter, other")
        out = rows(*args, **kwargs)
        timer.lap("pair rows")
        return out

    def timed_solve(*args, **kwargs):
        timer.lap("filter, other")
        out = solve(*args, **kwargs)
        timer.lap("QP")
        return out

    filter_module.row_table, filter_module.solve_arrays = timed_rows, timed_solve
    try:
        yield
    finally:
        filter_module.row_table, filter_module.solve_arrays = rows, solve


class Reference:
    """The reference steps: one ``racbf.SafetyFilter().step`` with 8 neighbours, and the filter
    inside it (``racbf.control.SafetyFilter``, torch tensors in, as ``bench/filter.py``), timed
    in samples taken between the rollouts, so that they run under the load the closed loop
    runs under (this machine's speed moves by more than the ratios' margins within minutes)."""

    def __init__(self, clock) -> None:
        rng = np.random.default_rng(0)
        others = np.column_stack(
            (
                rng.uniform(-40, 40, 8),
                rng.uniform(-10, 10, 8),
                rng.uniform(0, 15, 8),
                0.2 * rng.standard_normal(8) + np.pi * (rng.random(8) < 0.3),
            )
        )
        ego, extent = np.array([0.0, 0.0, 10.0, 0.0]), np.array([4.5, 1.9])
        extents = np.tile(extent, (8, 1))
        f = racbf.SafetyFilter()
        u_des = np.array([2.0, 0.05])
        inner = ControlFilter(FilterConfig())
        t = torch.as_tensor
        args = (
            t(ego)[None],
            t(extent)[None],
            t(others)[None],
            t(extents)[None],
            torch.ones(1, 8, dtype=torch.bool),
            t(u_des)[None],
        )
        self.clock = clock
        self.steps = (
            lambda: f.step(ego, extent, others, extents, u_des),
            lambda: inner(*args),
        )
        for step in self.steps:  # warm-up
            step()

    def sample(self, repeats: int) -> tuple[list[float], list[float]]:
        """``repeats`` timings (s) of each reference step, the two alternating."""
        times: tuple[list[float], list[float]] = ([], [])
        for _ in range(repeats):
            for step, out in zip(self.steps, times, strict=True):
                t0 = self.clock()
                step()
                out.append(self.clock() - t0)
        return times


def median_ms(times: list[float]) -> float:
    return 1e3 * statistics.median(times)


def run(
    scenes: list, method: str, model: str | None, clock, reference: Reference | None = None
) -> tuple[StageTimer, float, tuple[list[float], list[float]]]:
    """The rollouts of one method with the stages timed; returns the timer, the CPU s and the
    reference timings sampled before each rollout (:data:`REFERENCE_SAMPLES` of each step)."""
    cfg = EvaluationConfig()
    rollout_cfg = RolloutConfig(neighbour_radius=cfg.neighbour_radius, dt=DT, duration_s=HORIZON_S)
    timer = StageTimer(clock)
    cpu = 0.0
    samples: tuple[list[float], list[float]] = ([], [])
    for scene in scenes:
        if reference is not None:  # outside the wrapped filter functions: no laps of its own
            for out, taken in zip(samples, reference.sample(REFERENCE_SAMPLES), strict=True):
                out.extend(taken)
        start = time.process_time()
        with filter_stages(timer):
            ego = FilteredEgo(replace(cfg.filter, mode=method), model)
            ego.timer = timer
            rollout(scene, ego, seed=cfg.seed, config=rollout_cfg, nominal=cfg.nominal, timer=timer)
        cpu += time.process_time() - start
    return timer, cpu, samples


REFERENCE_SAMPLES = 40  # timings of each reference step before each rollout


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sim", type=int, default=8, help="simulated scenes")
    parser.add_argument("--real", type=int, default=8, help="windows per real recording set")
    parser.add_argument("--methods", default="none,even_split,worst_case")
    parser.add_argument("--model", default=None, help="trained run (adds 'learned')")
    parser.add_argument("--data", default="../shared/data/commonroad")
    parser.add_argument(
        "--clock", choices=("process", "wall"), default="process", help="stage clock"
    )
    args = parser.parse_args()
    clock = time.process_time if args.clock == "process" else time.perf_counter
    torch.set_num_threads(1)
    methods = args.methods.split(",") + (["learned"] if args.model else [])
    sources: dict[str, list] = {}
    if args.sim:
        sources["sim"] = make_scenario_set(args.sim, 0)
    for name in ("USA_US101", "USA_Peach"):
        path = Path(args.data) / name
        if args.real and path.is_dir():
            sources[name] = log_scenarios([("commonroad", str(path))], args.real)
    if not sources:
        raise SystemExit(
            f"bench/closed_loop.py: no scenes (--sim {args.sim}, and no USA_US101 or USA_Peach "
            f"folder under --data {args.data} with --real {args.real})"
        )
    for scenes in sources.values():  # warm-up: numba kernels, caches
        run(scenes[:1], "even_split", None, clock)
    reference = Reference(clock)
    columns = {}
    for source, scenes in sources.items():
        for method in methods:
            timer, cpu, samples = run(scenes, method, args.model, clock, reference)
            columns[f"{source} {method}"] = (timer, cpu / len(scenes), samples)
    every = [[t for c in columns.values() for t in c[2][k]] for k in range(2)]
    print(
        f"torch {torch.__version__}, 1 thread, {args.clock} clock; reference: racbf.SafetyFilter().step with 8 "
        f"neighbours {median_ms(every[0]):.3f} ms, racbf.control.SafetyFilter "
        f"{median_ms(every[1]):.3f} ms (medians of {len(every[0])}, {REFERENCE_SAMPLES} before "
        "each rollout; each column's ratios use the samples taken during its own rollouts)"
    )
    names = list(columns)
    width = max([14, *(len(n) + 2 for n in names)])
    print(f"\nms per closed-loop step ({', '.join(f'{k}: {len(v)}' for k, v in sources.items())})")
    print(f"{'stage':24s}" + "".join(f"{n:>{width}s}" for n in names))
    for stage in STAGES:
        cells = []
        for n in names:
            timer = columns[n][0]
            seconds = timer.seconds.get(stage, 0.0) + (
                timer.seconds.get("filter", 0.0) + timer.seconds.get("policy, other", 0.0)
                if stage == "filter, other"
                else 0.0
            )
            cells.append(f"{1e3 * seconds / max(timer.steps, 1):{width}.3f}")
        print(f"{stage:24s}" + "".join(cells))
    totals = [1e3 * sum(c[0].seconds.values()) / max(c[0].steps, 1) for c in columns.values()]
    steps = [median_ms(c[2][0]) for c in columns.values()]
    inners = [median_ms(c[2][1]) for c in columns.values()]
    print(f"{'whole step':24s}" + "".join(f"{t:{width}.3f}" for t in totals))
    print(f"{'SafetyFilter().step':24s}" + "".join(f"{r:{width}.3f}" for r in steps))
    print(
        f"{'÷ SafetyFilter().step':24s}"
        + "".join(f"{t / r:{width}.1f}" for t, r in zip(totals, steps, strict=True))
    )
    print(
        f"{'÷ control filter':24s}"
        + "".join(f"{t / r:{width}.1f}" for t, r in zip(totals, inners, strict=True))
    )
    print(f"{'CPU s per scene':24s}" + "".join(f"{c[1]:{width}.3f}" for c in columns.values()))
    print(f"{'steps':24s}" + "".join(f"{c[0].steps:{width}d}" for c in columns.values()))


if __name__ == "__main__":
    main()
