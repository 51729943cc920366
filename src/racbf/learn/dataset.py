"""Training samples for γ: one per interacting pair (i, j) and step t (paper Sec. IV-B, V-B).

Each sample holds, for both agents' views of the pair, the quantities the loss and the Table-1
metrics need, computed once from the scene's fitted states and inputs:

    c_k      = L_{g_k}h·u_k + ½(α h + L_f h)          (eq. 8 with γ = 0: the even split)
    worst_k  = L_{g_k}h·u_k + α h + L_f h + min_{u_l ∈ 𝒰} L_{g_l}h·u_l        (eq. 6)

plus the features of each view (:func:`racbf.learn.features.pair_features`) and
the (scene, agent, step) of each agent's raster. A batch holds every pair of a few (scene, step)
groups, so an agent's raster at a step is rendered and encoded once for all of its pairs.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np
import torch

from racbf.barrier import BarrierConfig, barrier_terms
from racbf.constraints import InputBounds, ra_cbf_constraint, worst_case_constraint
from racbf.data.scene import Scene
from racbf.errors import RacbfError
from racbf.learn.features import pair_features
from racbf.learn.model import ModelConfig

DEFAULT_BARRIER, DEFAULT_BOUNDS = BarrierConfig(), InputBounds()


@dataclass(frozen=True)
class PairSamples:
    """P pair samples; integer fields ``[P]`` int64, the rest float32 (or the dtype asked of
    :func:`scene_samples`).

    Attributes:
        scene, t, agent_i, agent_j: scene index (into the scene list), step, agents (i < j).
        features_i, features_j: ``[P, F]`` features seen from i and from j
            (:func:`racbf.learn.features.pair_features`; the first 6 are the relative states).
        c_i, c_j: even-split constraint values c_k ``[P]``; worst_i, worst_j: eq. 6 ``[P]``.
        h: barrier value ``[P]``.
    """

    scene: torch.Tensor
    t: torch.Tensor
    agent_i: torch.Tensor
    agent_j: torch.Tensor
    features_i: torch.Tensor
    features_j: torch.Tensor
    c_i: torch.Tensor
    c_j: torch.Tensor
    worst_i: torch.Tensor
    worst_j: torch.Tensor
    h: torch.Tensor

    def __len__(self) -> int:
        return int(self.scene.shape[0])

    def subset(self, index: torch.Tensor | np.ndarray) -> PairSamples:
        """The samples at ``index [Q]``."""
        index = torch.as_tensor(index, dtype=torch.long)
        return PairSamples(*(getattr(self, f.name)[index] for f in fields(self)))

    @staticmethod
    def concat(parts: Sequence[PairSamples]) -> PairSamples:
        return PairSamples(
            *(torch.cat([getattr(p, f.name) for p in parts]) for f in fields(PairSamples))
        )


def scene_samples(
    scene: Scene,
    scene_index: int,
    rows: np.ndarray,
    model: ModelConfig,
    barrier: BarrierConfig = DEFAULT_BARRIER,
    alpha: float = 0.5,
    bounds: InputBounds = DEFAULT_BOUNDS,
    dtype: torch.dtype = torch.float32,
) -> PairSamples:
    """Samples of ``scene`` for pair rows ``[P, 3]`` (i, j, t), e.g. from :func:`racbf.data.pairs`.

    Barrier terms are computed in float64; the float fields are returned as ``dtype``.
    """
    rows = np.asarray(rows, dtype=np.int64).reshape(-1, 3)
    i, j, t = (torch.as_tensor(rows[:, k]) for k in range(3))
    states = torch.as_tensor(scene.states, dtype=torch.float64)
    inputs = torch.as_tensor(scene.inputs, dtype=torch.float64)
    extents = torch.as_tensor(scene.extents, dtype=torch.float64)
    x_i, x_j = states[i, t], states[j, t]
    terms = barrier_terms(x_i, x_j, extents[i], extents[j], barrier)
    u_i, u_j = inputs[i, t], inputs[j, t]
    seen_by_j = terms.swapped()
    f32 = dtype
    features_i, features_j = pair_features(scene, i, j, t, model)
    return PairSamples(
        scene=torch.full((rows.shape[0],), scene_index, dtype=torch.long),
        t=t,
        agent_i=i,
        agent_j=j,
        features_i=features_i.to(f32),
        features_j=features_j.to(f32),
        c_i=ra_cbf_constraint(terms, u_i, 0.0, alpha).to(f32),
        c_j=ra_cbf_constraint(seen_by_j, u_j, 0.0, alpha).to(f32),
        worst_i=worst_case_constraint(terms, u_i, alpha, bounds).to(f32),
        worst_j=worst_case_constraint(seen_by_j, u_j, alpha, bounds).to(f32),
        h=terms.h.to(f32),
    )


def build_samples(
    scenes: Sequence[Scene],
    rows: Sequence[np.ndarray],
    model: ModelConfig,
    barrier: BarrierConfig = DEFAULT_BARRIER,
    alpha: float = 0.5,
) -> PairSamples:
    """Samples of every scene; ``rows[k]`` are scene k's ``[P_k, 3]`` pairs."""
    parts = [
        scene_samples(s, k, r, model, barrier, alpha)
        for k, (s, r) in enumerate(zip(scenes, rows, strict=True))
        if len(r)
    ]
    if not parts:
        return scene_samples(scenes[0], 0, np.zeros((0, 3)), model, barrier, alpha)
    return PairSamples.concat(parts)


