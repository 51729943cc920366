"""Benchmark: what numba's first call costs on a fresh copy of the code, and what the background
warm-up (:mod:`racbf.pipelines.warmup`) saves.

    python bench/compile.py [--repeats 1]

Each figure is the wall time of a fresh Python process with its own empty ``NUMBA_CACHE_DIR``
(a fresh copy of the code has none), all in this run, so they compare with each other:

* ``import``: importing the kernels' modules (``racbf.barrier_kernel``, ``racbf.control``);
* ``cold``: import + :func:`~racbf.pipelines.warmup.warm_kernels` with an empty cache (every
  kernel compiled: the barrier kernel's serial and threaded loops, the QP);
* ``warm``: the same once the cache holds them (loaded, not compiled);
* ``cold, one rollout``: a 2 s even-split rollout in a process with an empty cache (it compiles
  what it calls), against ``warm, one rollout``: the same after the warm-up has run.

The cold − warm difference is what every process that starts before the cache is written pays
(the demo's main process and each Ray worker, before this warm-up).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time

IMPORT = "import racbf.barrier_kernel, racbf.control"
WARM = "from racbf.pipelines.warmup import warm_kernels; warm_kernels()"
ROLLOUT = """
from racbf.agents.filtered import FilteredEgo
from racbf.control.filter import FilterConfig
from racbf.sim.rollout import rollout
from racbf.sim.scenarios import ScenarioSpec, make_scenario_set
spec = make_scenario_set(3, 0)[2]
rollout(ScenarioSpec(spec.kind, spec.seed, duration_s=2.0), FilteredEgo(FilterConfig(mode="even_split")))
"""


def _seconds(code: str, cache: str) -> float:
    env = {**os.environ, "NUMBA_CACHE_DIR": cache}
    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], env=env, check=True)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=1)
    args = parser.parse_args()
    rows: dict[str, list[float]] = {}
    for _ in range(args.repeats):
        with tempfile.TemporaryDirectory() as a, tempfile.TemporaryDirectory() as b:
            rows.setdefault("import", []).append(_seconds(IMPORT, a))
            rows.setdefault("cold (compile every kernel)", []).append(_seconds(WARM, a))
            rows.setdefault("warm (load every kernel)", []).append(_seconds(WARM, a))
            rows.setdefault("cold, one rollout", []).append(_seconds(ROLLOUT, b))
            rows.setdefault("warm, one rollout", []).append(_seconds(ROLLOUT, a))
    print(f"{'fresh process':<30} {'median s':>9}   ({args.repeats} repeat(s))")
    for name, values in rows.items():
        print(f"{name:<30} {statistics.median(values):>9.1f}")


if __name__ == "__main__":
    main()
