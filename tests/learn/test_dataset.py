"""Pair samples (racbf.learn.dataset) against finite differences of h and brute force."""

from __future__ import annotations

import numpy as np
import torch

from racbf.barrier import pairwise_barrier
from racbf.data import pairs
from racbf.learn.dataset import (
    build_samples,
    scene_samples,
    validation_split,
)
from racbf.learn.model import ModelConfig, relative_features
from tests.learn.scenes import traffic_scene

EPS = 1e-5


def h_of(x_i, x_j, ext):
    return float(pairwise_barrier(torch.tensor(x_i), torch.tensor(x_j), ext, ext))


def fd_rate(x_i, x_j, dx_i, dx_j, ext) -> float:
    """dh/dε of h(x_i + ε dx_i, x_j + ε dx_j) by central differences."""
    plus = h_of(x_i + EPS * dx_i, x_j + EPS * dx_j, ext)
    minus = h_of(x_i - EPS * dx_i, x_j - EPS * dx_j, ext)
    return (plus - minus) / (2 * EPS)


def drift(x):
    return np.array([x[2] * np.cos(x[3]), x[2] * np.sin(x[3]), 0.0, 0.0])


def push(u):
    return np.array([0.0, 0.0, u[0], u[1]])


def test_constraint_values_match_finite_differences():
    scene = traffic_scene(0, agents=4, steps=12)
    rows = pairs(scene)
    rows = rows[np.random.default_rng(0).choice(len(rows), 12, replace=False)]
    s = scene_samples(scene, 0, rows, ModelConfig(), alpha=0.5, dtype=torch.float64)
    ext = torch.tensor([4.5, 1.9], dtype=torch.float64)
    corners = [np.array([a, w]) for a in (-9.0, 9.0) for w in (-np.pi / 4, np.pi / 4)]
    for k, (i, j, t) in enumerate(rows):
        x_i, x_j = scene.states[i, t], scene.states[j, t]
        u_i, u_j = scene.inputs[i, t], scene.inputs[j, t]
        h = h_of(x_i, x_j, ext)
        lf = fd_rate(x_i, x_j, drift(x_i), drift(x_j), ext)
        lg_i = fd_rate(x_i, x_j, push(u_i), np.zeros(4), ext)
        lg_j = fd_rate(x_i, x_j, np.zeros(4), push(u_j), ext)
        assert abs(s.h[k] - h) < 1e-9
        assert abs(s.c_i[k] - (lg_i + 0.5 * (0.5 * h + lf))) < 1e-5
        assert abs(s.c_j[k] - (lg_j + 0.5 * (0.5 * h + lf))) < 1e-5
        worst_j = min(fd_rate(x_i, x_j, push(c), np.zeros(4), ext) for c in corners)
        worst_i = min(fd_rate(x_i, x_j, np.zeros(4), push(c), ext) for c in corners)
        assert abs(s.worst_i[k] - (lg_i + 0.5 * h + lf + worst_i)) < 1e-5
        assert abs(s.worst_j[k] - (lg_j + 0.5 * h + lf + worst_j)) < 1e-5


def test_features_of_both_views():
    scene = traffic_scene(1)
    rows = pairs(scene)
    s = scene_samples(scene, 3, rows, ModelConfig())
    x = torch.as_tensor(scene.states)
    i, j, t = (torch.as_tensor(rows[:, c]) for c in range(3))
    assert torch.equal(s.scene, torch.full((len(rows),), 3))
    f_i, f_j = (
        relative_features(x[i, t], x[j, t], ModelConfig()),
        relative_features(x[j, t], x[i, t], ModelConfig()),
    )
    assert torch.allclose(s.features_i[:, :6], f_i.float())  # then the lane features
    assert torch.allclose(s.features_j[:, :6], f_j.float())


def split_masks(samples, split, times=None):
    """(train, validation) sample indices of ``split``."""
    clock = samples.t.numpy().astype(float) if times is None else np.asarray(times)
    held = split.held_out(samples.scene.numpy(), clock)
    return np.flatnonzero(~held), np.flatnonzero(held)


def present(samples) -> list[int]:
    return torch.unique(samples.scene).tolist()


def test_splits():
    scenes = [traffic_scene(k, steps=20) for k in range(5)]
    samples = build_samples(scenes, [pairs(s) for s in scenes], ModelConfig())
    split = validation_split(present(samples), 0.2, seed=0)
    train, val = split_masks(samples, split)
    assert split.kind == "recording" and len(train) + len(val) == len(samples)
    assert not set(samples.scene[train].tolist()) & set(samples.scene[val].tolist())
    assert len(set(samples.scene[val].tolist())) == 1  # 20 % of 5 scenes
    one = samples.subset(torch.nonzero(samples.scene == 2).flatten())
    span = (float(one.t.min()), float(one.t.max()))
    split = validation_split(present(one), 0.25, seed=0, span=span)
    train, val = split_masks(one, split)
    assert split.kind == "time" and int(one.t[train].max()) < int(one.t[val].min())
    assert abs(len(set(one.t[val].tolist())) - 5) <= 1  # the last quarter of 20 steps