def check_finite_samples(samples: PairSamples, scenes: Sequence[Scene]) -> None:
    """RacbfError naming the scene, step and agents of the first sample with a NaN / inf
    value (non-finite states or inputs in the data): the loss would turn NaN at its batch."""
    for f in fields(PairSamples):
        values = getattr(samples, f.name)
        if not values.is_floating_point():
            continue
        bad = ~torch.isfinite(values.reshape(len(samples), -1)).all(dim=1)
        if bool(bad.any()):
            k = int(torch.nonzero(bad)[0])
            scene = scenes[int(samples.scene[k])]
            i, j = int(samples.agent_i[k]), int(samples.agent_j[k])
            raise RacbfError(
                f"scene {scene.scene_id!r} step {int(samples.t[k])} agents "
                f"{scene.agent_ids[i]}/{scene.agent_ids[j]}: {f.name} is not a "
                "finite number (the data hold NaN or inf states or inputs)"
            )


def data_fingerprint(scenes: Sequence[Scene], rows: Sequence[np.ndarray]) -> str:
    """BLAKE2b digest of everything training reads from the data (every scene's arrays, ids,
    map and pair rows): equal digests mean the same training data. ``"blake2b:<hex>"``."""
    digest = hashlib.blake2b(digest_size=16)

    def feed(value) -> None:
        array = np.ascontiguousarray(value)
        if array.dtype == object or array.dtype.kind == "U":
            array = np.ascontiguousarray(array.astype(str).astype(np.str_))
        digest.update(f"{array.dtype.str}{array.shape};".encode())
        digest.update(array.tobytes())

    for scene, scene_rows in zip(scenes, rows, strict=True):
        for value in (
            scene.scene_id,
            scene.dt,
            scene.timestamps,
            list(scene.agent_ids),
            list(scene.agent_types),
            scene.extents,
            scene.states,
            scene.inputs,
            scene.valid,
            np.asarray(scene_rows, dtype=np.int64),
        ):
            feed(value)
        scene_map = scene.map
        feed(scene_map is not None)
        if scene_map is not None:
            for polygon in (*scene_map.drivable_areas, *scene_map.crossings):
                feed(polygon)
            for lane in scene_map.lanes:
                for line in (lane.centerline, lane.left_boundary, lane.right_boundary):
                    feed(np.zeros((0, 2)) if line is None else line)
            feed([len(scene_map.drivable_areas), len(scene_map.crossings), len(scene_map.lanes)])
    return f"blake2b:{digest.hexdigest()}"


