"""``FilterConfig.keep_braking``: where no input meets every row, brake at least as hard as u_des.

Checked against an independent computation: the slack QP solved by Clarabel, then (where a row
needs slack and u_des brakes harder) the same objective minimised over ω alone by a dense grid
refined with a bounded scalar search (scipy), a instead fixed at a_des.
"""

import numpy as np
import pytest
import torch
from scipy.optimize import minimize_scalar

from racbf.control import FilterConfig, SafetyFilter, constraint_rows
from racbf.control.qp import solve_filter_qp
from racbf.control.road import RoadRows, road_rows

from .test_filter import random_scene

F64 = torch.float64
RHO = FilterConfig().slack_penalty


def _objective(u, u_des, lg, offset, used, weights):
    """‖u − u_des‖²_W + ρ Σ max(0, −(lg·u + offset)) of one agent."""
    value = lg @ u + offset
    return float(
        weights @ (u - u_des) ** 2 + RHO * np.where(used, np.maximum(-value, 0.0), 0.0).sum()
    )


def _best_yaw_rate(a, u_des, lg, offset, used, weights, box):
    """argmin over ω in the box of the objective with a fixed (grid, then bounded refinement)."""

    def f(w):
        return _objective(np.array((a, w)), u_des, lg, offset, used, weights)

    grid = np.linspace(box[0], box[1], 4001)
    k = int(np.argmin([f(w) for w in grid]))
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)]
    best = minimize_scalar(f, bounds=(lo, hi), method="bounded", options={"xatol": 1e-12})
    return min((best.x, grid[k]), key=f)


@pytest.mark.parametrize("mode", ["even_split", "worst_case"])
def test_agents_that_need_slack_keep_the_driver_braking_and_the_best_yaw_rate(mode):
    states, ext, nbr, nbr_ext, mask, u_des = random_scene(11, batch=60, num=5, spread=8.0)
    u_des[:, 0] = torch.linspace(-9.0, 3.0, u_des.shape[0], dtype=F64)  # braking and not
    # without kink rows the filter's rows are constraint_rows' (one per neighbour); the rule on
    # the slack QP's input alone (the worst case's least-violating input: test_least_violation)
    cfg = FilterConfig(mode=mode, cost="acceleration", kink_margin=-1.0, least_violation=())
    rows = constraint_rows(states, ext, nbr, nbr_ext, mask, cfg)
    out = SafetyFilter(cfg)(states, ext, nbr, nbr_ext, mask, u_des)
    speed = np.maximum(np.abs(states[:, 2].numpy()), cfg.speed_floor)
    weights = np.stack((np.ones_like(speed), speed**2), -1)
    qp = solve_filter_qp(
        u_des, rows.lg, rows.offset, mask, solver="clarabel", input_weights=weights, tolerance=1e-10
    )
    box = cfg.bounds.yaw_rate
    kept = 0
    for b in range(states.shape[0]):
        lg, off, used = rows.lg[b].numpy(), rows.offset[b].numpy(), mask[b].numpy()
        ud, w = u_des[b].numpy(), weights[b]
        needs_slack = bool((qp.slack[b] > 1e-6).any())
        if needs_slack and ud[0] < float(qp.u[b, 0]) - 1e-6:
            kept += 1
            assert float(out.u[b, 0]) == pytest.approx(ud[0], abs=1e-9)
            ref = _best_yaw_rate(ud[0], ud, lg, off, used, w, box)
            got = _objective(out.u[b].numpy(), ud, lg, off, used, w)
            assert got <= _objective(np.array((ud[0], ref)), ud, lg, off, used, w) + 1e-6
            assert float(out.u[b, 1]) == pytest.approx(ref, abs=1e-4)
        else:  # the slack QP's input (Clarabel agrees to ~1e-5 where ρ·s dominates)
            torch.testing.assert_close(out.u[b], qp.u[b], atol=2e-4, rtol=1e-5)
    assert kept >= 3  # the rule was exercised


def highway_overtaken():
    """The ego (25 m/s) closing on a slower car 17 m ahead while a car overtakes at 30 m/s in
    the next lane 18 m behind; u_des brakes fully (state of a simulated highway scene)."""
    ego = torch.tensor([[149.0, 0.0, 25.0, 0.0]], dtype=F64)
    others = torch.tensor([[[166.0, 0.0, 16.9, 0.0], [131.1, 4.0, 29.8, 0.0]]], dtype=F64)
    ext = torch.tensor([[5.0, 2.0]], dtype=F64)
    return ego, ext, others, ext.expand(1, 2, 2).clone(), torch.ones(1, 2, dtype=torch.bool)


