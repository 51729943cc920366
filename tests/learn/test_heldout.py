"""Held-out figures (racbf.learn.heldout): car-following roles and per-group rates."""

from __future__ import annotations

import numpy as np
import torch

from racbf.learn.heldout import (
    crossing_roles,
    following_roles,
    group_figures,
    grouped_figures,
    type_pair,
)
from racbf.learn.model import ModelConfig, relative_features

DEFAULT = ModelConfig()


def roles(x_i, x_j, model=DEFAULT):
    x_i, x_j = torch.tensor([x_i], dtype=torch.float64), torch.tensor([x_j], dtype=torch.float64)
    following, i_follows = following_roles(
        relative_features(x_i, x_j, model), relative_features(x_j, x_i, model), model
    )
    return bool(following[0]), bool(i_follows[0])


def test_car_following_roles():
    east, north = 0.0, np.pi / 2
    assert roles([0, 0, 8, east], [12, 0.5, 8, east]) == (True, True)  # j 12 m ahead of i
    assert roles([12, 0.5, 8, east], [0, 0, 8, east]) == (True, False)  # i ahead: j follows
    assert roles([0, 0, 8, north], [0.4, 25, 8, north]) == (True, True)  # frame-independent
    assert roles([0, 0, 8, east], [12, 3.0, 8, east])[0] is False  # the next lane
    assert roles([0, 0, 8, east], [35, 0, 8, east])[0] is False  # too far ahead
    assert roles([0, 0, 8, east], [12, 0, 8, np.deg2rad(30)])[0] is False  # crossing
    assert roles([0, 0, 8, east], [12, 0, 8, np.deg2rad(15)])[0] is True  # within 20°
    assert roles([0, 0, 0.5, east], [12, 0, 8, east])[0] is False  # the follower stands
    scaled = ModelConfig(position_scale=3.0, speed_scale=7.0)  # scales undone
    assert roles([0, 0, 8, east], [12, 0.5, 8, east], scaled) == (True, True)


def crossing(x_i, x_j, model=DEFAULT):
    x_i, x_j = torch.tensor([x_i], dtype=torch.float64), torch.tensor([x_j], dtype=torch.float64)
    found, i_later = crossing_roles(
        relative_features(x_i, x_j, model), relative_features(x_j, x_i, model), model
    )
    return bool(found[0]), bool(i_later[0])


def test_crossing_roles_from_the_arrival_times_at_the_conflict_point():
    east, north, west = 0.0, np.pi / 2, np.pi
    # i heads east from the origin at 2 m/s, j north from (6, -10) at 5 m/s: they meet at
    # (6, 0), i after 3 s, j after 2 s
    assert crossing([0, 0, 2, east], [6, -10, 5, north]) == (True, True)
    assert crossing([6, -10, 5, north], [0, 0, 2, east]) == (True, False)  # the views swapped
    assert crossing([0, 0, 4, east], [6, -10, 5, north]) == (True, False)  # i now at 1.5 s
    # the same, rotated and moved: the roles do not depend on the world frame
    rot = np.pi / 3
    c, s = np.cos(rot), np.sin(rot)
    moved = [
        [10 + c * x - s * y, -4 + s * x + c * y, v, th + rot]
        for x, y, v, th in ([0, 0, 2, east], [6, -10, 5, north])
    ]
    assert crossing(*moved) == (True, True)
    # a 45° crossing: j from (5, -5) heading north-east meets i's path at (10, 0), i after
    # 10 m / 4 m/s = 2.5 s, j after 5√2 m / 2 m/s ≈ 3.54 s
    ne = np.pi / 4
    assert crossing([0, 0, 4, east], [5, -5, 2, ne]) == (True, False)
    assert crossing([0, 0, 2, east], [5, -5, 2, ne]) == (True, True)  # i now at 5 s
    assert crossing([0, 0, 2, east], [6, 10, 5, north])[0] is False  # j drives away from it
    assert crossing([8, 0, 2, east], [6, -10, 5, north])[0] is False  # i is past it
    assert crossing([0, 0, 2, east], [20, 0.5, 5, west])[0] is False  # oncoming
    assert crossing([0, 0, 2, east], [12, 0, 5, east])[0] is False  # following
    assert crossing([0, 0, 0.2, east], [6, -10, 5, north])[0] is False  # i stands
    assert crossing([0, 0, 1, east], [6, -10, 5, north])[0] is False  # i 6 s away
    scaled = ModelConfig(position_scale=3.0, speed_scale=7.0)  # scales undone
    assert crossing([0, 0, 2, east], [6, -10, 5, north], scaled) == (True, True)


