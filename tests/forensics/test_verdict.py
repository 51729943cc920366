"""The γ / RA-CBF verdict (racbf.forensics.verdict) on crashes with a known culprit."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from racbf.barrier import BarrierConfig, pairwise_barrier
from racbf.forensics import UNCLEAR, VerdictConfig, analyze_crash, even_split, find_crashes
from racbf.forensics.verdict import decide
from tests.forensics.scenes import ahead_gamma, pull_out, rear_end, role_gamma

PULL_OUT_ROLES = {"puller": 1.0, "crossing": -1.0}  # the car pulling out must yield


def _analysis(scene, gamma_fn, **config):
    return analyze_crash(scene, find_crashes(scene)[0], gamma_fn, VerdictConfig(**config))


@pytest.mark.parametrize("gamma_fn", [ahead_gamma, even_split], ids=["intuitive", "even"])
def test_rear_end_follower_is_culpable(gamma_fn):
    analysis = _analysis(rear_end(), gamma_fn)
    assert analysis.agents == ("leader", "follower")
    assert analysis.culpable == "follower"
    assert analysis.violation[1] > analysis.violation[0]
    assert "follower is culpable" in analysis.reasoning


def test_intuitive_gamma_makes_the_rear_end_clear_cut():
    intuitive, even = _analysis(rear_end(), ahead_gamma), _analysis(rear_end(), even_split)
    assert np.all(intuitive.gamma[:, 1] > intuitive.gamma[:, 0])  # the follower sees the leader
    assert intuitive.margin > even.margin
    assert intuitive.margin > 0.8
    assert "γ(follower) was the larger" in intuitive.reasoning
    assert "evenly" in even.reasoning


@pytest.mark.parametrize(
    "gamma_fn", [role_gamma(PULL_OUT_ROLES), even_split], ids=["intuitive", "even"]
)
def test_pull_out_puller_is_culpable(gamma_fn):
    analysis = _analysis(pull_out(), gamma_fn)
    assert analysis.culpable == "puller"
    assert analysis.margin >= 0.5


def test_gamma_that_blames_the_leader_flips_the_verdict():
    # γ puts a very large burden on the leader: it fails its (impossible) share, as the rule says
    analysis = _analysis(rear_end(), role_gamma({"leader": 6.0, "follower": -6.0}))
    assert analysis.culpable == "leader"
    assert "γ(leader) was the larger" in analysis.reasoning


def test_window_and_series_shapes():
    scene = rear_end()
    crash = find_crashes(scene)[0]
    analysis = analyze_crash(scene, crash, even_split, VerdictConfig(window=2.0))
    assert len(analysis.steps) == 20
    assert analysis.steps[-1] == crash.step - 1
    assert np.allclose(analysis.times, (analysis.steps - crash.step) * 0.1)
    assert analysis.gamma.shape == analysis.constraint.shape == (20, 2)
    assert np.allclose(analysis.inputs[:, 1, 0], 2.0) and np.allclose(analysis.inputs[:, 0], 0.0)
    assert np.allclose(analysis.constraint, analysis.even_split)  # γ ≡ 0


def _constraint_by_autograd(scene, a, b, t, gamma_a, gamma_b, alpha):
    """c_k − γ_k from autograd through the torch barrier (not the analytic Lie derivatives)."""
    x = torch.tensor(scene.states[[a, b], t], dtype=torch.float64, requires_grad=True)
    ext = torch.tensor(scene.extents[[a, b]], dtype=torch.float64)
    h = pairwise_barrier(x[0], x[1], ext[0], ext[1], BarrierConfig(backend="torch"))
    grad = torch.autograd.grad(h, x)[0].numpy()
    xs = scene.states[[a, b], t]
    f = np.stack(
        [xs[:, 2] * np.cos(xs[:, 3]), xs[:, 2] * np.sin(xs[:, 3]), np.zeros(2), np.zeros(2)], -1
    )
    lf_h = float((grad * f).sum())
    u = scene.inputs[[a, b], t]
    lg_u = (grad[:, 2:] * u).sum(-1)
    return lg_u + 0.5 * (alpha * h.item() + lf_h) - np.array([gamma_a, gamma_b])


def test_constraint_values_and_violation_against_autograd():
    scene = pull_out()
    analysis = _analysis(scene, role_gamma(PULL_OUT_ROLES), alpha=0.7)
    crash = analysis.crash
    expected = np.stack(
        [
            _constraint_by_autograd(scene, crash.agent_a, crash.agent_b, t, -1.0, 1.0, 0.7)
            for t in analysis.steps
        ]
    )
    assert np.allclose(analysis.constraint, expected, atol=1e-6)
    violation = np.clip(-expected, 0, None).sum(0) * 0.1
    assert np.allclose(analysis.violation, violation, atol=1e-6)


def test_decision_rule():
    config = VerdictConfig(unclear_margin=0.2, min_violation=1e-3)
    assert decide((0.0, 0.0), ("a", "b"), config) == (UNCLEAR, 0.0)
    assert decide((1.0, 0.9), ("a", "b"), config)[0] == UNCLEAR
    culpable, margin = decide((0.2, 1.0), ("a", "b"), config)
    assert culpable == "b" and margin == pytest.approx(0.8)
    assert decide((5e-4, 0.0), ("a", "b"), config)[0] == UNCLEAR  # neither noticeably
    with pytest.raises(ValueError):
        VerdictConfig(unclear_margin=1.5)


def test_crash_without_history_is_unclear():
    scene = rear_end()
    crash = find_crashes(scene)[0]
    late = analyze_crash(scene, crash, even_split, VerdictConfig(window=3.0))
    valid = scene.valid.copy()
    valid[0, : crash.step] = False  # the leader appears only at contact
    from racbf.data.scene import Scene

    hidden = Scene(**{**scene.__dict__, "valid": valid})
    analysis = analyze_crash(hidden, find_crashes(hidden)[0], even_split)
    assert len(late.steps) == 30
    assert analysis.culpable == UNCLEAR and len(analysis.steps) == 0
    assert "not both observed" in analysis.reasoning and "already overlapped" in analysis.reasoning
