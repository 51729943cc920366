"""γ's inputs (racbf.learn.features): lane and type features worked out by hand."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from racbf.data.scene import Scene
from racbf.learn.features import pair_features
from racbf.learn.model import (
    INTERACTION_FEATURES,
    LANE_FEATURES,
    STATE_FEATURES,
    TYPE_FEATURES,
    GammaNet,
    ModelConfig,
    feature_names,
    relative_features,
)
from tests.data.test_lanes import two_way_road


def road_scene() -> Scene:
    """One step: a car eastbound in the east lane (0.25 m left of its centre), a car 15 m ahead
    of it in the same lane, an oncoming car in the west lane, a pedestrian crossing."""
    states = np.array(
        [
            [[10.0, -1.5, 10.0, 0.1]],
            [[25.0, -1.75, 8.0, 0.0]],
            [[30.0, 2.25, 9.0, np.pi]],
            [[40.0, 0.0, 1.2, np.pi / 2]],
        ]
    )
    return Scene(
        scene_id="road",
        dt=0.1,
        timestamps=np.zeros(1),
        agent_ids=["a", "b", "c", "p"],
        agent_types=["vehicle", "vehicle", "vehicle", "pedestrian"],
        extents=np.array([[4.5, 1.9]] * 3 + [[0.5, 0.5]]),
        states=states,
        inputs=np.zeros((4, 1, 2)),
        valid=np.ones((4, 1), dtype=bool),
        map=two_way_road(),
    )


def column(features: torch.Tensor, config: ModelConfig, name: str) -> np.ndarray:
    return features[:, feature_names(config).index(name)].numpy()


def test_feature_layout():
    assert feature_names(ModelConfig(lane_features=False)) == STATE_FEATURES
    assert feature_names(ModelConfig()) == STATE_FEATURES + LANE_FEATURES  # the default
    both = ModelConfig(lane_features=True, type_features=True)
    assert feature_names(both) == STATE_FEATURES + LANE_FEATURES + TYPE_FEATURES
    net = GammaNet(ModelConfig(encoder="none", lane_features=True, type_features=True), 1)
    gi, gj = net(
        None,
        torch.zeros(2, dtype=torch.long),
        torch.zeros(2, dtype=torch.long),
        torch.zeros(2, 22),
        torch.zeros(2, 22),
    )
    assert gi.shape == gj.shape == (2,)


def test_lane_and_type_features_by_hand():
    scene = road_scene()
    config = ModelConfig(lane_features=True, type_features=True)
    i, j, t = torch.tensor([0, 0, 0]), torch.tensor([1, 2, 3]), torch.zeros(3, dtype=torch.long)
    f_i, f_j = pair_features(scene, i, j, t, config)
    s = torch.as_tensor(scene.states, dtype=torch.float64)
    # the paper's state features come first, unchanged
    assert torch.allclose(f_i[:, :6], relative_features(s[i, 0], s[j, 0], config))
    assert torch.allclose(f_j[:, :6], relative_features(s[j, 0], s[i, 0], config))

    def col(f, name):
        return column(f, config, name)

    # a is in the east lane (direction 0): its heading is 0.1 rad off the lane, offset +0.25 m
    assert col(f_i, "lane_i") == pytest.approx([1, 1, 1])
    assert col(f_i, "sin_lane_i") == pytest.approx([np.sin(0.1)] * 3)
    assert col(f_i, "offset_i") == pytest.approx([0.025] * 3)
    # the others in a's lane frame (x east, y north), /10 m
    assert col(f_i, "s_j_lane") == pytest.approx([1.5, 2.0, 3.0])
    assert col(f_i, "d_j_lane") == pytest.approx([-0.025, 0.375, 0.15])
    # b: same lane, same direction; c: the oncoming lane (0.5 m right of its centre: west
    # lane's left is −y); the crossing pedestrian has no lane (its lane heading is its own)
    assert col(f_i, "lane_j") == pytest.approx([1, 1, 0])
    assert col(f_i, "offset_j") == pytest.approx([0.0, -0.05, 0.0])
    assert col(f_i, "cos_lanes") == pytest.approx([1.0, -1.0, 0.0], abs=1e-12)
    assert col(f_i, "sin_lanes") == pytest.approx([0.0, 0.0, 1.0], abs=1e-12)
    # seen from the pedestrian: no lane, so its lane frame is its own heading (north)
    assert col(f_j, "lane_i")[2] == 0 and col(f_j, "cos_lane_i")[2] == pytest.approx(1.0)
    assert col(f_j, "s_j_lane")[2] == pytest.approx(-0.15)  # a is 1.5 m south of it
    assert col(f_j, "d_j_lane")[2] == pytest.approx(3.0)  # and 30 m west (its left)
    # one-hot types: i's then j's
    assert f_i[:, -6:].numpy() == pytest.approx(
        np.array([[1, 0, 0, 1, 0, 0], [1, 0, 0, 1, 0, 0], [1, 0, 0, 0, 1, 0]])
    )
    assert f_j[2, -6:].numpy() == pytest.approx([0, 1, 0, 1, 0, 0])


def test_scenes_without_maps_fall_back_to_the_agents_frame():
    scene = road_scene()
    bare = Scene(**{**scene.__dict__, "map": None})
    config = ModelConfig(lane_features=True)
    i, j, t = torch.tensor([0]), torch.tensor([1]), torch.zeros(1, dtype=torch.long)
    f_i, _ = pair_features(bare, i, j, t, config)
    assert column(f_i, config, "lane_i") == 0
    # lane frame = a's heading frame, so the lane-frame position equals the state features'
    assert column(f_i, config, "s_j_lane") == pytest.approx(column(f_i, config, "x_j"))
    assert column(f_i, config, "d_j_lane") == pytest.approx(column(f_i, config, "y_j"))


def test_interaction_features_against_the_world_frame_geometry():
    scene = road_scene()
    config = ModelConfig(lane_features=False, interaction_features=True)
    assert feature_names(config) == STATE_FEATURES + INTERACTION_FEATURES
    i, j, t = torch.tensor([0, 0, 1]), torch.tensor([3, 1, 3]), torch.tensor([0, 0, 0])
    f_i, f_j = pair_features(scene, i, j, t, config)
    x = scene.states[:, 0]
    horizon = 5.0
    for k in range(3):
        a, b = x[int(i[k])], x[int(j[k])]
        e_a, e_b = (np.array([np.cos(s[3]), np.sin(s[3])]) for s in (a, b))
        # conflict point of the two heading lines, solved in the world frame
        if abs(e_a[0] * e_b[1] - e_a[1] * e_b[0]) >= 0.1:
            s_a, s_b = np.linalg.solve(np.stack((e_a, -e_b), axis=1), b[:2] - a[:2])
            ahead = s_a > 0 and s_b > 0
            t_a, t_b = (min(s / max(v, 0.5) / horizon, 1.0) for s, v in ((s_a, a[2]), (s_b, b[2])))
            expected = (t_a, t_b) if ahead else (1.0, 1.0)
        else:
            expected = (1.0, 1.0)
        # closest approach by brute force over the horizon
        tau = np.linspace(0.0, horizon, 500_001)
        gap = (b[:2] - a[:2])[None] + tau[:, None] * (b[2] * e_b - a[2] * e_a)[None]
        dist = np.hypot(gap[:, 0], gap[:, 1])
        closing = -(dist[1] - dist[0]) / (tau[1] - tau[0])
        got_i = dict(zip(INTERACTION_FEATURES, f_i[k, 6:].numpy(), strict=True))
        got_j = dict(zip(INTERACTION_FEATURES, f_j[k, 6:].numpy(), strict=True))
        assert (got_i["t_conflict_i"], got_i["t_conflict_j"]) == pytest.approx(expected, abs=1e-9)
        assert (got_j["t_conflict_j"], got_j["t_conflict_i"]) == pytest.approx(expected, abs=1e-9)
        for got in (got_i, got_j):  # the same for both views
            assert got["t_closest"] * horizon == pytest.approx(tau[dist.argmin()], abs=1e-4)
            assert got["d_closest"] * 10.0 == pytest.approx(dist.min(), abs=1e-6)
            assert got["closing"] * 10.0 == pytest.approx(closing, abs=1e-3)
    # the car and the crossing pedestrian: the pedestrian reaches the conflict point first
    assert 0 < f_i[0, 7] < f_i[0, 6] < 1


def test_interaction_features_are_the_same_from_numpy_and_torch():
    scene = road_scene()
    config = ModelConfig(lane_features=False, type_features=True, interaction_features=True)
    idx = ([0, 0, 1, 2], [3, 1, 3, 3], [0, 0, 0, 0])
    torch_i, torch_j = pair_features(scene, *(torch.tensor(a) for a in idx), config)
    numpy_i, numpy_j = pair_features(scene, *(np.array(a) for a in idx), config)
    assert isinstance(numpy_i, np.ndarray) and numpy_i.shape == (4, len(feature_names(config)))
    np.testing.assert_allclose(numpy_i, torch_i.numpy(), rtol=0, atol=1e-12)
    np.testing.assert_allclose(numpy_j, torch_j.numpy(), rtol=0, atol=1e-12)


@pytest.mark.parametrize("lanes", [False, True])
@pytest.mark.parametrize("types", [False, True])
@pytest.mark.parametrize("interactions", [False, True])
def test_the_compiled_numpy_features_are_the_torch_expressions(
    lanes: bool, types: bool, interactions: bool
) -> None:
    """Numpy pairs run :mod:`racbf.learn.feature_kernel`; tensors the torch expressions."""
    from racbf.learn.features import state_pair_features

    rng = np.random.default_rng(7)
    count = 37

    def states() -> np.ndarray:
        return np.column_stack(
            (rng.uniform(-60, 60, (count, 2)), rng.uniform(0, 25, count), rng.uniform(-7, 7, count))
        )

    x_i, x_j = states(), states()
    matches = tuple(
        (
            rng.integers(0, 2, count).astype(float),
            rng.uniform(-4, 4, count),
            rng.normal(0, 2, count),
        )
        for _ in range(2)
    )
    onehot = (np.eye(3)[rng.integers(0, 3, count)], np.eye(3)[rng.integers(0, 3, count)])
    config = ModelConfig(
        position_scale=17.0,
        speed_scale=9.0,
        lane_features=lanes,
        type_features=types,
        interaction_features=interactions,
    )
    as_t = torch.as_tensor
    numpy_views = state_pair_features(x_i, x_j, config, matches, onehot)
    torch_views = state_pair_features(
        as_t(x_i),
        as_t(x_j),
        config,
        tuple(tuple(as_t(c) for c in m) for m in matches),
        tuple(as_t(t) for t in onehot),
    )
    for got, expected in zip(numpy_views, torch_views, strict=True):
        assert isinstance(got, np.ndarray) and got.shape == (count, len(feature_names(config)))
        np.testing.assert_allclose(got, expected.numpy(), rtol=0, atol=1e-12)
