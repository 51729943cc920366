"""Filter steps on simulated scenes held out of training, importable without torch (the
child process of tests/agents/test_torch_free.py imports this module)."""

from __future__ import annotations

import numpy as np

from tests.learn.scenes import traffic_scene

HELD_OUT_SEEDS = range(100, 106)
#: (scene seed, step) of ego agent 0 against the scene's other agents
STEPS = [(seed, t) for seed in HELD_OUT_SEEDS for t in range(2, 38, 2)]


def step_inputs(seed: int, t: int):
    """The ego (agent 0) of held-out scene ``seed`` at step ``t`` against its other agents:
    (scene, ego state, ego extent, others' states, others' extents, u_des, others' yaw rates);
    u_des is the logged input plus 2.5 m/s², accelerating into traffic."""
    scene = traffic_scene(seed, agents=6, steps=40)
    u_des = scene.inputs[0, t] + np.array([2.5, 0.0])
    return (
        scene,
        scene.states[0, t],
        scene.extents[0],
        scene.states[1:, t],
        scene.extents[1:],
        u_des,
        scene.inputs[1:, t, 1],
    )
