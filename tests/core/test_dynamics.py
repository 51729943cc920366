"""The unicycle step (eq. 10): numpy's one-state step against the torch step, bit for bit."""

from __future__ import annotations

import math

import numpy as np
import torch

from racbf.dynamics import StepOne, step, step_one


def test_step_one_is_the_torch_step_bit_for_bit():
    rng = np.random.default_rng(0)
    stepper = StepOne()  # its buffers reused
    for k in range(3000):
        state = np.array(
            [*rng.uniform(-500.0, 500.0, 2), rng.uniform(-5.0, 40.0), rng.uniform(-20.0, 20.0)]
        )
        yaw = (rng.uniform(-1, 1), rng.uniform(-2e-6, 2e-6), rng.normal(0, 1e-3), 0.0)[k % 4]
        control = np.array([rng.uniform(-8.0, 4.0), yaw])
        dt = 0.1 if k % 2 else float(rng.uniform(0.01, 0.5))
        expected = step(torch.as_tensor(state), torch.as_tensor(control), dt).numpy()
        assert step_one(state, control, dt).tobytes() == expected.tobytes()
        assert stepper(state, control, dt).tobytes() == expected.tobytes()


def test_step_one_by_hand():
    # straight: 10 m/s braking at 2 m/s² for 0.5 s covers 4.75 m
    out = step_one(np.array([1.0, 2.0, 10.0, 0.0]), np.array([-2.0, 0.0]), 0.5)
    np.testing.assert_allclose(out, [5.75, 2.0, 9.0, 0.0], atol=1e-12)
    # a quarter circle of radius v/ω = 10 m at constant speed
    out = step_one(np.array([0.0, 0.0, 5.0, 0.0]), np.array([0.0, 0.5]), math.pi)
    np.testing.assert_allclose(out, [10.0, 10.0, 5.0, 0.5 * math.pi], atol=1e-9)
