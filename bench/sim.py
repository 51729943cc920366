"""Benchmark: closed-loop rollout cost and the unfiltered ego's collision rate.

    python bench/sim.py [--scenarios 12] [--repeats 2]

For each scenario kind, CPU seconds (process time, robust to other load on the machine) of:
highway-env's own Road stepping the same traffic for 100 steps (baseline, this run), our
vectorised TrafficRoad doing the same, building a world, and a full 100-step rollout with the
nominal controller (everything: traffic, u_des, observation with its Scene, unicycle step,
collision and off-road checks). Then the collision rate of the unfiltered nominal and of an ego
that brakes to a stop, on ``--scenarios`` scenarios of ``make_scenario_set(n, 0)``, and the time
to prepare the default ``sim`` demonstrations (8 scenes of 10 s).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from highway_env.road.road import Road, RoadNetwork

from racbf.agents.nominal import follow_nominal
from racbf.sim.metrics import aggregate_metrics
from racbf.sim.roads import PriorityRoad
from racbf.sim.rollout import rollout
from racbf.sim.scenarios import KINDS, ScenarioSpec, build_world, make_env, make_scenario_set
from racbf.sim.source import load_sim_scenes


def cpu(fn) -> float:
    t0 = time.process_time()
    fn()
    return time.process_time() - t0


def step_traffic(env, steps: int = 100) -> None:
    for _ in range(steps):
        env.road.act()
        env.road.step(0.1)


def on_stock_road(env):
    """The same traffic on highway-env's Road (its rules without our right-of-way changes)."""
    net = RoadNetwork()
    net.graph = env.road.network.graph
    road = Road(net, env.road.vehicles, env.road.objects, env.road.np_random)
    for v in road.vehicles + road.objects:
        v.road = road
    env.road = road
    return env


def brake_to_stop(obs):
    return np.array([max(-9.0, -obs.ego_state[2] / obs.dt), 0.0])


def timings(repeats: int) -> None:
    print("CPU s per 100 steps (median over seeds)")
    print(f"{'kind':<13}{'stock Road':>11}{'TrafficRoad':>12}{'build':>8}{'rollout':>9}")
    for kind in KINDS:
        specs = [ScenarioSpec(kind, 2 * k) for k in range(repeats * 2)]
        regulated = isinstance(make_env(specs[0]).road, PriorityRoad)
        stock = [cpu(lambda s=s: step_traffic(on_stock_road(make_env(s)))) for s in specs]
        ours = [cpu(lambda s=s: step_traffic(make_env(s))) for s in specs]
        build = [cpu(lambda s=s: build_world(s)) for s in specs]
        full = [cpu(lambda s=s: rollout(s, follow_nominal)) for s in specs]
        med = statistics.median
        note = "  (stock: highway-env's 2 Hz rules)" if regulated else ""
        print(
            f"{kind:<13}{med(stock):>11.3f}{med(ours):>12.3f}{med(build):>8.3f}"
            f"{med(full):>9.3f}{note}"
        )


def collision_rates(n: int) -> None:
    specs = make_scenario_set(n, 0)
    for name, controller in (("nominal (none)", follow_nominal), ("brake to stop", brake_to_stop)):
        results = [rollout(s, controller) for s in specs]
        per_kind = {k: np.mean([r.collided for r in results if r.kind == k]) for k in KINDS}
        m = aggregate_metrics(results)
        kinds = " ".join(f"{k} {v:.2f}" for k, v in per_kind.items())
        print(
            f"{name:<16} collision_rate {m['collision_rate']:.3f} ({kinds}), "
            f"distance {m['distance_covered']:.1f} m, off-road {m['off_road_fraction']:.3f}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", type=int, default=12)
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    timings(args.repeats)
    print(f"\nunfiltered ego on make_scenario_set({args.scenarios}, 0)")
    collision_rates(args.scenarios)
    t0, c0 = time.perf_counter(), time.process_time()
    scenes = load_sim_scenes()
    print(
        f"\nsim source, {len(scenes)} demonstrations of 10 s: "
        f"{time.process_time() - c0:.2f} s CPU, {time.perf_counter() - t0:.2f} s wall"
    )


if __name__ == "__main__":
    main()
