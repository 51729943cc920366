"""Responsibility loss (racbf.learn.loss) against explicit per-sample loops."""

from __future__ import annotations

import math

import pytest
import torch

from racbf.learn.loss import LossConfig, hinge, responsibility_loss, violation_counts


def loop_loss(g_i, g_j, c_i, c_j, cfg: LossConfig) -> float:
    """ℒ written out sample by sample (mean over pairs, RMS norm)."""

    def h(z, slope):
        return z if z > 0 else slope * z

    n = len(g_i)
    norm = math.sqrt(sum(g * g for g in list(g_i) + list(g_j)) / (2 * n))
    cons = (
        sum(
            h(g_i[k] - c_i[k], cfg.constraint_slope) + h(g_j[k] - c_j[k], cfg.constraint_slope)
            for k in range(n)
        )
        / n
    )
    sums = sum(h(-(g_i[k] + g_j[k]), cfg.sum_slope) for k in range(n)) / n
    like = -sum(g_i[k] + g_j[k] for k in range(n)) / n
    return cfg.lambda0 * norm + cfg.lambda1 * cons + cfg.lambda2 * sums + cfg.lambda3 * like


def test_paper_defaults():
    cfg = LossConfig()
    assert (cfg.lambda1, cfg.lambda2, cfg.lambda3, cfg.alpha) == (1.0, 10.0, 0.0025, 0.5)


@pytest.mark.parametrize(
    "cfg",
    [
        LossConfig(),
        LossConfig(lambda0=1.0),
        LossConfig(lambda0=0.3, constraint_slope=0.1, sum_slope=0.01),
    ],
)
def test_loss_matches_loop(cfg):
    gen = torch.Generator().manual_seed(3)
    g_i, g_j, c_i, c_j = (torch.randn(17, generator=gen, dtype=torch.float64) for _ in range(4))
    got = responsibility_loss(g_i, g_j, c_i, c_j, cfg).total.item()
    want = loop_loss(g_i.tolist(), g_j.tolist(), c_i.tolist(), c_j.tolist(), cfg)
    assert got == pytest.approx(want, rel=1e-12)


def test_penalised_sum_replaces_only_the_lambda2_term():
    g = torch.tensor([0.5, 0.2]), torch.tensor([-0.1, 0.4])
    c = torch.tensor([1.0, 1.0]), torch.tensor([1.0, 1.0])
    raw = torch.tensor([-1.0, 2.0])
    base = responsibility_loss(*g, *c)
    moved = responsibility_loss(*g, *c, penalised_sum=raw)
    assert moved.sum.item() == pytest.approx(0.5)  # [1]+ and [-2]+ averaged
    assert (moved.total - base.total).item() == pytest.approx(10 * (0.5 - base.sum.item()))


def test_gradients_push_gamma_to_the_tightest_feasible_value():
    # satisfied constraint: only the λ3 term acts, pushing γ up; violated: the hinge pulls down
    g = torch.tensor([0.0, 2.0], requires_grad=True)
    one = torch.tensor([1.0])
    responsibility_loss(g[:1], g[1:], one, one, LossConfig(lambda3=0.01)).total.backward()
    assert g.grad[0].item() == pytest.approx(-0.01)  # −λ3 per pair (batch of one)
    assert g.grad[1].item() == pytest.approx(1.0 - 0.01)  # λ1 − λ3


def test_hinge_and_counts():
    z = torch.tensor([-2.0, 0.0, 3.0])
    assert torch.equal(hinge(z, 0.0), torch.tensor([0.0, 0.0, 3.0]))
    assert torch.allclose(hinge(z, 0.1), torch.tensor([-0.2, 0.0, 3.0]))
    counts = violation_counts(
        torch.tensor([0.5, -1.0]),
        torch.tensor([0.0, 2.0]),
        torch.tensor([0.4, -0.5]),
        torch.tensor([1.0, 1.0]),
        torch.tensor([-1.0, 1.0]),
        torch.tensor([-1.0, -2.0]),
    )
    assert {k: int(v) for k, v in counts.items()} == {
        "learned": 2,
        "even_split": 1,
        "worst_case": 3,
        "sum_negative": 0,
        "constraints": 4,
    }


def test_bad_loss_config():
    with pytest.raises(ValueError):
        LossConfig(lambda2=-1.0)
    with pytest.raises(ValueError):
        LossConfig(constraint_slope=1.5)


def test_nan_is_never_counted_as_satisfied():
    nan = float("nan")
    # pair 0: γ_i NaN (learned c_i − γ_i is NaN); pair 1: c_j NaN; pair 2: all fine and ≥ 0
    counts = violation_counts(
        torch.tensor([nan, 0.0, 0.1]),
        torch.tensor([0.0, 0.0, 0.1]),
        torch.tensor([1.0, 1.0, 1.0]),
        torch.tensor([1.0, nan, 1.0]),
        torch.tensor([nan, 1.0, 1.0]),
        torch.tensor([1.0, 1.0, nan]),
    )
    assert {k: int(v) for k, v in counts.items()} == {
        "learned": 2,
        "even_split": 1,
        "worst_case": 2,
        "sum_negative": 1,
        "constraints": 6,
    }
    # -0.0 and 0.0 satisfy c ≥ 0; only values known to be ≥ 0 do
    zero = violation_counts(
        torch.tensor([-0.0]),
        torch.tensor([0.0]),
        torch.tensor([0.0]),
        torch.tensor([-0.0]),
        torch.tensor([0.0]),
        torch.tensor([-0.0]),
    )
    assert sum(int(v) for k, v in zero.items() if k != "constraints") == 0
