"""Infeasible filters, two options (off by default): ``FilterConfig.road_first`` holds the road
rows to their least worst violation instead of trading them for pair rows; ``least_violation``
takes the least-violating input group by group, not the ℓ1 slack QP's box corner.

Checked against an independent computation: the least worst violation min_u max_k
max(0, −(lg_k·u + offset_k)) over the box, a linear programme solved by scipy's HiGHS.
"""

from dataclasses import replace

import numpy as np
import pytest
import torch
from scipy.optimize import linprog

from racbf.agents.filtered import FilteredEgo
from racbf.control import FilterConfig, SafetyFilter, constraint_rows
from racbf.control.road import road_rows
from racbf.pipelines.evaluate import EvaluationConfig
from racbf.sim.rollout import RolloutConfig, rollout
from tests.forensics.scenes import make_scene, straight_map

from .test_filter import random_scene
from .test_keep_braking import highway_overtaken, right_edge

F64 = torch.float64
TOL = FilterConfig().violation_tolerance
LEAST = {"least_violation": ("worst_case",)}
ROAD_FIRST = {"road_first": ("worst_case",)}


def least_worst(lg: np.ndarray, offset: np.ndarray, box, hard=None) -> float:
    """min over the box of the worst violation of the rows ``lg [K, 2]``, ``offset [K]`` (LP in
    (a, ω, z)); ``hard`` = (lg, offset, cap): rows that must keep their violation ≤ cap."""
    a_ub = np.concatenate((-lg, -np.ones((len(lg), 1))), 1)
    b_ub = offset
    if hard is not None:
        h_lg, h_off, cap = hard
        a_ub = np.concatenate((a_ub, np.concatenate((-h_lg, np.zeros((len(h_lg), 1))), 1)))
        b_ub = np.concatenate((b_ub, h_off + cap))
    bounds = [box.accel, box.yaw_rate, (0.0, None)]
    result = linprog([0.0, 0.0, 1.0], A_ub=a_ub, b_ub=b_ub, bounds=bounds, method="highs")
    assert result.status == 0
    return float(result.fun)


def worst(lg, offset, u):
    return float(np.maximum(-(lg @ u + offset), 0.0).max(initial=0.0))


def test_infeasible_worst_case_agents_get_the_least_worst_violation():
    """First the rows of the cars braking does not help against (ahead, beside), then the
    others (behind: their rows rise with the ego's acceleration), each least-worst under the
    first group's bound."""
    states, ext, nbr, nbr_ext, mask, u_des = random_scene(5, batch=80, num=5, spread=7.0)
    cfg = FilterConfig(mode="worst_case", cost="acceleration", kink_margin=-1.0, **LEAST)
    rows = constraint_rows(states, ext, nbr, nbr_ext, mask, cfg)
    new = SafetyFilter(cfg)(states, ext, nbr, nbr_ext, mask, u_des)
    old = SafetyFilter(replace(cfg, least_violation=()))(states, ext, nbr, nbr_ext, mask, u_des)
    improved = behind_checked = 0
    for b in range(states.shape[0]):
        used = mask[b].numpy()
        lg, off = rows.lg[b].numpy()[used], rows.offset[b].numpy()[used]
        if float(old.slack[b].sum()) <= 1e-6:  # feasible: the QP's input, untouched
            torch.testing.assert_close(new.u[b], old.u[b])
            continue
        u, first = new.u[b].numpy(), lg[:, 0] <= 0.0
        best = least_worst(lg[first], off[first], cfg.bounds) if first.any() else 0.0
        assert worst(lg[first], off[first], u) <= best + TOL + 1e-6
        improved += worst(lg[first], off[first], old.u[b].numpy()) > best + 2 * TOL
        if (~first).any():
            hard = (lg[first], off[first], best + TOL)
            best_behind = least_worst(lg[~first], off[~first], cfg.bounds, hard)
            assert worst(lg[~first], off[~first], u) <= best_behind + TOL + 1e-6
            behind_checked += 1
    assert improved >= 5  # the slack QP's input was worse than least-violating there
    assert behind_checked >= 5


def two_edges(ego, ext, config, left=5.85):
    """Road rows of a two-lane road between y = −2 and y = ``left`` (road on the left of each)."""
    edges = np.array([[[100.0, -2.0], [300.0, -2.0]], [[300.0, left], [100.0, left]]])
    return road_rows(
        ego.numpy(), ext.numpy(), edges, config.road.alpha, config.barrier.horizon, config.road
    )


def test_the_road_is_not_traded_for_a_pair_row():
    """The worst case between a car ahead and one overtaking behind, in the left lane heading
    slightly right: the slack QP swung to ω_max, over the left edge (its ℓ1 sum counts a road row
    like a pair row); held road-first, the road rows keep their least worst violation."""
    ego, ext, others, others_ext, mask = highway_overtaken()
    ego[0, 1], ego[0, 3] = 3.7, -0.05
    cfg = FilterConfig(mode="worst_case", cost="acceleration", **ROAD_FIRST)
    road = two_edges(ego, ext, cfg)
    u_des = torch.tensor([[1.0, 0.0]], dtype=F64)
    args = (ego, ext, others, others_ext, mask, u_des, None, road)
    out = SafetyFilter(cfg)(*args)
    old = SafetyFilter(replace(cfg, road_first=()))(*args)
    used = road.mask[0]
    road_lg, road_off = road.lg[0][used], road.offset[0][used]
    assert float(out.slack.sum()) > 1.0  # the worst case cannot meet its pair rows here
    road_best = least_worst(road_lg, road_off, cfg.bounds)
    assert worst(road_lg, road_off, out.u[0].numpy()) <= road_best + TOL + 1e-6
    assert worst(road_lg, road_off, old.u[0].numpy()) > road_best + 0.5
    assert float(old.u[0, 1]) == pytest.approx(cfg.bounds.yaw_rate[1])
    # the pair rows lose nothing by it here (their ℓ1 sum even falls)
    assert float(out.slack.sum()) <= float(old.slack.sum())


