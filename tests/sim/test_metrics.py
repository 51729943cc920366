"""Closed-loop metrics against hand-computed cases and shapely."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import shapely
import torch

from racbf.agents.base import PolicyOutput
from racbf.data.scene import Scene, SceneMap
from racbf.geometry import box_corners_np as box_corners
from racbf.geometry import box_signed_distance
from racbf.sim.metrics import (
    METRIC_KEYS,
    aggregate_metrics,
    drivable_area,
    fault_rates,
    off_road_flags,
    path_length,
    rollout_metrics,
)
from racbf.sim.overlap_kernel import separation
from racbf.sim.rollout import RolloutResult, first_overlap

SQUARE = SceneMap(drivable_areas=[np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])])


def test_box_corners_by_hand():
    c = box_corners(np.array([1.0, 2.0, 0.0, np.pi / 2]), np.array([4.0, 2.0]))
    # heading +y: the length runs along y, the width along x
    assert sorted(map(tuple, np.round(c, 9))) == [(0.0, 0.0), (0.0, 4.0), (2.0, 0.0), (2.0, 4.0)]


def test_off_road_box_hanging_off_the_road():
    area = drivable_area(SQUARE)
    extent = np.array([4.0, 2.0])
    states = np.array(
        [
            [5.0, 5.0, 0.0, 0.0],  # well inside
            [8.0, 5.0, 0.0, 0.0],  # front edge exactly on the boundary x = 10: on the road
            [9.5, 5.0, 0.0, 0.0],  # front 1.5 m beyond x = 10
            [9.5, 5.0, 0.0, np.pi / 2],  # turned: x spans 8.5..10.5
            [5.0, 9.5, 0.0, 0.0],  # y spans 8.5..10.5
            [5.0, 8.0, 0.0, 0.0],  # y spans 7..9
        ]
    )
    assert off_road_flags(states, extent, area).tolist() == [False, False, True, True, True, False]


def test_off_road_union_of_two_lanes_has_no_seam():
    lanes = SceneMap(
        drivable_areas=[
            np.array([[0, 0], [50, 0], [50, 4], [0, 4]], float),
            np.array([[0, 4], [50, 4], [50, 8], [0, 8]], float),
        ]
    )
    # a car straddling the shared boundary is on the road; one beyond y = 8 is not
    states = np.array([[25.0, 4.0, 0.0, 0.0], [25.0, 7.5, 0.0, 0.0]])
    flags = off_road_flags(states, np.array([4.5, 2.0]), drivable_area(lanes))
    assert flags.tolist() == [False, True]


def test_path_length_of_known_trajectories():
    assert path_length(np.array([[0.0, 0.0], [3.0, 4.0], [3.0, 10.0]])) == pytest.approx(11.0)
    phi = np.linspace(0.0, np.pi / 2, 2001)
    arc = 10.0 * np.stack([np.cos(phi), np.sin(phi)], -1)
    assert path_length(arc) == pytest.approx(5.0 * np.pi, rel=1e-6)


def test_first_overlap_agrees_with_shapely():
    rng = np.random.default_rng(3)
    ego_extent = np.array([4.8, 2.0])
    agree = 0
    for _ in range(300):
        ego = np.array([0.0, 0.0, 0.0, rng.uniform(-np.pi, np.pi)])
        others = np.column_stack(
            [
                rng.uniform(-6, 6, 4),
                rng.uniform(-6, 6, 4),
                np.zeros(4),
                rng.uniform(-np.pi, np.pi, 4),
            ]
        )
        extents = rng.uniform(1.0, 5.0, (4, 2))
        ego_box = shapely.Polygon(box_corners(ego, ego_extent))
        boxes = [shapely.Polygon(c) for c in box_corners(others, extents)]
        overlap = [ego_box.intersection(b).area > 1e-9 for b in boxes]
        clear = [ego_box.distance(b) > 1e-9 for b in boxes]
        if not all(o or c for o, c in zip(overlap, clear, strict=True)):
            continue  # touching: either answer is right
        expected = next((k for k, o in enumerate(overlap) if o), None)
        assert first_overlap(ego, ego_extent, others, extents) == expected
        agree += 1
    assert agree > 250


def test_separation_against_shapely_and_the_exact_test():
    rng = np.random.default_rng(5)
    ego_extent = np.array([4.8, 2.0])
    apart = overlapping = 0
    for _ in range(200):
        ego = np.array([*rng.uniform(-300, 300, 2), 0.0, rng.uniform(-10, 10)])
        others = np.column_stack(
            [
                ego[0] + rng.uniform(-7, 7, 8),
                ego[1] + rng.uniform(-7, 7, 8),
                np.zeros(8),
                rng.uniform(-10, 10, 8),
            ]
        )
        extents = rng.uniform(0.5, 6.0, (8, 2))
        gap = separation(ego, ego_extent, others, extents)
        ego_box = shapely.Polygon(box_corners(ego, ego_extent))
        boxes = [shapely.Polygon(c) for c in box_corners(others, extents)]
        distance = np.array([ego_box.distance(b) for b in boxes])
        area = np.array([ego_box.intersection(b).area for b in boxes])
        # a gap on a separating axis is at most the distance, and the largest one at least the
        # distance over √2 (two corners closest)
        assert (distance[gap > 0] >= gap[gap > 0] - 1e-9).all()
        assert (gap[distance > 0] >= distance[distance > 0] / np.sqrt(2) - 1e-9).all()
        assert (area[gap < -1e-6] > 0).all() and (gap[area > 1e-6] < 0).all()
        t = torch.as_tensor
        sd = box_signed_distance(
            t(ego[:2])[None],
            t(ego[3:4]),
            t(ego_extent)[None],
            t(others[:, :2]),
            t(others[:, 3]),
            t(extents),
        ).numpy()
        np.testing.assert_allclose(sd[gap < 0], gap[gap < 0], atol=1e-9)  # the depth
        assert (sd[gap > 0] > 0).all()
        apart, overlapping = apart + int((gap > 0).sum()), overlapping + int((gap < 0).sum())
    assert apart > 400 and overlapping > 200
    odd = np.array([[np.nan, 0.0, 0.0, 0.0], [np.inf, 0.0, 0.0, 0.0]])
    assert np.isnan(separation(ego, ego_extent, odd, np.tile(ego_extent, (2, 1)))).all()


def _result(
    collided: bool,
    off_road: list[bool],
    xy: np.ndarray,
    slack: list[float],
    intervention: list[float],
    has_map: bool = True,
) -> RolloutResult:
    t = len(xy)
    states = np.column_stack([xy, np.zeros((t, 2))])
    scene = Scene(
        "s",
        0.1,
        np.arange(t) * 0.1,
        ["ego"],
        ["vehicle"],
        np.array([[4.0, 2.0]]),
        states[None],
        np.zeros((1, t, 2)),
        np.ones((1, t), bool),
    )
    return RolloutResult(
        scenario_id="s",
        kind="toy",
        dt=0.1,
        times=np.arange(t) * 0.1,
        ego_states=states,
        ego_extent=np.array([4.0, 2.0]),
        ego_inputs=np.zeros((t - 1, 2)),
        desired_inputs=np.zeros((t - 1, 2)),
        neighbour_ids=((),) * (t - 1),
        neighbour_states=(np.zeros((0, 4)),) * (t - 1),
        neighbour_extents=(np.zeros((0, 2)),) * (t - 1),
        collided=collided,
        collision_time=0.1 if collided else None,
        collision_with="x" if collided else None,
        off_road=np.array(off_road),
        has_map=has_map,
        slack=np.array(slack),
        intervention=np.array(intervention),
        outputs=(PolicyOutput(np.zeros(2)),) * (t - 1),
        scene=scene,
    )


def test_rollout_and_aggregate_metrics_by_hand():
    a = _result(
        True, [False, True, True], np.array([[0, 0], [3, 4], [6, 8]], float), [0.0, 1.0], [2.0, 4.0]
    )
    b = _result(
        False,
        [False, False, False],
        np.array([[0, 0], [0, 1], [0, 2]], float),
        [0.0, 0.0],
        [1.0, 1.0],
    )
    ma = rollout_metrics(a)
    assert tuple(ma) == METRIC_KEYS
    assert ma == pytest.approx(
        {
            "collision_rate": 1.0,
            "starts_in_collision": 0.0,
            "off_road_fraction": 2 / 3,
            "distance_covered": 10.0,
            "mean_slack": 0.5,
            "mean_intervention": 3.0,
        }
    )
    agg = aggregate_metrics([a, b])
    assert tuple(agg) == METRIC_KEYS
    assert agg == pytest.approx(
        {
            "collision_rate": 0.5,
            "starts_in_collision": 0,
            "off_road_fraction": 2 / 6,
            "distance_covered": 6.0,
            "mean_slack": 0.25,
            "mean_intervention": 2.0,
        }
    )


def test_a_rollout_starting_in_collision_is_left_out_of_the_collision_rate():
    xy = np.array([[0, 0], [1, 0]], float)
    starts = replace(_result(True, [False, False], xy, [0.0], [0.0]), starts_in_collision=True)
    hit = _result(True, [False, False], xy, [0.0], [0.0])
    clear = _result(False, [False, False], xy, [0.0], [0.0])
    m = rollout_metrics(starts)
    assert np.isnan(m["collision_rate"]) and m["starts_in_collision"] == 1.0
    agg = aggregate_metrics([starts, hit, clear, clear])
    assert agg["collision_rate"] == pytest.approx(1 / 3)  # 1 of the 3 that start apart
    assert agg["starts_in_collision"] == 1
    assert agg["distance_covered"] == pytest.approx(1.0)  # every rollout still counts here
    only = aggregate_metrics([starts])
    assert np.isnan(only["collision_rate"]) and only["starts_in_collision"] == 1
    rates = fault_rates(["unclear", "ego", None, None], "ra_cbf", [True, False, False, False])
    assert rates["ego_at_fault_collision_rate"] == pytest.approx(1 / 3)
    assert rates["unclear_collision_rate"] == 0.0
    assert all(np.isnan(v) for v in fault_rates(["unclear"], "rss", [True]).values())
    with pytest.raises(ValueError, match="one flag per scenario"):
        fault_rates(["ego", None], "ra_cbf", [False])


def test_off_road_is_nan_without_a_map():
    r = _result(
        False, [False, False], np.array([[0, 0], [1, 0]], float), [0.0], [0.0], has_map=False
    )
    assert np.isnan(rollout_metrics(r)["off_road_fraction"])
    assert np.isnan(aggregate_metrics([r])["off_road_fraction"])
