"""racbf.sim.neighbour_kernel against the numpy expressions of the neighbour search."""

from __future__ import annotations

import numpy as np

from racbf.sim.neighbour_kernel import nearest_within


def test_nearest_within_is_numpys_search():
    rng = np.random.default_rng(2)
    for trial in range(200):
        count = int(rng.integers(0, 60))
        states = rng.uniform(-80, 80, (count, 4)) * np.exp(rng.uniform(-8, 2, (count, 1)))
        if count > 3:  # exact ties, on the radius and between agents
            states[1, :2] = states[0, :2]
            states[2, :2] = (30.0, 0.0)
        ego = np.array([rng.uniform(-5, 5), rng.uniform(-5, 5), 10.0, 0.3])
        if trial % 7 == 0:
            ego[:2] = 0.0
        radius = 30.0
        d = np.linalg.norm(states[:, :2] - ego[:2], axis=1)
        near = np.flatnonzero(d <= radius)
        want = near[np.argsort(d[near], kind="stable")]
        np.testing.assert_array_equal(nearest_within(states, ego, radius), want)
