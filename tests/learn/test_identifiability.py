"""Identifiability: γ learned from QP demonstrators recovers the known γ* (paper Sec. IV)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from racbf.barrier import barrier_terms
from racbf.data import pairs
from racbf.learn.annotate import SceneGamma
from racbf.learn.config import TrainConfig
from racbf.learn.deploy import load_gamma_model
from racbf.learn.identifiability import (
    DemoConfig,
    active_constraints,
    demonstrate,
    demonstration_scenes,
    evaluate_recovery,
    recovery,
    true_gamma,
)
from racbf.learn.model import ModelConfig
from racbf.learn.train import fit

DEMO = DemoConfig(scenes=4, steps=400, seed=0)


def test_true_gamma_sums_to_2g0_and_loads_the_car_behind():
    behind = torch.tensor([0.0, 0.0, 8.0, 0.0], dtype=torch.float64)
    ahead = torch.tensor([12.0, 0.5, 6.0, 0.05], dtype=torch.float64)
    g_b, g_a = true_gamma(behind, ahead, DEMO), true_gamma(ahead, behind, DEMO)
    assert float(g_b + g_a) == pytest.approx(2 * DEMO.g0, abs=1e-12) and g_b > g_a


def test_demonstrators_solve_the_ra_cbf_qp():
    (scene,) = demonstration_scenes(replace(DEMO, scenes=1, steps=300))
    _, _, active_i, active_j = active_constraints(scene, pairs(scene), DEMO)
    for active in (active_i, active_j):  # constraints bind often, not always
        assert 0.1 < float(active.double().mean()) < 0.6
    x = torch.as_tensor(scene.states)
    extent = torch.as_tensor(scene.extents[0]).expand(300, 2)
    rng = np.random.default_rng(5)
    u_des = torch.as_tensor(np.stack([rng.uniform(-2, 6, 300), rng.uniform(-0.3, 0.3, 300)], -1))
    u = demonstrate(x[0], x[1], u_des, extent, DEMO)
    terms = barrier_terms(x[0], x[1], extent, extent)
    base = 0.5 * (0.5 * terms.h + terms.lf_h) - true_gamma(x[0], x[1], DEMO)
    lg = terms.lg_i_h
    constraint = (lg * u).sum(-1) + base
    corners = torch.tensor(
        [[a, w] for a in (-9.0, 9.0) for w in (-np.pi / 4, np.pi / 4)], dtype=torch.float64
    )
    feasible = (lg @ corners.T).amax(-1) + base >= 0  # the box can satisfy the constraint
    assert float(feasible.double().mean()) > 0.95
    assert float(constraint[feasible].min()) > -1e-6
    # optimality against a brute-force grid of the input box
    a, w = np.meshgrid(np.linspace(-9, 9, 721), np.linspace(-np.pi / 4, np.pi / 4, 721))
    grid = torch.as_tensor(np.stack([a.ravel(), w.ravel()], -1))
    binding = torch.nonzero(feasible & (constraint.abs() < 1e-6)).flatten()
    assert len(binding) > 20
    for k in binding[:10].tolist() + torch.nonzero(constraint > 1e-3).flatten()[:5].tolist():
        ok = grid[(grid @ lg[k] + base[k]) >= 0]
        best = ((ok - u_des[k]) ** 2).sum(-1).min()
        assert float(((u[k] - u_des[k]) ** 2).sum()) <= float(best) + 1e-9


def test_recovery_metric_on_known_answers():
    star = torch.tensor([0.5, -0.2, 0.3]), torch.tensor([-0.1, 0.4, 0.1])
    active = torch.tensor([True, True, False]), torch.tensor([False, True, True])
    assert recovery(star, star, active).sign_agreement == 1.0
    assert recovery((star[1], star[0]), star, active).sign_agreement == 0.0
    assert recovery(star, star, active).gamma_correlation > 0.999


def test_gamma_is_recovered_from_demonstrations(tmp_path):
    scenes = demonstration_scenes(DEMO)
    model = ModelConfig(encoder="none", lane_features=False)
    config = TrainConfig(model=model, epochs=15, steps_per_batch=64, step_stride=1)
    fit(scenes, [pairs(s) for s in scenes], tmp_path / "run", config, progress=False)
    test = demonstration_scenes(replace(DEMO, seed=1000, scenes=2))
    rec = evaluate_recovery(SceneGamma(load_gamma_model(tmp_path / "run")), test, DEMO)
    assert rec.pairs > 200
    assert rec.sign_agreement >= 0.9
    assert rec.difference_correlation > 0.8
    assert rec.gamma_correlation > 0.8