def step_groups(samples: PairSamples) -> list[torch.Tensor]:
    """Sample indices grouped by (scene, step), groups ordered by scene then step."""
    if len(samples) == 0:
        return []
    key = samples.scene * (int(samples.t.max()) + 1) + samples.t
    order = torch.argsort(key, stable=True)
    _, counts = torch.unique_consecutive(key[order], return_counts=True)
    return list(torch.split(order, counts.tolist()))


def quantize_raster(raster: torch.Tensor) -> torch.Tensor:
    """Rasters in [0, 1] -> uint8 (256 levels); training caches them this way and
    :class:`racbf.learn.annotate.SceneGamma` applies the same rounding, so both see the same
    input. ``[..., C, H, W]`` float -> uint8."""
    return torch.round(raster.clamp(0.0, 1.0) * 255.0).to(torch.uint8)


class StepDataset(torch.utils.data.Dataset):
    """Items are (scene, step) groups of samples; the collate turns a list of them into a batch.

    Args:
        samples: all samples.
        scenes: the scenes the samples index (for rasters).
        raster: raster geometry, or None for a state-only model (no rasters rendered).
        cache_mb: rendered rasters (uint8) are kept for later epochs up to this many MiB per
            process; 0 renders every batch anew.
    """

    def __init__(
        self, samples: PairSamples, scenes: Sequence[Scene], raster=None, cache_mb: float = 2048.0
    ):
        self.samples, self.scenes, self.raster = samples, list(scenes), raster
        self.groups = step_groups(samples)
        self.cache_bytes = int(cache_mb * 2**20)
        self._rasterizers: dict[int, object] = {}  # per process, built on first use
        self._cache: dict[tuple[int, int, int], torch.Tensor] = {}
        self._cached_bytes = 0

    def __len__(self) -> int:
        return len(self.groups)

    def __getitem__(self, k: int) -> torch.Tensor:
        return self.groups[k]

    def collate(self, groups: list[torch.Tensor]) -> dict[str, torch.Tensor | None]:
        """Batch of the samples of ``groups``: the :class:`PairSamples` fields, plus ``rasters``
        ``[K, C, H, W]`` of the K unique (scene, agent, step) keys (None without raster) and
        ``raster_i``, ``raster_j`` ``[B]`` indices into them, and ``index`` ``[B]`` (each
        pair's index into the dataset's samples)."""
        batch = self.samples.subset(torch.cat(groups))
        out: dict[str, torch.Tensor | None] = {
            f.name: getattr(batch, f.name) for f in fields(PairSamples)
        }
        out["index"] = torch.cat(groups)  # each pair's index into ``samples``
        if self.raster is None:
            n = len(batch)
            out.update(
                rasters=None,
                raster_i=torch.zeros(n, dtype=torch.long),
                raster_j=torch.zeros(n, dtype=torch.long),
            )
            return out
        rasters, raster_i, raster_j = self.render(batch)
        out.update(rasters=rasters, raster_i=raster_i, raster_j=raster_j)
        return out

    def render(self, batch: PairSamples) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Unique rasters of a batch (the agent-j channel empty, see
        :meth:`racbf.data.raster.SceneRasterizer.render`), float in [0, 1] after
        :func:`quantize_raster`, and each pair's two indices into them."""
        n = len(batch)
        keys = torch.stack(
            (
                torch.cat((batch.scene, batch.scene)),
                torch.cat((batch.agent_i, batch.agent_j)),
                torch.cat((batch.t, batch.t)),
            ),
            dim=1,
        )
        unique, inverse = torch.unique(keys, dim=0, return_inverse=True)
        wanted = [tuple(k) for k in unique.tolist()]
        fresh = self._render_missing([k for k in wanted if k not in self._cache])
        images = torch.stack([self._cache[k] if k in self._cache else fresh[k] for k in wanted])
        return images.to(torch.float32) / 255.0, inverse[:n], inverse[n:]

    def _render_missing(self, keys: list[tuple[int, int, int]]) -> dict:
        """Render ``keys`` (scene, agent, step) as uint8, caching them while the budget lasts."""
        out = {}
        for s in sorted({k[0] for k in keys}):
            mine = [k for k in keys if k[0] == s]
            agent = np.array([k[1] for k in mine])
            step = np.array([k[2] for k in mine])
            images = quantize_raster(self._rasterizer(s).render(agent, step))
            for key, image in zip(mine, images, strict=True):
                out[key] = image
                if self._cached_bytes + image.numel() <= self.cache_bytes:
                    self._cache[key] = image.clone()
                    self._cached_bytes += image.numel()
        return out

    def _rasterizer(self, scene_index: int):
        if scene_index not in self._rasterizers:
            from racbf.data.raster import SceneRasterizer

            self._rasterizers[scene_index] = SceneRasterizer(self.scenes[scene_index], self.raster)
        return self._rasterizers[scene_index]


