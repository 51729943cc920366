"""Experiment: closed-loop wall time of the learned filter with γ every step vs held.

    python bench/experiments/gamma_rate.py --model RUN [--scenarios 12] [--every 5,1]

Runs the ``learned`` method on the same simulated scenarios once per ``gamma_every`` value (one
worker, so the times compare) and prints the wall and CPU (process) time — CPU time is the one
to compare on a machine shared with other jobs —, the share spent evaluating γ, the ratio to the
first value's times and the closed-loop metrics.
"""

from __future__ import annotations

import argparse
import time

from racbf.agents import filtered
from racbf.pipelines.evaluate import EvaluationConfig, closed_loop_summary, evaluate_methods
from racbf.sim.scenarios import make_scenario_set


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", required=True)
    parser.add_argument("--scenarios", type=int, default=12)
    parser.add_argument("--every", default="5,1")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    specs = make_scenario_set(args.scenarios, args.seed)
    spent = [0.0]
    original = filtered.FilteredEgo.gamma

    def timed(self, obs):
        start = time.perf_counter()
        try:
            return original(self, obs)
        finally:
            spent[0] += time.perf_counter() - start

    filtered.FilteredEgo.gamma = timed  # type: ignore[method-assign]
    filtered.shared_scene_gamma(args.model)  # load once, outside the timings
    # one rollout first: compiled kernels and lazy imports load outside the timings
    evaluate_methods(specs[:1], args.model, EvaluationConfig(methods=("learned",), gifs=0), False)
    first: tuple[float, float] | None = None
    for every in (int(e) for e in args.every.split(",")):
        spent[0] = 0.0
        start, cpu = time.perf_counter(), time.process_time()
        results = evaluate_methods(
            specs,
            args.model,
            EvaluationConfig(methods=("learned",), gamma_every=every, gifs=0),
            progress=False,
        )
        wall, cpu = time.perf_counter() - start, time.process_time() - cpu
        first = first or (wall, cpu)
        metrics = closed_loop_summary(results, None)["methods"]["learned"]
        print(
            f"gamma_every={every}: {wall:.1f} s wall ({wall / first[0]:.2f}×), {cpu:.1f} s CPU "
            f"({cpu / first[1]:.2f}×), {spent[0]:.1f} s in γ; "
            f"collision_rate={metrics['collision_rate']:.3f} "
            f"off_road={metrics['off_road_fraction']:.4f} "
            f"distance={metrics['distance_covered']:.1f}",
            flush=True,
        )


if __name__ == "__main__":
    main()
