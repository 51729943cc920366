"""γ network (racbf.learn.model): pair output, features, encoders, shared encoding."""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from racbf.learn.model import GammaNet, ModelConfig, project_pair, relative_features


def test_projection_is_the_closest_point_of_the_half_plane():
    gen = torch.Generator().manual_seed(0)
    s = torch.randn(200, 2, generator=gen, dtype=torch.float64) * 3
    g_i, g_j = project_pair(s[:, 0], s[:, 1])
    assert bool(((g_i + g_j) >= 0).all())  # exactly, no rounding below 0
    # brute force: nearest point of {γ_i + γ_j ≥ 0} on a fine grid around s
    offsets = torch.linspace(-10, 10, 801, dtype=torch.float64)
    grid = torch.stack(torch.meshgrid(offsets, offsets, indexing="ij"), -1).reshape(-1, 2)
    for k in range(0, 200, 20):
        cand = s[k] + grid
        cand = cand[cand.sum(-1) >= 0]
        best = cand[((cand - s[k]) ** 2).sum(-1).argmin()]
        assert torch.allclose(torch.stack([g_i[k], g_j[k]]), best, atol=0.03)
    assert torch.allclose(g_i - g_j, s[:, 0] - s[:, 1])


def test_projection_keeps_feasible_scores_and_float32_sums_never_negative():
    s_i = torch.tensor([1.0, -0.3, 0.25, -1e-3], dtype=torch.float32)
    s_j = torch.tensor([2.0, 0.5, -0.25, 1e-3 - 1e-9], dtype=torch.float32)
    g_i, g_j = project_pair(s_i, s_j)
    assert torch.equal(g_i[:3], s_i[:3]) and torch.equal(g_j[:3], s_j[:3])
    big = torch.randn(100000, generator=torch.Generator().manual_seed(1)) * 1e3
    g_i, g_j = project_pair(big, -big - torch.rand(100000) * 1e-3)
    assert bool(((g_i + g_j) >= 0).all())


def test_relative_features_by_hand():
    cfg = ModelConfig(position_scale=10.0, speed_scale=5.0)
    x_i = torch.tensor([1.0, 2.0, 5.0, math.pi / 2])  # heading +y
    x_j = torch.tensor([0.0, 7.0, 10.0, math.pi])  # 5 m ahead of i, 1 m to its left
    f = relative_features(x_i, x_j, cfg)
    # in i's frame (x forward = world +y, y left = world -x): j at (5, 1)
    expected = torch.tensor([1.0, 0.5, 0.1, 2.0, math.sin(math.pi / 2), math.cos(math.pi / 2)])
    assert torch.allclose(f, expected, atol=1e-6)


@pytest.mark.parametrize("encoder", ["resnet18", "small_cnn"])
def test_encoders_take_raster_channels_and_give_feature_dim(encoder):
    net = GammaNet(ModelConfig(encoder=encoder, feature_dim=256), in_channels=6)
    first = next(m for m in net.encoder.modules() if isinstance(m, nn.Conv2d))
    assert first.in_channels == 6
    assert net.encoder(torch.rand(3, 6, 64, 64)).shape == (3, 256)
    if encoder == "resnet18":
        assert net.encoder.fc.out_features == 256
    torch.manual_seed(1)
    other = GammaNet(ModelConfig(encoder=encoder), in_channels=6)
    assert not torch.equal(
        first.weight, next(m for m in other.encoder.modules() if isinstance(m, nn.Conv2d)).weight
    )  # random init


def test_mlp_layout_matches_the_paper():
    net = GammaNet(ModelConfig(encoder="none", lane_features=False), in_channels=6)
    linear = [m for m in net.head if isinstance(m, nn.Linear)]
    leaky = [m for m in net.head if isinstance(m, nn.LeakyReLU)]
    assert [(m.in_features, m.out_features) for m in linear] == [(6, 128), (128, 128), (128, 1)]
    assert [m.negative_slope for m in leaky] == [0.1, 0.01]
    net = GammaNet(ModelConfig(encoder="small_cnn", lane_features=False), in_channels=6)
    assert net.head[0].in_features == 256 + 6
    # the default adds the 10 lane features; type features add 6 more
    assert GammaNet(ModelConfig(), 6).head[0].in_features == 6 + 10
    assert GammaNet(ModelConfig(type_features=True), 6).head[0].in_features == 6 + 10 + 6


def test_encoder_runs_once_per_unique_raster_and_shares_features():
    torch.manual_seed(0)
    net = GammaNet(ModelConfig(encoder="small_cnn", lane_features=False), in_channels=6).eval()
    seen = []
    net.encoder.register_forward_hook(lambda m, args, out: seen.append(args[0].shape[0]))
    rasters = torch.rand(3, 6, 64, 64)
    raster_i = torch.tensor([0, 0, 1, 2])  # agent 0 is in two pairs
    raster_j = torch.tensor([1, 2, 2, 0])
    feats = torch.randn(4, 6), torch.randn(4, 6)
    with torch.no_grad():
        g_i, g_j = net(rasters, raster_i, raster_j, *feats)
        assert seen == [3]
        # the same pairs with every raster copied per use
        copies = torch.cat((rasters[raster_i], rasters[raster_j]))
        d_i, d_j = net(copies, torch.arange(4), torch.arange(4, 8), *feats)
    assert torch.allclose(g_i, d_i, atol=1e-5) and torch.allclose(g_j, d_j, atol=1e-5)


@pytest.mark.parametrize("pair_output", ["projected", "penalty"])
def test_one_network_scores_both_views(pair_output):
    torch.manual_seed(0)
    config = ModelConfig(encoder="none", pair_output=pair_output, lane_features=False)
    net = GammaNet(config, in_channels=6)
    f_i, f_j = torch.randn(50, 6), torch.randn(50, 6)
    idx = torch.zeros(50, dtype=torch.long)
    g_i, g_j = net(None, idx, idx, f_i, f_j)
    h_j, h_i = net(None, idx, idx, f_j, f_i)
    assert torch.allclose(g_i, h_i) and torch.allclose(g_j, h_j)
    if pair_output == "projected":
        assert bool(((g_i + g_j) >= 0).all())


def test_bad_model_config_is_refused():
    with pytest.raises(ValueError, match="encoder"):
        ModelConfig(encoder="vit")
    with pytest.raises(ValueError, match="negative_slopes"):
        ModelConfig(hidden=(64,))
