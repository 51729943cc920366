"""Pair-sample shards (racbf.learn.shards) and the stream that reads them (racbf.learn.stream)."""

from __future__ import annotations

import itertools
import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from racbf.data import pairs
from racbf.data.raster import RasterConfig, SceneRasterizer
from racbf.errors import RacbfError
from racbf.learn.config import TrainConfig
from racbf.learn.dataset import Split, quantize_raster, scene_samples, strided
from racbf.learn.shards import MANIFEST, open_samples, read_shard, write_samples
from racbf.learn.stream import PairStream, Part, stream_loader
from tests.learn.scenes import traffic_scene

EVERY_STEP = TrainConfig(step_stride=1)


def written(tmp_path, config=EVERY_STEP, count=4, steps=10, shard_rows=None):
    scenes = [traffic_scene(k, agents=4, steps=steps) for k in range(count)]
    scenes[1] = replace(scenes[1], agent_types=["vehicle", "pedestrian", "vehicle", "cyclist"])
    rows = [pairs(s, vehicles_only=False) for s in scenes]
    if shard_rows is not None:
        from racbf.learn.shards import ShardWriter

        writer = ShardWriter(tmp_path, config, shard_rows)
        for s, r in zip(scenes, rows, strict=True):
            writer.add(s, r)
        writer.close()
    else:
        write_samples(tmp_path, zip(scenes, rows, strict=True), config)
    return scenes, rows, open_samples(tmp_path, count)


def everything(samples):
    return np.concatenate([read_shard(samples, k) for k in range(len(samples.shards))])


def test_shards_hold_every_sample_of_every_scene(tmp_path):
    config = TrainConfig(step_stride=3)
    scenes, rows, samples = written(tmp_path, config)
    records = everything(samples)
    for k, (scene, scene_rows) in enumerate(zip(scenes, rows, strict=True)):
        kept = strided(scene_rows, 3)
        assert (kept[:, 2] % 3 == 0).all()
        mine = records[records["scene"] == k]
        assert samples.scene_rows[k] == len(kept) == len(mine)
        assert samples.scene_groups[k] == len(np.unique(kept[:, 2]))
        assert (np.diff(mine["t"]) >= 0).all()  # steps in order
        expected = scene_samples(scene, k, mine[["agent_i", "agent_j", "t"]].tolist(), config.model)
        for name in ("features_i", "features_j", "c_i", "c_j", "worst_i", "worst_j", "h"):
            assert np.array_equal(mine[name], getattr(expected, name).numpy()), name
        assert np.array_equal(mine["time"], scene.timestamps[mine["t"]])
        names = np.array(samples.types)
        assert list(names[mine["type_i"]]) == [scene.agent_types[a] for a in mine["agent_i"]]
        assert list(names[mine["type_j"]]) == [scene.agent_types[a] for a in mine["agent_j"]]
    assert {"pedestrian", "cyclist"} <= set(samples.types)


def test_shards_end_at_scene_boundaries(tmp_path):
    _, _, samples = written(tmp_path, shard_rows=50)
    assert len(samples.shards) > 1
    seen = []
    for k, shard in enumerate(samples.shards):
        scenes = set(read_shard(samples, k)["scene"].tolist())
        assert scenes == set(range(shard["first"], shard["last"] + 1)) - {
            s for s in range(samples.num_scenes) if samples.scene_rows[s] == 0
        }
        seen += sorted(scenes)
    assert seen == sorted(set(seen))  # no scene in two shards


def damage_header(file):
    data = bytearray(file.read_bytes())
    at = data.index(b"<f4")
    data[at : at + 3] = b"<f8"
    file.write_bytes(bytes(data))


def damage_value(file):
    data = bytearray(file.read_bytes())
    header = data.index(b"\n") + 1
    records = np.frombuffer(bytes(data[header:]), dtype=np.uint8).copy()
    array = np.frombuffer(records.tobytes(), dtype=open_samples(file.parent).dtype).copy()
    array["c_i"][0] = np.nan
    file.write_bytes(bytes(data[:header]) + array.tobytes())


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        (lambda f: f.write_bytes(f.read_bytes()[:-7]), "bytes, the manifest lists"),
        (lambda f: f.write_bytes(b"not a numpy file at all"), "corrupt sample shard"),
        (damage_header, "the manifest lists"),
        (damage_value, "c_i holds NaN or infinite values"),
        (lambda f: f.unlink(), "missing sample shard"),
    ],
)
def test_corrupt_shard_is_a_one_line_error_naming_it(tmp_path, damage, message):
    _, _, samples = written(tmp_path)
    file = tmp_path / samples.shards[0]["file"]
    damage(file)
    with pytest.raises(RacbfError) as err:
        read_shard(samples, 0)
    assert str(err.value).startswith(f"{file}: ") and message in str(err.value)
    assert "\n" not in str(err.value)