def right_edge(ego, ext, config):
    """The road rows of the lane's right edge, 1 m right of the ego's box (road on its left)."""
    edge = np.array([[[100.0, -2.0], [300.0, -2.0]]])
    return road_rows(
        ego.numpy(), ext.numpy(), edge, config.road.alpha, config.barrier.horizon, config.road
    )


def test_the_car_overtaking_beside_no_longer_takes_the_ego_braking_away():
    ego, ext, others, others_ext, mask = highway_overtaken()
    u_des = torch.tensor([[-9.0, 0.0]], dtype=F64)
    plain = FilterConfig(mode="even_split", cost="acceleration", keep_braking=False)
    road = right_edge(ego, ext, plain)
    assert bool(road.mask.any())
    slack_qp = SafetyFilter(plain)(ego, ext, others, others_ext, mask, u_des, None, road)
    rows = slack_qp.rows
    # the car ahead asks for braking, the one beside for acceleration (or a swerve to the
    # right, which the edge forbids): no input meets every row
    assert float(rows.lg[0, 0, 0]) < 0 < float(rows.lg[0, 1, 0])
    assert float(slack_qp.slack.sum() + slack_qp.road_slack.sum()) > 0.1
    assert float(slack_qp.u[0, 0]) > -5.0  # the slack QP brakes far less than the driver
    kept = SafetyFilter(FilterConfig(mode="even_split", cost="acceleration"))(
        ego, ext, others, others_ext, mask, u_des, None, road
    )
    assert float(kept.u[0, 0]) == pytest.approx(-9.0)
    # the row of the car ahead, the one the driver brakes for, holds with room to spare
    assert float(kept.constraint[0, 0]) > float(slack_qp.constraint[0, 0]) + 1.0


def test_feasible_rows_and_harder_braking_filters_are_left_alone():
    ego, ext, others, others_ext, mask = highway_overtaken()
    cfg = FilterConfig(mode="even_split", cost="acceleration")
    plain = FilterConfig(mode="even_split", cost="acceleration", keep_braking=False)
    # only the car ahead: every row can be met, the filter is the plain QP
    one = (ego, ext, others[:, :1], others_ext[:, :1], mask[:, :1])
    for u_des in ((-9.0, 0.0), (2.0, 0.1)):
        u = torch.tensor([u_des], dtype=F64)
        a = SafetyFilter(cfg)(*one, u)
        b = SafetyFilter(plain)(*one, u)
        assert float(a.slack.sum()) == 0.0
        torch.testing.assert_close(a.u, b.u)
    # infeasible (the edge forbids the swerve that meets both cars' rows), but the driver
    # accelerates: the slack QP's braking is kept
    road = right_edge(ego, ext, plain)
    u = torch.tensor([[2.0, 0.0]], dtype=F64)
    a = SafetyFilter(cfg)(ego, ext, others, others_ext, mask, u, None, road)
    b = SafetyFilter(plain)(ego, ext, others, others_ext, mask, u, None, road)
    assert float(b.slack.sum() + b.road_slack.sum()) > 0.1
    torch.testing.assert_close(a.u, b.u)


def test_road_rows_that_need_slack_count_too():
    """A road row no input can meet (its offset beyond what the box reaches) triggers the rule."""
    ego, ext, others, others_ext, mask = highway_overtaken()
    u_des = torch.tensor([[-6.0, 0.0]], dtype=F64)
    road = RoadRows(
        lg=np.array([[[0.0, 1.0]]]),
        offset=np.array([[-5.0]]),  # ω ≥ 5 rad/s: outside the box
        mask=np.ones((1, 1), dtype=bool),
        room=np.array([[-0.1]]),
    )
    one = (ego, ext, others[:, :1], others_ext[:, :1], mask[:, :1])
    cfg = FilterConfig(mode="even_split", cost="acceleration")
    out = SafetyFilter(cfg)(*one, u_des, None, road)
    assert float(out.road_slack[0]) > 0
    assert float(out.u[0, 0]) <= -6.0 + 1e-9
