"""Experiment: how the weights of the filter's cost ‖u − u_des‖²_W change the closed loop.

    python bench/experiments/filter_weights.py [--scenarios 8] [--workers 2]

Runs worst_case and even_split on the same simulated scenarios with the paper's unweighted cost
W = diag(1, 1), with yaw-rate deviations weighted 10³ and 10⁶, and with a smaller slack
penalty, and prints Table 1's metrics for each. This is the evidence behind
``racbf.pipelines.evaluate.EVAL_WEIGHTS``.
"""

from __future__ import annotations

import argparse
import time

from racbf.control.filter import FilterConfig
from racbf.pipelines.evaluate import EvaluationConfig, closed_loop_summary, evaluate_methods
from racbf.sim.scenarios import make_scenario_set

VARIANTS = {
    "W=(1,1) (paper)": FilterConfig(),
    "W=(1,1e3)": FilterConfig(input_weights=(1.0, 1e3)),
    "W=(1,1e3), rho=100": FilterConfig(input_weights=(1.0, 1e3), slack_penalty=100.0),
    "W=(1,1e6)": FilterConfig(input_weights=(1.0, 1e6)),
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
