"""Ray rollouts give exactly the serial results (one test: starting Ray takes a while)."""

from __future__ import annotations

import numpy as np
import pytest

from racbf.agents.filtered import FilteredPolicyFactory
from racbf.agents.nominal import NominalPolicyFactory
from racbf.control.filter import FilterConfig
from racbf.sim.rollout import RolloutResult, run_grid, run_scenarios
from racbf.sim.scenarios import ScenarioSpec, make_scenario_set


def _assert_same(a: RolloutResult, b: RolloutResult) -> None:
    assert a.scenario_id == b.scenario_id
    np.testing.assert_array_equal(a.ego_states, b.ego_states)
    np.testing.assert_array_equal(a.ego_inputs, b.ego_inputs)
    np.testing.assert_array_equal(a.scene.states, b.scene.states)
    assert (a.collided, a.collision_time) == (b.collided, b.collision_time)


def test_ray_matches_serial():
    """One queue for two policies on Ray gives each policy's serial results, in order."""
    ray = pytest.importorskip("ray")
    specs = [ScenarioSpec(s.kind, s.seed, duration_s=2.0) for s in make_scenario_set(3, 1)]
    factories = {
        "nominal": NominalPolicyFactory(),
        "worst_case": FilteredPolicyFactory(FilterConfig(mode="worst_case")),
    }
    serial = {
        name: run_scenarios(specs, f, workers=1, progress=False) for name, f in factories.items()
    }
    try:
        parallel = run_scenarios(specs, factories["nominal"], workers=2, progress=False)
        grid = run_grid(specs, factories, workers=2, progress=False)
    finally:
        ray.shutdown()
    assert [r.scenario_id for r in parallel] == [s.scenario_id for s in specs]
    for a, b in zip(serial["nominal"], parallel, strict=True):
        _assert_same(a, b)
    assert list(grid) == list(factories)
    for name in factories:
        assert len(grid[name]) == len(specs)
        for a, b in zip(serial[name], grid[name], strict=True):
            _assert_same(a, b)
    # the two policies drive differently, so a mix-up of their results would show
    assert any(
        not np.array_equal(a.ego_inputs, b.ego_inputs)
        for a, b in zip(serial["nominal"], serial["worst_case"], strict=True)
    )
