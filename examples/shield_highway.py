"""Crashes on highway-v0 with and without the RA-CBF shield (racbf.sim.ShieldWrapper).

Two policies, each on ``--seeds N`` episodes (seeds 0..N−1) of highway-v0 with ContinuousAction
at 10 Hz, 30 vehicles, 20 s: full throttle straight ahead, and uniformly random actions. Prints
the number of episodes that end in a crash, unshielded and shielded.

The shield's filter is the worst case (eq. 6) by default: highway-env's traffic (IDM drivers)
never yields to a car behind it, so the even split (``--mode even_split``), which counts on the
other car doing half, lets the ego close in on a slower car ahead until they touch.

    python examples/shield_highway.py --seeds 20
"""

from __future__ import annotations

import argparse

import gymnasium
import highway_env  # noqa: F401 - registers the envs
import numpy as np

import racbf
from racbf.sim import ShieldWrapper

CONFIG = {
    "action": {"type": "ContinuousAction"},
    "policy_frequency": 10,
    "vehicles_count": 30,
    "duration": 20,
}


def full_throttle(rng: np.random.Generator) -> np.ndarray:
    return np.array([1.0, 0.0])


def uniform(rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(-1.0, 1.0, 2)


def crashed(policy, seed: int, mode: str | None) -> tuple[bool, int, int]:
    """(whether the episode ended in a crash, steps run, steps the shield changed); ``mode``:
    the shield's filter mode, None = unshielded."""
    env = gymnasium.make("highway-v0", config=CONFIG)
    if mode is not None:
        env = ShieldWrapper(env, racbf.SafetyFilter(mode=mode))
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    steps = changed = 0
    done = False
    info: dict = {}
    while not done:
        _, _, terminated, truncated, info = env.step(policy(rng))
        steps += 1
        changed += bool(info.get("racbf", {}).get("intervened", False))
        done = terminated or truncated
    env.close()
    return bool(info["crashed"]), steps, changed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20, help="episodes per policy (seeds 0..N-1)")
    parser.add_argument(
        "--mode", default="worst_case", help="the shield's filter mode (worst_case, even_split)"
    )
    args = parser.parse_args()
    for name, policy in (("full throttle", full_throttle), ("uniform random", uniform)):
        plain = sum(crashed(policy, seed, None)[0] for seed in range(args.seeds))
        runs = [crashed(policy, seed, args.mode) for seed in range(args.seeds)]
        shielded = sum(c for c, _, _ in runs)
        share = sum(c for _, _, c in runs) / max(1, sum(s for _, s, _ in runs))
        print(
            f"{name}: crashes without shield {plain}/{args.seeds}, with shield ({args.mode}) "
            f"{shielded}/{args.seeds}; the shield changed {share:.0%} of the actions",
            flush=True,
        )


if __name__ == "__main__":
    main()
