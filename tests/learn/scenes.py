"""Small hand-made scenes for the learning tests (straight two-lane road with a map)."""

from __future__ import annotations

import numpy as np

from racbf.data.scene import Lane, Scene, SceneMap


def road_map(length: float = 200.0) -> SceneMap:
    """A straight two-lane road along +x with lane lines and one crossing."""
    area = np.array([[-20.0, -4.0], [length, -4.0], [length, 4.0], [-20.0, 4.0]])
    lanes = [
        Lane(
            np.array([[-20.0, y], [length, y]]),
            np.array([[-20.0, y + 1.75], [length, y + 1.75]]),
            np.array([[-20.0, y - 1.75], [length, y - 1.75]]),
            f"lane{k}",
        )
        for k, y in enumerate((-1.75, 1.75))
    ]
    crossing = np.array([[60.0, -4.0], [64.0, -4.0], [64.0, 4.0], [60.0, 4.0]])
    return SceneMap([area], lanes, [crossing])


def traffic_scene(
    seed: int, agents: int = 5, steps: int = 30, with_map: bool = True, scene_id: str | None = None
) -> Scene:
    """Cars driving along the road with random speeds, small weaving and random inputs."""
    rng = np.random.default_rng(seed)
    t = np.arange(steps) * 0.1
    states = np.zeros((agents, steps, 4))
    for a in range(agents):
        v = rng.uniform(4.0, 12.0)
        states[a, :, 0] = a * rng.uniform(7.0, 12.0) + v * t
        states[a, :, 1] = rng.choice([-1.75, 1.75]) + 0.2 * np.sin(t + a)
        states[a, :, 2] = v + rng.normal(0, 0.3, steps)
        states[a, :, 3] = rng.normal(0, 0.03, steps)
    inputs = np.stack(
        [rng.normal(0, 1.5, (agents, steps)), rng.normal(0, 0.05, (agents, steps))], -1
    )
    return Scene(
        scene_id or f"road{seed}",
        0.1,
        t,
        [f"car{a}" for a in range(agents)],
        ["vehicle"] * agents,
        np.tile([4.5, 1.9], (agents, 1)),
        states,
        inputs,
        np.ones((agents, steps), bool),
        road_map() if with_map else None,
    )
