"""Using a trained γ: the γ of a scene's pairs and per-pair annotation of a log (Sec. V-B, V-D).

:class:`SceneGamma` scores pairs of any :class:`Scene` (a recorded log or the rollout so far)
with a :class:`racbf.gamma.GammaModel` (:func:`racbf.load_gamma_model` of a run or an export). :func:`annotate` adds, for every pair and
step, the barrier value, the RA-CBF constraint values with the learned γ (eq. 8), the even split
(γ ≡ 0) and the worst case (eq. 6): the rows of ``racbf responsibility``.
"""

from __future__ import annotations

import csv
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import torch

from racbf import atomic
from racbf.constraints import bounded_gamma
from racbf.data.lanes import LaneIndex
from racbf.data.raster import MapBitmap
from racbf.data.scene import Scene
from racbf.gamma import MANIFEST, GammaModel, OnnxGammaModel
from racbf.learn.config import TrainConfig, export_train_config
from racbf.learn.dataset import quantize_raster, scene_samples
from racbf.learn.features import pair_features
from racbf.learn.model import GammaNet
from racbf.learn.torch_gamma import TorchGammaModel

#: extra map drawn around a closed-loop scene's agents, m (about 10 s of highway driving)
MAP_MARGIN_M = 300.0

CSV_COLUMNS = (
    "scene_id",
    "t",
    "step",
    "agent_i",
    "agent_j",
    "type_i",
    "type_j",
    "gamma_i",
    "gamma_j",
    "h",
    "constraint_i",
    "constraint_j",
    "even_split_i",
    "even_split_j",
    "worst_case_i",
    "worst_case_j",
    "speed_i",
    "speed_j",
)


