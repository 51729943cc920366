"""Experiment: how the weights of the filter's cost ‖u − u_des‖²_W change the closed loop.

    python bench/experiments/filter_weights.py [--scenarios 8] [--workers 2]

Runs worst_case and even_split on the same simulated scenarios with the paper's unweighted cost
W = diag(1, 1) without road rows, the former evaluation default (yaw-rate deviations weighted
10⁶, no road rows, no kink rows), and the acceleration cost (a vs v·ω) with and without the
road-boundary rows, and prints Table 1's metrics for each. This is the evidence behind
``racbf.pipelines.evaluate.EVAL_COST``.
"""

from __future__ import annotations

import argparse
import time

from racbf.control.filter import FilterConfig
from racbf.control.road import RoadConfig
from racbf.pipelines.evaluate import EvaluationConfig, closed_loop_summary, evaluate_methods
from racbf.sim.scenarios import make_scenario_set

NO_ROAD = RoadConfig(enabled=False)
VARIANTS = {
    "W=(1,1) (paper)": FilterConfig(road=NO_ROAD),
    "W=(1,1e6) (old)": FilterConfig(input_weights=(1.0, 1e6), road=NO_ROAD, kink_margin=-1.0),
    "accel, no road": FilterConfig(cost="acceleration", road=NO_ROAD),
    "accel + road": FilterConfig(cost="acceleration"),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", type=int, default=8)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    specs = make_scenario_set(args.scenarios, args.seed)
    keys = (
        "collision_rate",
        "off_road_fraction",
        "distance_covered",
        "mean_slack",
        "mean_intervention",
    )
    print(f"{args.scenarios} scenarios, seed {args.seed}")
    print(f"{'variant':<22} {'method':<11} " + " ".join(f"{k:>18}" for k in keys))
    for name, config in VARIANTS.items():
        start = time.perf_counter()
        results = evaluate_methods(
            specs,
            None,
            EvaluationConfig(
                methods=("worst_case", "even_split"), workers=args.workers, filter=config
            ),
            progress=False,
        )
        summary = closed_loop_summary(results, None)
        for method, metrics in summary["methods"].items():
            print(f"{name:<22} {method:<11} " + " ".join(f"{metrics[k]:>18.3f}" for k in keys))
        print(f"  ({time.perf_counter() - start:.0f} s)")


if __name__ == "__main__":
    main()
