"""γ only for the agent-type pairs training had enough of (GammaNet.type_pairs, the even split
elsewhere): the table from counts, the gate, training, old weights and the config."""

from __future__ import annotations

import itertools
import json
from collections import Counter
from dataclasses import replace

import numpy as np
import pytest
import torch

from racbf.data import pairs
from racbf.learn.checkpoint import load_state_dict, save_state_dict
from racbf.learn.config import TrainConfig
from racbf.learn.heldout import type_pair
from racbf.learn.loss import LossConfig
from racbf.learn.model import TYPE_CLASSES, TYPE_GROUPS, GammaNet, ModelConfig, feature_names
from racbf.learn.torch_gamma import TorchGammaModel
from racbf.learn.train import fit, type_pair_table
from tests.learn.scenes import traffic_scene
from tests.learn.test_train import STATE_ONLY

TYPED = ModelConfig(encoder="none", type_features=True)


def test_the_table_keeps_the_type_pairs_with_enough_training_pairs():
    counts = {"pedestrian-vehicle": 399, "vehicle-vehicle": 400, "cyclist-pedestrian": 5000}
    table = type_pair_table(counts, 400)
    assert table.shape == (4, 4) and torch.equal(table, table.T)
    learned = {
        type_pair(a, b)
        for (a, b) in itertools.product(TYPE_GROUPS, TYPE_GROUPS)
        if table[TYPE_GROUPS.index(a), TYPE_GROUPS.index(b)]
    }
    assert learned == {"vehicle-vehicle", "cyclist-pedestrian"}  # 399 < 400; absent: 0
    assert torch.equal(type_pair_table(counts, 0), torch.ones(4, 4))


def typed_features(count: int, groups_i: np.ndarray, groups_j: np.ndarray) -> torch.Tensor:
    """Random features of a type model from i's view with i of type group ``groups_i [P]``
    and j of ``groups_j [P]`` (indices into TYPE_GROUPS; "other" has no one-hot column)."""
    names = feature_names(TYPED)
    features = torch.randn(count, len(names))
    first = names.index("vehicle_i")
    features[:, first : first + 2 * len(TYPE_CLASSES)] = 0.0
    for p in range(count):
        if groups_i[p] < len(TYPE_CLASSES):
            features[p, first + groups_i[p]] = 1.0
        if groups_j[p] < len(TYPE_CLASSES):
            features[p, first + len(TYPE_CLASSES) + groups_j[p]] = 1.0
    return features


def test_the_gate_zeroes_both_shares_of_unlearned_type_pairs_and_keeps_the_rest():
    torch.manual_seed(0)
    net = GammaNet(TYPED, 6).eval()
    combos = np.array(list(itertools.product(range(4), range(4))) * 20)
    f_i = typed_features(len(combos), combos[:, 0], combos[:, 1])
    f_j = torch.randn_like(f_i)  # j's view: the gate reads i's
    idx = torch.zeros(len(combos), dtype=torch.long)
    with torch.no_grad():
        free_i, free_j = net.allocate(*net.pair_scores(None, idx, idx, f_i, f_j))
        unlearned = {("pedestrian", "vehicle"), ("other", "other")}
        for a, b in itertools.product(TYPE_GROUPS, TYPE_GROUPS):
            if tuple(sorted((a, b))) in {tuple(sorted(u)) for u in unlearned}:
                net.type_pairs[TYPE_GROUPS.index(a), TYPE_GROUPS.index(b)] = 0.0
        g_i, g_j = net(None, idx, idx, f_i, f_j)
    names = [type_pair(TYPE_GROUPS[a], TYPE_GROUPS[b]) for a, b in combos]
    off = torch.tensor([n in ("pedestrian-vehicle", "other-other") for n in names])
    assert int(off.sum()) == 3 * 20  # (p, v), (v, p), (o, o)
    assert bool((g_i[off] == 0).all()) and bool((g_j[off] == 0).all())
    assert torch.equal(g_i[~off], free_i[~off]) and torch.equal(g_j[~off], free_j[~off])
    assert bool((free_i[off].abs() > 0).all())  # the gate, not the network, made them 0


