"""Ray rollouts give exactly the serial results (one test: starting Ray takes a while)."""

from __future__ import annotations

import numpy as np
import pytest

from racbf.agents.nominal import NominalPolicyFactory
from racbf.sim.rollout import run_scenarios
from racbf.sim.scenarios import ScenarioSpec, make_scenario_set


def test_ray_matches_serial():
    ray = pytest.importorskip("ray")
    specs = [ScenarioSpec(s.kind, s.seed, duration_s=2.0) for s in make_scenario_set(3, 1)]
    serial = run_scenarios(specs, NominalPolicyFactory(), workers=1, progress=False)
    try:
        parallel = run_scenarios(specs, NominalPolicyFactory(), workers=2, progress=False)
    finally:
        ray.shutdown()
    assert [r.scenario_id for r in parallel] == [s.scenario_id for s in specs]
    for a, b in zip(serial, parallel, strict=True):
        np.testing.assert_array_equal(a.ego_states, b.ego_states)
        np.testing.assert_array_equal(a.ego_inputs, b.ego_inputs)
        np.testing.assert_array_equal(a.scene.states, b.scene.states)
        assert (a.collided, a.collision_time) == (b.collided, b.collision_time)