def test_bad_manifest_is_refused(tmp_path):
    written(tmp_path)
    manifest = json.loads((tmp_path / MANIFEST).read_text())
    manifest["shards"][0]["file"] = "../elsewhere.npy"
    (tmp_path / MANIFEST).write_text(json.dumps(manifest))
    with pytest.raises(RacbfError, match="not a valid samples manifest"):
        open_samples(tmp_path)
    with pytest.raises(RacbfError, match="4 scenes listed, the prepared data has 5"):
        manifest["shards"][0]["file"] = "00000.npy"
        (tmp_path / MANIFEST).write_text(json.dumps(manifest))
        open_samples(tmp_path, 5)


def stream(samples, split, held=False, shuffle=True, buffer=4096, spb=3, **kw):
    part = Part(samples, 0, np.arange(len(samples.types), dtype=np.int16))
    return PairStream([part], split, held, spb, 0, shuffle, buffer, **kw)


def keys_of(batches):
    return [
        (int(s), int(t), int(i), int(j))
        for b in batches
        for s, t, i, j in zip(b["scene"], b["t"], b["agent_i"], b["agent_j"], strict=True)
    ]


@pytest.mark.parametrize("buffer", [4096, 5])
def test_an_epoch_streams_every_training_sample_once(tmp_path, buffer):
    _, _, samples = written(tmp_path, shard_rows=40)
    split = Split("recording", frozenset({2}))
    records = everything(samples)
    train = records[records["scene"] != 2]
    expected = sorted(zip(*(train[k].tolist() for k in ("scene", "t", "agent_i", "agent_j"))))
    data = stream(samples, split, buffer=buffer)
    first = list(data)
    assert sorted(keys_of(first)) == expected and len(first) == len(data)
    for b in first:  # a batch holds whole (scene, step) groups
        groups = set(zip(b["scene"].tolist(), b["t"].tolist(), strict=True))
        assert len(groups) <= 3
        whole = sum(((train["scene"] == s) & (train["t"] == t)).sum() for s, t in groups)
        assert len(b["scene"]) == whole
    assert keys_of(list(data)) == keys_of(first)  # the same epoch again: the same order
    data.set_epoch(1)
    second = list(data)
    assert sorted(keys_of(second)) == expected and keys_of(second) != keys_of(first)
    held = stream(samples, split, held=True, shuffle=False)
    assert {k[0] for k in keys_of(list(held))} == {2}


def test_shares_of_a_stream_split_each_batch_of_one(tmp_path):
    """Two ranks with 2 groups per batch see, step by step, the 4 groups of one process."""
    _, _, samples = written(tmp_path, count=5, shard_rows=40)
    split = Split("recording", frozenset({4}))
    one = list(stream(samples, split, spb=4))

    def share(k):
        data = stream(samples, split, spb=2)
        data._shares = lambda: (k, 2)  # type: ignore[method-assign]
        return list(data)

    parts = [share(0), share(1)]
    assert len(parts[0]) == len(parts[1])
    total = sum((~split.held_out(np.arange(5), np.zeros(5))) * samples.scene_groups)
    assert sum(len(set(zip(b["scene"].tolist(), b["t"].tolist()))) for b in one) == total
    for step, (a, b) in enumerate(zip(*parts, strict=True)):
        assert sorted(keys_of([a, b])) == sorted(keys_of([one[step]])), step


def test_a_loaders_workers_live_across_epochs_and_follow_the_epoch(tmp_path):
    """Two DataLoader workers serve every epoch (the same processes), and each epoch they
    stream, batch for batch, what the two shares of that epoch's stream hold."""
    _, _, samples = written(tmp_path, count=5, shard_rows=40)
    split = Split("recording", frozenset({4}))

    def share(k, epoch):
        data = stream(samples, split, num_workers=2)
        data._shares = lambda: (k, 2)  # type: ignore[method-assign]
        data.set_epoch(epoch)
        return list(data)

    loader = stream_loader(stream(samples, split, num_workers=2), 2)
    seen, workers = [], []
    for epoch in (0, 1):
        loader.sampler.set_epoch(epoch)
        got = keys_of(list(loader))
        parts = [share(0, epoch), share(1, epoch)]
        interleaved = [b for pair in itertools.zip_longest(*parts) for b in pair if b is not None]
        assert got == keys_of(interleaved), epoch
        seen.append(got)
        workers.append([w.pid for w in loader._iterator._workers])
    assert seen[0] != seen[1] and sorted(seen[0]) == sorted(seen[1])
    assert workers[0] == workers[1]


