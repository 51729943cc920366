"""Class-balanced pair weights (TrainConfig.balance_power) against counts made by hand."""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest
import torch

from racbf.learn.config import TrainConfig
from racbf.learn.dataset import Split
from racbf.learn.heldout import type_pair
from racbf.learn.loss import LossConfig, balance_weights, responsibility_loss
from racbf.learn.train import GammaModule, pair_weight_table, type_pair_counts
from tests.learn.test_shards import everything, stream, written


def test_full_balance_gives_every_class_the_same_total_weight():
    counts = np.array([600, 300, 100, 0])
    weights = balance_weights(counts, 1.0)
    # 1000 samples over 3 classes that have any: each class's samples weigh 1000 / 3 in all
    assert np.allclose(counts[:3] * weights[:3], 1000 / 3) and weights[3] == 0.0


def test_a_partial_balance_weighs_by_the_power_of_the_counts_with_mean_one():
    counts = np.array([600, 300, 100])
    weights = balance_weights(counts, 0.5)
    assert weights[2] / weights[0] == pytest.approx(math.sqrt(600 / 100))
    assert weights[1] / weights[0] == pytest.approx(math.sqrt(600 / 300))
    assert (counts * weights).sum() == pytest.approx(1000.0)
    assert np.allclose(balance_weights(counts, 0.0), 1.0)


def test_the_balance_power_is_bounded():
    with pytest.raises(ValueError, match="balance power"):
        balance_weights(np.array([3, 4]), 1.5)
    with pytest.raises(ValueError, match="balance_power"):
        TrainConfig(balance_power=-0.1)


def test_weights_act_like_repeated_pairs():
    # weights (1.5, 0.75, 0.75) have mean 1 and the ratio 2 : 1 : 1 of the batch that holds
    # pair 0 twice: the weighted loss of three pairs is the plain loss of those four
    torch.manual_seed(0)
    g_i, g_j, c_i, c_j = (torch.randn(3) for _ in range(4))
    config = LossConfig(lambda0=0.3, constraint_slope=0.1, sum_slope=0.01, lambda3=0.5)
    weighted = responsibility_loss(
        g_i, g_j, c_i, c_j, config, weight=torch.tensor([1.5, 0.75, 0.75])
    )
    rows = torch.tensor([0, 0, 1, 2])
    repeated = responsibility_loss(g_i[rows], g_j[rows], c_i[rows], c_j[rows], config)
    for name in ("total", "norm", "constraint", "sum", "likelihood"):
        assert float(getattr(weighted, name)) == pytest.approx(float(getattr(repeated, name)))


def test_the_table_balances_the_training_pairs_of_a_mixed_corpus(tmp_path):
    _, _, samples = written(tmp_path, shard_rows=40)  # scene 1: vehicle, pedestrian, cyclist
    split = Split("recording", frozenset({3}))
    records = everything(samples)
    train = records[records["scene"] != 3]
    names = [type_pair(samples.types[a], samples.types[b]) for a, b in train[["type_i", "type_j"]]]
    counts = Counter(names)
    assert len(counts) >= 3  # vehicle-vehicle and pairs with the pedestrian and the cyclist
    table = pair_weight_table(
        type_pair_counts(stream(samples, split), samples.types), samples.types, 1.0
    )
    n = len(samples.types)
    weights = table[torch.from_numpy(train["type_i"] * n + train["type_j"].astype(np.int64))]
    # every training pair of class g weighs N / (G n_g): each class sums to N / G
    expected = [len(train) / (len(counts) * counts[name]) for name in names]
    assert np.allclose(weights.numpy(), expected, rtol=1e-6)
    for name in counts:
        mine = np.array([m == name for m in names])
        assert float(weights[torch.from_numpy(mine)].sum()) == pytest.approx(
            len(train) / len(counts), rel=1e-5
        )
    for a in range(n):  # (a, b) and (b, a) are one unordered type pair
        for b in range(n):
            assert table[a * n + b] == table[b * n + a]


def test_the_default_training_is_unweighted():
    assert TrainConfig().balance_power == 0.0
    assert TrainConfig.every_user().balance_power == 0.0
    assert GammaModule(TrainConfig()).pair_weights is None


def test_training_weighs_pairs_only_when_their_types_differ(tmp_path):
    from dataclasses import replace

    from racbf.data import pairs
    from racbf.learn.train import fit
    from tests.learn.scenes import traffic_scene
    from tests.learn.test_train import STATE_ONLY

    def weights(scenes, power, name):
        rows = [pairs(s, vehicles_only=False) for s in scenes]
        fit(scenes, rows, tmp_path / name, replace(STATE_ONLY, balance_power=power), progress=False)
        return (tmp_path / name / "model.pt").read_bytes()

    cars = [traffic_scene(k, agents=4, steps=10) for k in range(3)]
    # one type pair: every weight is 1, the run is the unweighted one byte for byte
    assert weights(cars, 1.0, "cars_balanced") == weights(cars, 0.0, "cars")
    mixed = list(cars)
    for k in (0, 2):
        mixed[k] = replace(cars[k], agent_types=["vehicle", "pedestrian", "vehicle", "cyclist"])
    assert weights(mixed, 1.0, "mixed_balanced") != weights(mixed, 0.0, "mixed")