def test_data_fingerprint_sees_every_input_training_reads():
    from dataclasses import replace

    from racbf.data.scene import SceneMap
    from racbf.learn.dataset import data_fingerprint

    scenes = [traffic_scene(k, agents=3, steps=6) for k in range(2)]
    rows = [pairs(s) for s in scenes]
    base = data_fingerprint(scenes, rows)
    copies = [traffic_scene(k, agents=3, steps=6) for k in range(2)]
    assert data_fingerprint(copies, [pairs(s) for s in copies]) == base  # content, not identity
    s0 = scenes[0]
    moved_map = SceneMap([a + 0.5 for a in s0.map.drivable_areas], s0.map.lanes, s0.map.crossings)
    variants = {
        "states": replace(s0, states=s0.states + np.where(np.arange(4) == 1, 1e-9, 0.0)),
        "inputs": replace(s0, inputs=-s0.inputs),
        "valid": replace(s0, valid=np.where(np.arange(6) == 5, False, s0.valid)),
        "ids": replace(s0, agent_ids=["a", "b", "c"]),
        "map": replace(s0, map=moved_map),
        "no map": replace(s0, map=None),
        "timestamps": replace(s0, timestamps=s0.timestamps + 10.0),
    }
    for name, scene in variants.items():
        assert data_fingerprint([scene, scenes[1]], rows) != base, name
    assert data_fingerprint(scenes, [rows[0][:-1], rows[1]]) != base
    assert data_fingerprint(scenes[::-1], rows[::-1]) != base


def test_non_finite_samples_name_scene_step_and_agents():
    from dataclasses import replace

    import pytest

    from racbf.errors import RacbfError
    from racbf.learn.dataset import check_finite_samples

    scenes = [traffic_scene(k, agents=3, steps=6) for k in range(2)]
    inputs = scenes[1].inputs.copy()
    inputs[2, 3, 1] = np.inf  # agent car2's yaw rate at step 3
    scenes[1] = replace(scenes[1], inputs=inputs)
    rows = [pairs(s) for s in scenes]
    samples = build_samples(scenes, rows, ModelConfig(encoder="none"))
    check_finite_samples(
        build_samples(scenes[:1], rows[:1], ModelConfig(encoder="none")), scenes[0]
    )
    with pytest.raises(RacbfError) as err:
        check_finite_samples(samples, scenes[1])
    first = next(
        k
        for k in range(len(samples))
        if int(samples.scene[k]) == 1
        and int(samples.t[k]) == 3
        and 2 in (int(samples.agent_i[k]), int(samples.agent_j[k]))
    )
    i, j = int(samples.agent_i[first]), int(samples.agent_j[first])
    field = "c_i" if i == 2 else "c_j"
    assert str(err.value) == (
        f"scene 'road1' step 3 agents car{i}/car{j}: {field} is not a "
        "finite number (the data hold NaN or inf states or inputs)"
    )


def windows_of(recordings: dict[str, int]) -> list:
    """Scenes named like the windows of :mod:`racbf.data.windows`: ``<recording>@<start>``."""
    scenes = []
    for name, count in recordings.items():
        for w in range(count):
            scenes.append(traffic_scene(len(scenes), steps=8, scene_id=f"{name}@{5 * w}"))
    return scenes


def test_split_keeps_the_windows_of_a_recording_on_one_side():
    from racbf.data.windows import recording_id

    scenes = windows_of({f"rec{k}": 3 for k in range(6)})
    samples = build_samples(scenes, [pairs(s) for s in scenes], ModelConfig())
    recordings = [recording_id(s.scene_id) for s in scenes]
    for seed in range(5):
        split = validation_split(present(samples), 0.3, seed, recordings)
        train, val = split_masks(samples, split)
        assert split.kind == "recording"
        train_rec = {recordings[k] for k in samples.scene[train].tolist()}
        val_rec = {recordings[k] for k in samples.scene[val].tolist()}
        assert not train_rec & val_rec and train_rec | val_rec == set(recordings)
        assert len(val_rec) == 2  # round(0.3 * 6) recordings, each with all 3 windows
        assert len({k for k in samples.scene[val].tolist()}) == 6


def test_split_holds_out_recordings_of_every_source():
    scenes = windows_of({"a1": 2, "a2": 2, "a3": 2, "a4": 2, "b1": 1, "b2": 1, "c1": 2})
    samples = build_samples(scenes, [pairs(s) for s in scenes], ModelConfig())
    recordings = [s.scene_id.split("@")[0] for s in scenes]
    strata = [r[0] for r in recordings]
    split = validation_split(present(samples), 0.25, 0, recordings, strata)
    train, val = split_masks(samples, split)
    held = {recordings[k] for k in samples.scene[val].tolist()}
    assert len([r for r in held if r[0] == "a"]) == 1  # round(0.25 * 4)
    assert len([r for r in held if r[0] == "b"]) == 1  # at least one, never both
    assert not [r for r in held if r[0] == "c"]  # one recording: training only
    assert len(train) + len(val) == len(samples)


def test_time_split_of_one_recording_uses_its_clock():
    scenes = windows_of({"rec": 3})
    for k, scene in enumerate(scenes):  # windows overlap on the recording's clock
        object.__setattr__(scene, "timestamps", scene.timestamps + 0.4 * k)
    samples = build_samples(scenes, [pairs(s) for s in scenes], ModelConfig())
    times = torch.tensor(
        [float(scenes[s].timestamps[t]) for s, t in zip(samples.scene, samples.t, strict=True)]
    )
    span = (float(times.min()), float(times.max()))
    split = validation_split(present(samples), 0.25, 0, ["rec"] * 3, span=span)
    train, val = split_masks(samples, split, times)
    assert split.kind == "time" and float(times[train].max()) < float(times[val].min())
    # the last quarter of 0 .. 1.5 s: after 1.125 s, only the last windows reach it
    assert abs(float(times[val].min()) - 1.2) < 1e-6