def test_batches_render_each_agent_step_once_and_index_it(tmp_path):
    scenes, _, samples = written(tmp_path, count=2, steps=6)
    config = RasterConfig()
    data = stream(
        samples, Split("recording", frozenset()), raster=config, scene_of=scenes.__getitem__
    )
    data.cache_bytes = 2**30
    batch = next(iter(data))
    keys = set()
    for s, i, j, t in zip(batch["scene"], batch["agent_i"], batch["agent_j"], batch["t"]):
        keys |= {(int(s), int(i), int(t)), (int(s), int(j), int(t))}
    assert batch["rasters"].shape == (len(keys), 6, 64, 64)
    for p in range(len(batch["scene"])):
        s, t = int(batch["scene"][p]), int(batch["t"][p])
        for agent, idx in (
            (batch["agent_i"][p], batch["raster_i"][p]),
            (batch["agent_j"][p], batch["raster_j"][p]),
        ):
            direct = SceneRasterizer(scenes[s], config).render([int(agent)], [t])[0]
            assert torch.equal(batch["rasters"][idx], quantize_raster(direct).float() / 255)
    again = next(iter(data))  # from the cache, identical
    assert torch.equal(again["rasters"], batch["rasters"])


def test_prepared_shards_scratch_samples_and_scenes_train_alike(tmp_path):
    """A run streams the same samples from ``D/samples``, from samples it writes itself (a
    folder prepared without them) and from scenes in memory: equal metrics and weights."""
    from racbf.data.prepared import load_prepared_pairs, read_summary, save_prepared
    from racbf.learn.model import ModelConfig
    from racbf.learn.train import fit, fit_prepared
    from racbf.pipelines.prepare import write_pair_samples

    scenes = [traffic_scene(k, agents=4, steps=16) for k in range(4)]
    for name in ("with", "without"):
        save_prepared(scenes, tmp_path / name, source="sim")
    write_pair_samples(tmp_path / "with", read_summary(tmp_path / "with"))
    cfg = TrainConfig(model=ModelConfig(encoder="none"), epochs=1, steps_per_batch=2)
    a = fit_prepared([tmp_path / "with"], tmp_path / "a", cfg, progress=False)
    b = fit_prepared([tmp_path / "without"], tmp_path / "b", cfg, progress=False)
    rows = load_prepared_pairs(tmp_path / "with")
    c = fit(scenes, rows, tmp_path / "c", cfg, progress=False, sources=["sim"] * 4)
    assert a == b == c and a is not None and a["train_constraints"] > 0
    weights = [torch.load(tmp_path / r / "model.pt", weights_only=True) for r in "abc"]
    assert all(torch.equal(weights[0][k], w[k]) for w in weights[1:] for k in weights[0])
    records = [json.loads((tmp_path / r / "data.json").read_text()) for r in "abc"]
    assert records[0] == records[1] == records[2]
    assert not [p for p in tmp_path.iterdir() if ".samples-" in p.name]  # scratch removed


def test_a_scene_without_pairs_keeps_its_place(tmp_path):
    scenes = [traffic_scene(0, agents=3, steps=6), traffic_scene(1, agents=1, steps=6)]
    scenes.append(traffic_scene(2, agents=3, steps=6))
    rows = [pairs(s) for s in scenes]
    assert len(rows[1]) == 0
    write_samples(tmp_path, zip(scenes, rows, strict=True), EVERY_STEP)
    samples = open_samples(tmp_path, 3)
    assert samples.scene_rows.tolist() == [len(rows[0]), 0, len(rows[2])]
    assert set(everything(samples)["scene"].tolist()) == {0, 2}


@pytest.mark.parametrize("types", [False, True])
def test_a_batch_of_one_row_collates_whatever_the_record_size(tmp_path, types):
    from racbf.learn.model import ModelConfig

    config = replace(EVERY_STEP, model=ModelConfig(encoder="none", type_features=types))
    _, _, samples = written(tmp_path, config)
    one = read_shard(samples, 0)[:1]  # a strided view of one record
    batch = stream(samples, Split("recording", frozenset()), shuffle=False).collate(one)
    for name in ("scene", "c_i", "share", "time", "features_i"):
        assert np.array_equal(batch[name].numpy(), one[name]), name
    assert samples.dtype.itemsize % 8 != 0  # a record size the float64 field does not divide