class SceneGamma:
    """γ(i, x) and γ(j, x) for pairs of a scene, from one :class:`racbf.gamma.GammaModel`.

    The one way from a γ model to the γ of a scene's pairs (``racbf responsibility``, the
    forensic verdicts, the closed-loop filter, the surfaces): the pairs' features by the
    model's spec (:func:`racbf.learn.features.pair_features`), then the model; a raster
    model's rasters are drawn here and go through its torch network. Load the model with
    :func:`racbf.load_gamma_model` (a ``racbf export`` or ``racbf train`` folder):
    ``SceneGamma(racbf.load_gamma_model(folder))``.

    Args:
        model: a :class:`racbf.learn.torch_gamma.TorchGammaModel` (its training config) or an
            :class:`racbf.gamma.OnnxGammaModel` (the training config in its ``model.json``).
        chunk_pairs: pairs scored per forward pass (bounds memory).
    """

    def __init__(self, model: GammaModel, chunk_pairs: int = 1024):
        if isinstance(model, TorchGammaModel):
            self.config: TrainConfig = model.config
            self.net: GammaNet | None = model.net
            self.device = model.device
        elif isinstance(model, OnnxGammaModel):
            self.config = export_train_config(model.manifest, model.folder / MANIFEST)
            self.net, self.device = None, torch.device("cpu")
        else:
            raise TypeError(
                f"{type(model).__name__}: SceneGamma takes a TorchGammaModel or an "
                "OnnxGammaModel (racbf.load_gamma_model), whose training config it reads"
            )
        self.model, self.chunk_pairs = model, chunk_pairs
        self._lane_cache: tuple[object, LaneIndex] | None = None
        self._map_cache: tuple[object, MapBitmap | None] | None = None

    @torch.no_grad()
    def __call__(self, scene: Scene, t_idx, i_idx, j_idx) -> tuple[np.ndarray, np.ndarray]:
        """(γ_i, γ_j) for pairs (i_idx[p], j_idx[p]) at steps t_idx[p]; each ``[P]`` int
        arrays or tensors -> two ``[P]`` float64 numpy arrays. States of the pair agents must
        be valid at those steps."""
        t, i, j = (
            torch.as_tensor(np.asarray(a), dtype=torch.long).reshape(-1)
            for a in (t_idx, i_idx, j_idx)
        )
        if not t.shape == i.shape == j.shape:
            raise ValueError("t_idx, i_idx and j_idx must have the same length")
        rasterizer = self._rasterizer(scene) if self.model.spec.uses_rasters else None
        lanes = self._lanes(scene) if self.config.model.lane_features else None
        out_i, out_j = [], []
        for lo in range(0, t.shape[0], self.chunk_pairs):
            part = slice(lo, lo + self.chunk_pairs)
            gi, gj = self._chunk(scene, rasterizer, lanes, t[part], i[part], j[part])
            out_i.append(gi)
            out_j.append(gj)
        if not out_i:
            return np.zeros(0), np.zeros(0)
        return torch.cat(out_i).numpy(), torch.cat(out_j).numpy()

    def _rasterizer(self, scene: Scene):
        """A rasterizer of ``scene`` that reuses the map bitmap of the last call on the same
        map (drawn :data:`MAP_MARGIN_M` wider than asked): a closed loop asks for γ every
        step of a scene that grows by one step on one map."""
        from racbf.data.raster import SceneRasterizer

        cached = self._map_cache[1] if self._map_cache and self._map_cache[0] is scene.map else None
        rasterizer = SceneRasterizer(scene, self.config.raster, "cpu", cached, MAP_MARGIN_M)
        self._map_cache = (scene.map, rasterizer.map_bitmap)
        return rasterizer

    def _lanes(self, scene: Scene) -> LaneIndex:
        """The :class:`LaneIndex` of the scene's map, built once per map (a closed loop asks
        for γ every step of scenes that share one map object)."""
        if self._lane_cache is None or self._lane_cache[0] is not scene.map:
            self._lane_cache = (scene.map, LaneIndex(scene.map))
        return self._lane_cache[1]

    def _chunk(self, scene, rasterizer, lanes, t, i, j) -> tuple[torch.Tensor, torch.Tensor]:
        feats_i, feats_j = pair_features(scene, i, j, t, self.config.model, lanes)
        if rasterizer is None:
            if isinstance(self.model, TorchGammaModel):
                return self.model.tensors(feats_i, feats_j)
            gamma_i, gamma_j = self.model(feats_i.numpy(), feats_j.numpy())
            return torch.from_numpy(gamma_i), torch.from_numpy(gamma_j)
        feats_i = feats_i.to(torch.float32).to(self.device)
        feats_j = feats_j.to(torch.float32).to(self.device)
        steps = int(t.max()) + 1
        keys, idx = torch.unique(torch.cat((i, j)) * steps + torch.cat((t, t)), return_inverse=True)
        rasters = rasterizer.render((keys // steps).numpy(), (keys % steps).numpy())
        rasters = (quantize_raster(rasters).to(torch.float32) / 255.0).to(self.device)
        idx = idx.to(self.device)
        n = t.shape[0]
        assert self.net is not None  # a raster model is a torch one (__init__)
        gamma_i, gamma_j = self.net(rasters, idx[:n], idx[n:], feats_i, feats_j)
        return gamma_i.double().cpu(), gamma_j.double().cpu()


def annotate(predictor: SceneGamma, scene: Scene, rows: np.ndarray) -> dict[str, np.ndarray]:
    """The :data:`CSV_COLUMNS` for pair rows ``[P, 3]`` (i, j, t) of ``scene``, each ``[P]``.

    ``t`` is the time of the step, s since the recording's first timestamp
    (``scene.timestamps[step]``: a window cut from a longer log does not start at 0), ``step``
    the step index within the scene, ``agent_i``/``agent_j`` the scene's agent ids,
    ``type_i``/``type_j`` their types (:data:`racbf.data.scene.AGENT_TYPES`: vehicle,
    pedestrian, cyclist, other); ``gamma_i``/``gamma_j`` the γ in force (bounded by the even
    share for a model with ``gamma_bound: even_share``); constraint_k = c_k − γ_k (eq. 8 with the learned γ),
    even_split_k = c_k, worst_case_k = eq. 6, ``speed_i``/``speed_j`` the agents' logged
    speeds v at the step (m/s).
    """
    rows = np.asarray(rows, dtype=np.int64).reshape(-1, 3)
    cfg = predictor.config
    samples = scene_samples(
        scene, 0, rows, cfg.model, cfg.barrier, cfg.loss.alpha, dtype=torch.float64
    )
    gamma_i, gamma_j = map(torch.from_numpy, predictor(scene, rows[:, 2], rows[:, 0], rows[:, 1]))
    if cfg.model.gamma_bound == "even_share":
        gamma_i = bounded_gamma(gamma_i, samples.share)
        gamma_j = bounded_gamma(gamma_j, samples.share)
    ids = np.asarray(scene.agent_ids, dtype=object)
    types = np.asarray(scene.agent_types, dtype=object)
    c_i, c_j = samples.c_i, samples.c_j
    return {
        "scene_id": np.full(len(rows), scene.scene_id, dtype=object),
        "t": np.asarray(scene.timestamps, dtype=np.float64)[rows[:, 2]],
        "step": rows[:, 2],
        "agent_i": ids[rows[:, 0]],
        "agent_j": ids[rows[:, 1]],
        "type_i": types[rows[:, 0]],
        "type_j": types[rows[:, 1]],
        "gamma_i": gamma_i.numpy(),
        "gamma_j": gamma_j.numpy(),
        "h": samples.h.numpy(),
        "constraint_i": (c_i - gamma_i).numpy(),
        "constraint_j": (c_j - gamma_j).numpy(),
        "even_split_i": c_i.numpy(),
        "even_split_j": c_j.numpy(),
        "worst_case_i": samples.worst_i.numpy(),
        "worst_case_j": samples.worst_j.numpy(),
        "speed_i": np.asarray(scene.states, dtype=np.float64)[rows[:, 0], rows[:, 2], 2],
        "speed_j": np.asarray(scene.states, dtype=np.float64)[rows[:, 1], rows[:, 2], 2],
    }


def write_csv(tables: Iterable[dict[str, np.ndarray]], path: str | Path) -> int:
    """Write annotation tables (from :func:`annotate`) to one CSV atomically; returns rows."""
    path = Path(path)
    count = 0
    with atomic.output_file(path) as tmp, tmp.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(CSV_COLUMNS)
        for table in tables:
            columns = [table[c] for c in CSV_COLUMNS]
            for values in zip(*columns, strict=True):
                writer.writerow([_cell(v) for v in values])
                count += 1
    return count


def _cell(value) -> str:
    if isinstance(value, float | np.floating):
        return repr(float(value))
    return str(value)
