"""Closed-loop sanity: a faster follower behind a slower leader, both filtered (Sec. V-C)."""

import pytest
import torch

from racbf.barrier import pairwise_barrier
from racbf.constraints import InputBounds
from racbf.control import FilterConfig, SafetyFilter, scene_neighbours
from racbf.dynamics import step
from racbf.geometry import box_signed_distance

F64 = torch.float64
EXTENTS = torch.tensor([[4.5, 1.9], [4.5, 1.9]], dtype=F64)
# follower wants +1 m/s² (the paper's irresponsible ego), the leader cooperates with u_des = 0
U_DES = torch.tensor([[1.0, 0.0], [0.0, 0.0]], dtype=F64)


def roll_out(
    config, gap=15.5, v_follow=15.0, v_lead=5.0, lateral=0.0, dt=0.1, horizon=10.0, heading_lead=0.0
):
    """Both cars on the x axis heading +x; returns per-step h, box distance, follower inputs."""
    x = torch.tensor(
        [[0.0, 0.0, v_follow, 0.0], [gap + 4.5, lateral, v_lead, heading_lead]], dtype=F64
    )
    assert pairwise_barrier(x[0], x[1], EXTENTS[0], EXTENTS[1]) > 2.0
    filt = SafetyFilter(config)
    hs, gaps, accel = [], [], []
    for _ in range(round(horizon / dt)):
        nb = scene_neighbours(x, EXTENTS)
        out = filt(x, EXTENTS, nb.states, nb.extents, nb.mask, U_DES)
        x = step(x, out.u, dt)
        hs.append(float(pairwise_barrier(x[0], x[1], EXTENTS[0], EXTENTS[1])))
        gaps.append(
            float(box_signed_distance(x[0, :2], x[0, 3], EXTENTS[0], x[1, :2], x[1, 3], EXTENTS[1]))
        )
        accel.append(float(out.u[0, 0]))
    return hs, gaps, accel


# starts well inside the safe set (h ≥ 2). Near h = 0 one 10 Hz step can end slightly below 0,
# the CBF condition being imposed at the samples only: gap 15.5 m, 15 m/s behind a stopped car
# 0.5 m to the side starts at h = 0.05 and dips to −0.005 after the first step.
@pytest.mark.parametrize(
    "start",
    [
        {},
        {"gap": 30.0, "v_follow": 25.0, "v_lead": 0.0},
        {"gap": 30.0, "v_lead": 0.0, "lateral": 0.5},
    ],
)
def test_even_split_keeps_the_follower_safe_at_10hz(start):
    hs, gaps, accel = roll_out(FilterConfig(mode="even_split"), **start)
    assert min(hs) >= 0.0 and min(gaps) > 0.0
    assert min(accel) < 1.0 - 0.5  # the filter did change the desired +1 m/s²
    _, free_gaps, _ = roll_out(FilterConfig(mode="none"), **start)
    assert min(free_gaps) < 0.0  # unfiltered, the same start ends in a collision


@pytest.mark.parametrize(
    ("mode", "dt"), [("even_split", 0.1), ("even_split", 0.02), ("worst_case", 0.1)]
)
def test_braking_only_keeps_h_nonnegative(mode, dt):
    """Steering disabled (yaw-rate box {0}): h is smooth along the reachable states."""
    cfg = FilterConfig(mode=mode, bounds=InputBounds(yaw_rate=(0.0, 0.0)))
    hs, gaps, accel = roll_out(cfg, dt=dt)
    assert min(hs) >= 0.0 and min(gaps) > 0.0 and min(accel) < 0.0


def test_heading_margin_keeps_h_nonnegative_at_50hz():
    hs, gaps, _ = roll_out(FilterConfig(heading_margin=0.8 * 0.02), dt=0.02)
    assert min(hs) >= 0.0 and min(gaps) > 0.0


def test_single_row_filter_at_50hz_with_steering():
    """The default filter (one row per neighbour plus the kink rows) keeps h ≥ 0 with steering."""
    hs, gaps, _ = roll_out(FilterConfig(), dt=0.02)
    assert min(hs) >= 0.0 and min(gaps) > 0.0


def test_without_kink_rows_the_single_gradient_filter_lets_h_fall():
    """The failure the kink rows fix: trusting the one-sided gradient, h falls below 0."""
    hs, _, _ = roll_out(FilterConfig(kink_margin=-1.0), dt=0.02)
    assert min(hs) < 0.0


def test_kink_rows_keep_h_nonnegative_off_parallel_at_10hz():
    """Leader 0.03 rad off parallel (a kink one step away) and the acceleration cost."""
    cfg = FilterConfig(cost="acceleration")
    hs, gaps, _ = roll_out(cfg, heading_lead=0.03)
    assert min(hs) >= 0.0 and min(gaps) > 0.0
