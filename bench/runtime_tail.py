"""Benchmark: what makes the slowest component steps slow, stage by stage.

    python bench/runtime_tail.py [--pairs 32] [--repeats 5000]

Times ``--repeats`` calls of bench/runtime.py's component step (one :class:`racbf.SafetyFilter`
step with P neighbours, road rows on, γ through onnxruntime, the export's settings; one thread,
the same inputs every call) and, inside each call, γ (the whole γ of the step: features and
model), the onnxruntime model call alone, the pair rows (:func:`racbf.control.rows.row_table`)
and the QP (:func:`racbf.control.filter.solve_rows`), wrapped here only. Prints, for the calls
around the median (40th to 60th percentile) and for the slowest 1 %, the mean wall time of
each stage and of the rest, the slowdown of each, how many of the slowest calls follow another
slow call within 10 calls, and during how many calls the garbage collector ran. A tail that
comes from one stage points at that stage; a tail in which every stage is slower by about the
same factor, in runs of consecutive calls, is the machine running slower for a while (the
inputs and the work are the same in every call).
"""

from __future__ import annotations

import argparse
import gc
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).parent))
from filter import traffic
from runtime import ROAD, models

import racbf
from racbf.agents import row_sources, safety


class _Clock:
    """Seconds spent per stage in the current call."""

    def __init__(self) -> None:
        self.spent: dict[str, float] = {}

    def wrap(self, name: str, fn):
        def timed(*args, **kwargs):
            start = time.perf_counter()
            out = fn(*args, **kwargs)
            self.spent[name] = self.spent.get(name, 0.0) + time.perf_counter() - start
            return out

        return timed


class _TimedModel:
    """A :class:`racbf.GammaModel` that times the model it holds."""

    def __init__(self, model, clock: _Clock) -> None:
        self.model, self.spec = model, model.spec
        self._call = clock.wrap("onnxruntime call", model.__call__)

    def __call__(self, features_i, features_j):
        return self._call(features_i, features_j)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=32)
    parser.add_argument("--repeats", type=int, default=5000)
    args = parser.parse_args()
    torch.set_num_threads(1)
    clock = _Clock()
    row_sources.row_table = clock.wrap("pair rows", row_sources.row_table)
    safety.solve_rows = clock.wrap("QP", safety.solve_rows)
    with tempfile.TemporaryDirectory() as tmp:
        onnx_model, _ = models(Path(tmp), 1)
        settings = racbf.SafetyFilter.load(Path(tmp) / "export").config
    filt = racbf.SafetyFilter(gamma_model=_TimedModel(onnx_model, clock), config=settings)
    features = filt._features
    assert features is not None
    features.gamma = clock.wrap("γ (features + model)", features.gamma)  # type: ignore[method-assign]
    road = racbf.Road.from_polygons(ROAD)
    states, ext, nbr, nbr_ext, _, u_des = (t.numpy() for t in traffic(1, args.pairs))

    def step() -> None:
        filt.step(states[0], ext[0], nbr[0], nbr_ext[0], u_des[0], road=road)

    for _ in range(300):
        step()
    wall = np.empty(args.repeats)
    spent = []
    collected: list[int] = []  # the calls during which the garbage collector ran
    gc.callbacks.append(lambda phase, _: collected.append(k) if phase == "start" else None)
    for k in range(args.repeats):
        clock.spent = {}
        start = time.perf_counter()
        step()
        wall[k] = time.perf_counter() - start
        spent.append(clock.spent)
    names = list(spent[0])
    stage = np.array([[s.get(n, 0.0) for n in names] for s in spent]) * 1e6
    wall *= 1e6
    low, mid_hi, slow_at = np.percentile(wall, [40, 60, 99])
    mid, slow = (wall >= low) & (wall <= mid_hi), wall > slow_at
    outer = [names.index(n) for n in ("γ (features + model)", "pair rows", "QP")]
    rest = wall - stage[:, outer].sum(1)
    print(
        f"{args.pairs} neighbours, {args.repeats} calls, one thread; wall p50 "
        f"{np.median(wall):.0f} µs, p99 {slow_at:.0f} µs\n"
    )
    print(f"{'mean µs':24s}{'median calls':>14s}{'slowest 1 %':>14s}{'slowdown':>10s}")
    rows = [(n, stage[:, i]) for i, n in enumerate(names)] + [("the rest", rest), ("whole", wall)]
    for name, values in rows:
        a, b = values[mid].mean(), values[slow].mean()
        print(f"{name:24s}{a:14.1f}{b:14.1f}{b / a:9.2f}×")
    where = np.flatnonzero(slow)
    clustered = int(np.sum(np.diff(where) <= 10))
    print(f"\n{clustered} of the {len(where)} slowest calls come within 10 calls of another one")
    print(
        f"the garbage collector ran during {len(set(collected))} calls, "
        f"{len(set(collected) & set(where.tolist()))} of them among the slowest"
    )


if __name__ == "__main__":
    main()