def test_least_violating_input_holds_the_road_then_the_car_ahead():
    ego, ext, others, others_ext, mask = highway_overtaken()
    cfg = FilterConfig(mode="worst_case", cost="acceleration", kink_margin=-1.0, **LEAST)
    road = right_edge(ego, ext, cfg)
    u_des = torch.tensor([[1.0, 0.0]], dtype=F64)
    out = SafetyFilter(cfg)(ego, ext, others, others_ext, mask, u_des, None, road)
    rows = out.rows
    pair_lg, pair_off = rows.lg[0].numpy(), rows.offset[0].numpy()
    used = road.mask[0]
    road_lg, road_off = road.lg[0][used], road.offset[0][used]
    assert float(out.slack.sum()) > 1.0
    road_best = least_worst(road_lg, road_off, cfg.bounds)
    u = out.u[0].numpy()
    assert worst(road_lg, road_off, u) <= road_best + TOL + 1e-6
    first = pair_lg[:, 0] <= 0.0  # the car ahead, then the car overtaking from behind
    assert first.tolist() == [True, False]
    hard = (road_lg, road_off, road_best + TOL)
    pair_best = least_worst(pair_lg[first], pair_off[first], cfg.bounds, hard)
    assert worst(pair_lg[first], pair_off[first], u) <= pair_best + TOL + 1e-6


def test_braking_in_lane_wins_where_it_is_as_good():
    """A slower car 16 m ahead in a lane between two edges: no input meets its worst-case row;
    full braking with the driver's own steering is as good as any, so it is the one taken (the
    slack QP braked too, but steered where the rows' gradients pulled it)."""
    ego = torch.tensor([[0.0, 0.0, 15.0, 0.0]], dtype=F64)
    ext = torch.tensor([[4.5, 1.9]], dtype=F64)
    ahead = torch.tensor([[[16.0, 0.0, 5.0, 0.0]]], dtype=F64)
    mask = torch.ones(1, 1, dtype=torch.bool)
    cfg = FilterConfig(mode="worst_case", cost="acceleration", kink_margin=-1.0, **LEAST)
    edges = np.array([[[-100.0, -1.85], [300.0, -1.85]], [[300.0, 1.85], [-100.0, 1.85]]])
    road = road_rows(ego.numpy(), ext.numpy(), edges, cfg.road.alpha, cfg.barrier.horizon, cfg.road)
    u_des = torch.tensor([[1.0, 0.02]], dtype=F64)
    args = (ego, ext, ahead, ext[:, None], mask, u_des, None, road)
    out = SafetyFilter(cfg)(*args)
    old = SafetyFilter(replace(cfg, least_violation=()))(*args)
    assert float(out.slack[0, 0]) > 1.0 and float(out.road_slack[0]) == 0.0
    torch.testing.assert_close(out.u, torch.tensor([[cfg.bounds.accel[0], 0.02]], dtype=F64))
    assert abs(float(old.u[0, 1]) - 0.02) > 0.05


def test_a_worst_case_ego_between_two_cars_no_longer_steers_to_full_lock():
    """Closed loop on a straight two-lane road: a slower car 14 m ahead, a faster one 9 m
    behind (IDM traffic). The worst case's rows cannot all be met; the slack QP's input swung
    the wheel to ±ω_max, the least-violating one keeps the lane."""
    x0 = [[0.0, 0.0, 12.0, 0.0], [14.0, 0.0, 10.0, 0.0], [-9.0, 0.0, 14.0, 0.0]]
    scene = make_scene(
        "between", ["ego", "c1", "c2"], x0, np.zeros((3, 100, 2)), straight_map(300.0, 2)
    )
    ev = EvaluationConfig()
    config = RolloutConfig(neighbour_radius=ev.neighbour_radius, duration_s=8.0)
    base = replace(ev.filter, mode="worst_case")  # the option on and off
    runs = {
        lv: rollout(
            scene, FilteredEgo(replace(base, least_violation=lv)), config=config, nominal=ev.nominal
        )
        for lv in ((), ("worst_case",))
    }
    assert np.abs(runs[()].ego_inputs[:, 1]).max() > 0.7  # the old corner of the box
    new = runs[("worst_case",)]
    assert not new.collided and not new.off_road.any()
    assert np.abs(new.ego_inputs[:, 1]).max() < 0.1
    assert np.abs(new.ego_states[:, 1]).max() < 0.2  # in its lane


def test_least_violation_settings_are_checked():
    with pytest.raises(ValueError, match="least_violation"):
        FilterConfig(least_violation=("cautious",))
    with pytest.raises(ValueError, match="cautious"):
        FilterConfig(road_first=("cautious",))
    with pytest.raises(ValueError, match="violation_tolerance"):
        FilterConfig(violation_tolerance=0.0)
