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
from racbf.constraints import (
    InputBounds,
    even_share,
    ra_cbf_constraint,
    worst_case_constraint,
)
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
        share: ½(α h + L_f h) ``[P]``, each agent's even share of the pair's CBF budget (the
            bound of γ with ``gamma_bound: even_share``, :func:`racbf.constraints.bounded_gamma`).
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
    share: torch.Tensor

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
        share=even_share(terms, alpha).to(f32),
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


def check_finite_samples(samples: PairSamples, scene: Scene) -> None:
    """RacbfError naming the scene, step and agents of the first sample of ``scene`` with a
    NaN / inf value (non-finite states or inputs in the data): the loss would turn NaN at its
    batch."""
    if len(samples) == 0:
        return
    for f in fields(PairSamples):
        values = getattr(samples, f.name)
        if not values.is_floating_point():
            continue
        bad = ~torch.isfinite(values.reshape(len(samples), -1)).all(dim=1)
        if bool(bad.any()):
            k = int(torch.nonzero(bad)[0])
            i, j = int(samples.agent_i[k]), int(samples.agent_j[k])
            raise RacbfError(
                f"scene {scene.scene_id!r} step {int(samples.t[k])} agents "
                f"{scene.agent_ids[i]}/{scene.agent_ids[j]}: {f.name} is not a "
                "finite number (the data hold NaN or inf states or inputs)"
            )


def strided(rows: np.ndarray, stride: int) -> np.ndarray:
    """The pair rows ``[P, 3]`` (i, j, t) of the steps ``t % stride == 0``."""
    rows = np.asarray(rows, dtype=np.int64).reshape(-1, 3)
    return rows if stride == 1 else rows[rows[:, 2] % stride == 0]


class DataDigest:
    """BLAKE2b digest of everything training reads from the data, fed scene by scene (every
    scene's arrays, ids, map and pair rows): equal digests mean the same training data."""

    def __init__(self) -> None:
        self._digest = hashlib.blake2b(digest_size=16)

    def _feed(self, value) -> None:
        array = np.ascontiguousarray(value)
        if array.dtype == object or array.dtype.kind == "U":
            array = np.ascontiguousarray(array.astype(str).astype(np.str_))
        self._digest.update(f"{array.dtype.str}{array.shape};".encode())
        self._digest.update(array.tobytes())

    def add(self, scene: Scene, rows: np.ndarray) -> None:
        feed = self._feed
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
            np.asarray(rows, dtype=np.int64),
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

    def hexdigest(self) -> str:
        """``"blake2b:<hex>"``."""
        return f"blake2b:{self._digest.hexdigest()}"


def data_fingerprint(scenes: Sequence[Scene], rows: Sequence[np.ndarray]) -> str:
    """:class:`DataDigest` of ``scenes`` and their pair rows. ``"blake2b:<hex>"``."""
    digest = DataDigest()
    for scene, scene_rows in zip(scenes, rows, strict=True):
        digest.add(scene, scene_rows)
    return digest.hexdigest()


def quantize_raster(raster: torch.Tensor) -> torch.Tensor:
    """Rasters in [0, 1] -> uint8 (256 levels); training caches them this way and
    :class:`racbf.learn.annotate.SceneGamma` applies the same rounding, so both see the same
    input. ``[..., C, H, W]`` float -> uint8."""
    return torch.round(raster.clamp(0.0, 1.0) * 255.0).to(torch.uint8)


@dataclass(frozen=True)
class Split:
    """Which samples a run validates on: the scenes of whole held-out recordings
    (``kind == "recording"``, ``held`` their indices), or, with one recording, the samples after
    ``cut`` on its clock (``kind == "time"``)."""

    kind: str
    held: frozenset[int] = frozenset()
    cut: float = 0.0

    def held_out(self, scene: np.ndarray, time: np.ndarray) -> np.ndarray:
        """``[P]`` bool: the samples of scenes ``scene [P]`` at times ``time [P]`` (s) that
        are validated on."""
        if self.kind == "time":
            return np.asarray(time) > self.cut
        return np.isin(np.asarray(scene), np.fromiter(self.held, dtype=np.int64))


def validation_split(
    present: Sequence[int],
    val_fraction: float,
    seed: int,
    recordings: Sequence[str] | None = None,
    strata: Sequence[str] | None = None,
    span: tuple[float, float] = (0.0, 0.0),
) -> Split:
    """Hold out whole recordings (``"recording"``), never single windows of one: windows cut
    from one recording overlap (:mod:`racbf.data.windows`), so a split by window would put the
    same seconds on both sides. With one recording, hold out the last part of its time span
    (``"time"``) instead.

    Args:
        present: the scene indices that have samples.
        recordings: the recording of each scene index (e.g. ``(source, recording_id)`` as a
            string); None: every scene is its own recording.
        strata: the source of each scene index; recordings are drawn for the validation side
            within each source (``round(val_fraction · n)`` of its n recordings, at least one,
            and never all of them), so every source with two or more recordings is held out
            in proportion. None: one stratum.
        span: (first, last) time of the samples on their recording's clock, s, for the time
            split: the samples after ``first + (1 − val_fraction)·(last − first)`` are held out.
    """
    present = sorted(int(k) for k in present)
    recording_of = {k: recordings[k] if recordings is not None else str(k) for k in present}
    stratum_of = {k: strata[k] if strata is not None else "" for k in present}
    by_stratum: dict[str, list[str]] = {}
    for k in present:
        names = by_stratum.setdefault(stratum_of[k], [])
        if recording_of[k] not in names:
            names.append(recording_of[k])
    if sum(len(v) for v in by_stratum.values()) <= 1:
        t0, t1 = span
        return Split("time", cut=t0 + (1.0 - val_fraction) * (t1 - t0))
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
    return Split("recording", frozenset(k for k in present if recording_of[k] in held_recordings))