class EpochSampler(torch.utils.data.Sampler[int]):
    """A permutation of ``range(n)`` drawn from ``seed + epoch``: the same order after a resume
    (Lightning calls :meth:`set_epoch` before every epoch)."""

    def __init__(self, n: int, seed: int, shuffle: bool = True):
        self.n, self.seed, self.shuffle, self.epoch = n, seed, shuffle, 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return self.n

    def __iter__(self):
        if not self.shuffle:
            return iter(range(self.n))
        generator = torch.Generator().manual_seed(self.seed + self.epoch)
        return iter(torch.randperm(self.n, generator=generator).tolist())


def validation_split(
    samples: PairSamples,
    val_fraction: float,
    seed: int,
    recordings: Sequence[str] | None = None,
    strata: Sequence[str] | None = None,
    times: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, str]:
    """Hold out whole recordings (``"recording"``), never single windows of one: windows cut
    from one recording overlap (:mod:`racbf.data.windows`), so a split by window would put the
    same seconds on both sides. With one recording, hold out the last part of its time span
    (``"time"``) instead.

    Args:
        recordings: the recording of each scene index (e.g. ``(source, recording_id)`` as a
            string); None: every scene is its own recording.
        strata: the source of each scene index; recordings are drawn for the validation side
            within each source (``round(val_fraction · n)`` of its n recordings, at least one,
            and never all of them), so every source with two or more recordings is held out
            in proportion. None: one stratum.
        times: ``[P]`` time of each sample on its recording's clock, for the time split
            (default: the step ``samples.t``).
    Returns:
        (train indices, validation indices, kind).
    """
    present = torch.unique(samples.scene).tolist()
    recording_of = {k: recordings[k] if recordings is not None else str(k) for k in present}
    stratum_of = {k: strata[k] if strata is not None else "" for k in present}
    by_stratum: dict[str, list[str]] = {}
    for k in present:
        names = by_stratum.setdefault(stratum_of[k], [])
        if recording_of[k] not in names:
            names.append(recording_of[k])
    if sum(len(v) for v in by_stratum.values()) > 1:
        generator = torch.Generator().manual_seed(seed)
        held_recordings: set[str] = set()
        for stratum in sorted(by_stratum):
            names = sorted(by_stratum[stratum])
            if len(names) < 2:
                continue  # a one-recording source trains only
            order = torch.randperm(len(names), generator=generator).tolist()
            n_val = min(max(1, round(val_fraction * len(names))), len(names) - 1)
            held_recordings.update(names[k] for k in order[:n_val])
        if not held_recordings:  # every source has one recording: hold out one of them
            names = sorted({recording_of[k] for k in present})
            held_recordings = {names[int(torch.randint(len(names), (1,), generator=generator))]}
        held_scenes = torch.tensor([k for k in present if recording_of[k] in held_recordings])
        held = torch.isin(samples.scene, held_scenes)
        kind = "recording"
    else:
        clock = samples.t.to(torch.float64) if times is None else times.to(torch.float64)
        t0, t1 = (float(clock.min()), float(clock.max())) if len(samples) else (0.0, 0.0)
        cut = t0 + (1.0 - val_fraction) * (t1 - t0)
        held = clock > cut
        kind = "time"
    return torch.nonzero(~held).flatten(), torch.nonzero(held).flatten(), kind