def test_training_learns_gamma_only_for_type_pairs_with_enough_training_pairs(tmp_path):
    scenes = [traffic_scene(k, agents=4, steps=10) for k in range(3)]
    mixed = ["vehicle", "pedestrian", "vehicle", "vehicle"]
    scenes[0] = replace(scenes[0], agent_types=mixed)
    scenes[2] = replace(scenes[2], agent_types=mixed)
    rows = [pairs(s, vehicles_only=False) for s in scenes]
    first = fit(scenes, rows, tmp_path / "probe", replace(STATE_ONLY, model=TYPED), progress=False)
    assert first is not None
    held = set(first["validation_recordings"])
    train = Counter(
        type_pair(s.agent_types[i], s.agent_types[j])
        for s, r in zip(scenes, rows, strict=True)
        if s.scene_id not in held
        for i, j, _ in r
    )
    assert 0 < train["pedestrian-vehicle"] < train["vehicle-vehicle"]
    minimum = train["pedestrian-vehicle"] + 1  # one short of pedestrian-vehicle's count
    config = replace(STATE_ONLY, model=TYPED, min_type_pair_samples=minimum)
    metrics = fit(scenes, rows, tmp_path / "run", config, progress=False)
    assert metrics is not None and set(metrics["validation_recordings"]) == held
    unlearned = sorted(
        type_pair(a, b) for a, b in itertools.combinations_with_replacement(TYPE_GROUPS, 2)
    )
    unlearned.remove("vehicle-vehicle")
    assert metrics["even_split_type_pairs"] == unlearned
    saved = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert saved["even_split_type_pairs"] == unlearned
    state = torch.load(tmp_path / "run" / "model.pt", weights_only=True)
    expected = torch.zeros(4, 4)
    expected[0, 0] = 1.0  # vehicle-vehicle only
    assert torch.equal(state["type_pairs"], expected)
    # the loaded model: γ ≡ 0 on the pedestrian's pairs, learned on the others
    from racbf.learn.features import pair_features

    model = TorchGammaModel.from_run(tmp_path / "run")
    r = torch.as_tensor(rows[0])
    f_i, f_j = pair_features(scenes[0], r[:, 0], r[:, 1], r[:, 2], TYPED)
    g_i, g_j = model(f_i.numpy(), f_j.numpy())
    walker = ((r[:, 0] == 1) | (r[:, 1] == 1)).numpy()
    assert walker.any() and (~walker).any()
    assert (g_i[walker] == 0).all() and (g_j[walker] == 0).all()
    assert (np.abs(g_i[~walker]) > 0).any()


def test_weights_saved_before_the_table_load_with_every_type_pair_learned(tmp_path):
    torch.manual_seed(0)
    old = GammaNet(TYPED, 6)
    del old._buffers["type_pairs"]  # a type model as saved before the table existed
    save_state_dict(old, tmp_path / "old.pt")
    assert "type_pairs" not in torch.load(tmp_path / "old.pt", weights_only=True)
    loaded = GammaNet(TYPED, 6)
    assert loaded.type_pairs is not None
    loaded.type_pairs.zero_()
    load_state_dict(loaded, tmp_path / "old.pt")
    assert torch.equal(loaded.type_pairs, torch.ones(4, 4))
    assert torch.equal(loaded.head[0].weight, old.head[0].weight)
    # a model without type features has no table
    assert GammaNet(ModelConfig(), 6).type_pairs is None
    assert "type_pairs" not in GammaNet(ModelConfig(), 6).state_dict()


def test_the_minimum_defaults_to_the_inverse_quantile_of_the_loss():
    assert TrainConfig().type_pair_minimum() == 400  # λ1 / λ3 = 1 / 0.0025
    assert TrainConfig.paper().type_pair_minimum() == 100  # 1 / 0.01
    assert TrainConfig(min_type_pair_samples=7).type_pair_minimum() == 7
    assert TrainConfig(loss=LossConfig(lambda3=0.0)).type_pair_minimum() == 1
    assert TrainConfig(loss=LossConfig(lambda1=2.0, lambda3=0.3)).type_pair_minimum() == 7
    with pytest.raises(ValueError, match="min_type_pair_samples"):
        TrainConfig(min_type_pair_samples=-1)