def test_crossing_figures_against_direct_counts():
    rng = np.random.default_rng(1)
    n = 300
    g_i, g_j, c_i, c_j, w_i, w_j = (rng.normal(size=n) for _ in range(6))
    follow, i_follows, cross, i_later = (rng.random(n) < p for p in (0.2, 0.5, 0.3, 0.5))
    t = [torch.tensor(a) for a in (g_i, g_j, c_i, c_j, w_i, w_j, follow, i_follows, cross, i_later)]
    fig = group_figures(*t)["crossing"]
    later_g, earlier_g = np.where(i_later, g_i, g_j), np.where(i_later, g_j, g_i)
    later_c, earlier_c = np.where(i_later, c_i, c_j), np.where(i_later, c_j, c_i)
    assert fig["samples"] == cross.sum()
    assert fig["later_more"] == np.mean((later_g > earlier_g)[cross])
    assert fig["data_later_more"] == np.mean((later_c > earlier_c)[cross])
    groups = grouped_figures(list(np.where(np.arange(n) < 100, "b", "a")), *t)
    assert groups["b"]["crossing"]["samples"] == cross[:100].sum()
    assert "crossing" not in group_figures(*t[:8])


def test_group_figures_against_direct_counts():
    rng = np.random.default_rng(0)
    n = 200
    g_i, g_j, c_i, c_j, w_i, w_j = (rng.normal(size=n) for _ in range(6))
    following = rng.random(n) < 0.3
    i_follows = rng.random(n) < 0.5
    t = [torch.tensor(a) for a in (g_i, g_j, c_i, c_j, w_i, w_j, following, i_follows)]
    fig = group_figures(*t)
    learned = (np.sum(c_i - g_i < 0) + np.sum(c_j - g_j < 0)) / (2 * n)
    even = (np.sum(c_i < 0) + np.sum(c_j < 0)) / (2 * n)
    assert fig["violation"]["learned"] == learned
    assert fig["violation"]["even_split"] == even
    assert fig["violation"]["worst_case"] == (np.sum(w_i < 0) + np.sum(w_j < 0)) / (2 * n)
    assert fig["learned_over_even"] == learned / even
    assert fig["sum_gamma_negative"] == np.mean(g_i + g_j < 0)
    follower = np.where(i_follows, g_i, g_j)
    leader = np.where(i_follows, g_j, g_i)
    assert fig["car_following"]["samples"] == following.sum()
    assert fig["car_following"]["follower_more"] == np.mean((follower > leader)[following])
    labels = np.where(np.arange(n) < 50, "b", "a")
    groups = grouped_figures(list(labels), *t)
    assert list(groups) == ["a", "b"] and groups["b"]["pairs"] == 50
    assert (
        groups["b"]["violation"]["even_split"]
        == (np.sum(c_i[:50] < 0) + np.sum(c_j[:50] < 0)) / 100
    )
    none = group_figures(*(x[:0] for x in t))
    assert none["car_following"]["follower_more"] is None and none["learned_over_even"] is None


def test_type_pair_is_unordered():
    assert type_pair("vehicle", "pedestrian") == type_pair("pedestrian", "vehicle")
    assert type_pair("vehicle", "vehicle") == "vehicle-vehicle"
