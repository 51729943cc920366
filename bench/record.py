"""Benchmark: the cost of a Rerun recording (``--record``) against the rollouts it records.

    python bench/record.py [--scenarios 3] [--method even_split]

Rolls ``--scenarios`` simulated scenarios (``make_scenario_set(n, 0)``, 10 s each) out under
one filter, then logs them with :func:`racbf.viz.rerun_log.log_evaluation` into a file; prints
both CPU times (process time, robust to other load on the machine) and their ratio (target
≤ 10 %). Both are measured warm: one rollout and its recording run first, which compiles the
kernels and imports what the first recording imports (rerun, and sympy through torch's shape
broadcasting: about 1 s once per process, printed apart).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from racbf.pipelines.evaluate import EvaluationConfig, evaluate_methods
from racbf.sim.scenarios import make_scenario_set
from racbf.viz.rerun_log import log_evaluation, recording


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", type=int, default=3)
    parser.add_argument("--method", default="even_split")
    args = parser.parse_args()
    config = EvaluationConfig(methods=(args.method,), gifs=0)
    specs = make_scenario_set(args.scenarios, 0)
    filt = config.filter
    warm = evaluate_methods(specs[:1], None, config, progress=False)  # compiles the kernels
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.process_time()
        with recording(Path(tmp) / "warm.rrd") as stream:
            log_evaluation(stream, warm, {}, filt.alpha, filt.barrier)
        first_s = time.process_time() - t0
    t0 = time.process_time()
    results = evaluate_methods(specs, None, config, progress=False)
    rollout_s = time.process_time() - t0
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "run.rrd"
        t0 = time.process_time()
        with recording(path) as stream:
            log_evaluation(stream, results, {}, filt.alpha, filt.barrier)
        record_s = time.process_time() - t0
        size = path.stat().st_size
    print(f"{args.scenarios} scenarios × {args.method}:")
    print(f"  rollouts   {rollout_s:7.2f} s CPU")
    print(f"  recording  {record_s:7.2f} s CPU ({size / 1e6:.1f} MB)")
    print(f"  ratio      {100 * record_s / rollout_s:7.1f} %")
    print(
        f"  (the first recording of the process, one scenario, imports included: {first_s:.2f} s)"
    )


if __name__ == "__main__":
    main()
