"""Semantic rasters around an agent, rotated to its heading (the paper's γ input, Sec. V-B).

Channels (in :data:`CHANNELS` order): drivable area, lane lines, pedestrian crossings, agent i,
agent j, all other valid agents. The image frame: agent i at the fixed fraction
``agent_offset`` of the image, heading along +x = image columns to the right, +y (agent's left)
= image rows upward (row 0 is the top), ``resolution_m_per_px`` metres per pixel.

Speed: the static map is drawn ONCE per scene into a world-frame bitmap at a finer resolution
(``cv2.fillPoly`` / ``cv2.polylines``); each query then samples it through its rotation and
offset with one batched ``torch.nn.functional.grid_sample``. Agent boxes are rasterised by a
vectorised point-in-rotated-box test of every pixel centre against the agents near agent i.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from racbf.data.scene import Scene, SceneMap

CHANNELS = ("drivable", "lane_lines", "crossings", "agent_i", "agent_j", "others")
MAP_CHANNELS = CHANNELS[:3]
_ROLE = {"others": 0, "agent_i": 1, "agent_j": 2}
_CHUNK_ELEMENTS = 2_000_000  # bound on the [queries, agents, H, W] box-test arrays


@dataclass(frozen=True)
class RasterConfig:
    """Raster geometry.

    The CPU default is 64×64 px at 1 m/px: a 64 m square with agent i 16 m from the rear edge,
    so the 30 m pair radius ahead and to the sides is inside the image. :meth:`paper` is the
    224×224 input of the paper's ResNet-18 at 0.5 m/px (112 m square).

    Attributes:
        size_px: image height = width, px.
        resolution_m_per_px: metres per pixel.
        channels: which of :data:`CHANNELS` to render, in this order.
        agent_offset: (column, row) fraction of the image where agent i's centre lies.
        map_supersample: the world map bitmap has ``map_supersample`` px per raster px.
        lane_line_width_m: drawn width of lane lines, m.
        max_map_px: largest side of the world bitmap (coarsened beyond).
    """

    size_px: int = 64
    resolution_m_per_px: float = 1.0
    channels: tuple[str, ...] = CHANNELS
    agent_offset: tuple[float, float] = (0.25, 0.5)
    map_supersample: int = 2
    lane_line_width_m: float = 0.3
    max_map_px: int = 8192

    @classmethod
    def paper(cls) -> RasterConfig:
        """The paper's 224×224 raster (ResNet-18 input) at 0.5 m/px."""
        return cls(size_px=224, resolution_m_per_px=0.5)

    def __post_init__(self) -> None:
        unknown = sorted(set(self.channels) - set(CHANNELS))
        if unknown:
            raise ValueError(f"unknown raster channels {unknown}; known: {list(CHANNELS)}")
        if self.size_px < 1 or self.resolution_m_per_px <= 0:
            raise ValueError("raster size_px must be ≥ 1 and resolution_m_per_px > 0")

    def pixel_centres(self) -> np.ndarray:
        """Pixel centres in agent i's frame, ``[H, W, 2]`` (x forward, y left), m."""
        n, res = self.size_px, self.resolution_m_per_px
        cols = (np.arange(n) + 0.5 - n * self.agent_offset[0]) * res
        rows = (n * self.agent_offset[1] - np.arange(n) - 0.5) * res
        x, y = np.meshgrid(cols, rows)
        return np.stack([x, y], axis=-1)


@dataclass(frozen=True)
class MapBitmap:
    """World-frame map layers: ``image [3, Hm, Wm]`` in [0, 1] (drivable, lanes, crossings);
    pixel (r, c) covers x ∈ origin_x + [c, c+1)·res, y ∈ origin_y + [r, r+1)·res."""

    image: np.ndarray
    origin: tuple[float, float]
    resolution: float


def draw_map(
    scene_map: SceneMap, bounds: np.ndarray, resolution: float, line_m: float
) -> MapBitmap:
    """Draw ``scene_map`` inside ``bounds [2, 2]`` ((x_min, y_min), (x_max, y_max))."""
    import cv2

    shift = 4  # sub-pixel precision of cv2 drawing (1/16 px)
    size = np.ceil((bounds[1] - bounds[0]) / resolution).astype(int) + 1
    layers = np.zeros((3, size[1], size[0]), dtype=np.uint8)

    def to_px(points: np.ndarray) -> np.ndarray:
        px = (np.asarray(points, dtype=np.float64)[:, :2] - bounds[0]) / resolution - 0.5
        return np.round(px * (1 << shift)).astype(np.int32)

    areas = [to_px(p) for p in scene_map.drivable_areas if len(p) >= 3]
    crossings = [to_px(p) for p in scene_map.crossings if len(p) >= 3]
    lines = []
    for lane in scene_map.lanes:
        bounds_known = [b for b in (lane.left_boundary, lane.right_boundary) if b is not None]
        lines += [to_px(b) for b in (bounds_known or [lane.centerline]) if len(b) >= 2]
    # one polygon per call: a multi-polygon fillPoly uses the even-odd rule, so overlapping
    # drivable areas would cancel out
    for polygon in areas:
        cv2.fillPoly(layers[0], [polygon], 255, cv2.LINE_AA, shift)
    for polygon in crossings:
        cv2.fillPoly(layers[2], [polygon], 255, cv2.LINE_AA, shift)
    if lines:
        width = max(1, round(line_m / resolution))
        cv2.polylines(layers[1], lines, False, 255, width, cv2.LINE_AA, shift)
    return MapBitmap(
        layers.astype(np.float32) / 255.0, (float(bounds[0, 0]), float(bounds[0, 1])), resolution
    )


class SceneRasterizer:
    """Renders :class:`RasterConfig` rasters of one scene; the map is drawn once, here.

    Args:
        scene: the scene (states give every agent's pose, extents its box).
        config: raster geometry and channels.
        device: torch device of the rendered tensors.
    """

    def __init__(self, scene: Scene, config: RasterConfig = RasterConfig(), device: str = "cpu"):
        self.scene, self.config, self.device = scene, config, torch.device(device)
        self._local = torch.as_tensor(config.pixel_centres(), dtype=torch.float64)
        self._states = torch.as_tensor(scene.states, dtype=torch.float64)
        self._half = torch.as_tensor(scene.extents, dtype=torch.float64) / 2.0
        self._valid = torch.as_tensor(scene.valid, dtype=torch.bool)
        corner = np.abs(config.pixel_centres()).max(axis=(0, 1))
        self._reach = float(np.hypot(*corner)) + config.resolution_m_per_px
        self._map = self._draw_map()

    def _draw_map(self) -> MapBitmap | None:
        """World bitmap of the map around every valid agent position (None without a map)."""
        if self.scene.map is None or not any(c in MAP_CHANNELS for c in self.config.channels):
            return None
        xy = self.scene.states[..., :2][self.scene.valid]
        if xy.shape[0] == 0:
            return None
        bounds = np.stack([xy.min(0) - self._reach, xy.max(0) + self._reach])
        res = self.config.resolution_m_per_px / self.config.map_supersample
        res = max(res, float((bounds[1] - bounds[0]).max()) / self.config.max_map_px)
        bitmap = draw_map(self.scene.map, bounds, res, self.config.lane_line_width_m)
        self._map_image = torch.as_tensor(bitmap.image, device=self.device)[None]
        return bitmap

    def render(
        self,
        agent_idx: np.ndarray | torch.Tensor,
        t_idx: np.ndarray | torch.Tensor,
        other_idx: np.ndarray | torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Rasters for queries (agent i, step t, agent j) -> ``[N, C, H, W]`` float32 in [0, 1].

        Args:
            agent_idx: ``[N]`` agent i of each query (the raster's centre and heading).
            t_idx: ``[N]`` time step.
            other_idx: ``[N]`` agent j, or None: then the agent-j channel is zero (one encoding
                per agent and step, shared by all its pairs) and j counts among the others.
        """
        i = torch.as_tensor(np.asarray(agent_idx), dtype=torch.long).reshape(-1)
        t = torch.as_tensor(np.asarray(t_idx), dtype=torch.long).reshape(-1)
        j = None if other_idx is None else torch.as_tensor(np.asarray(other_idx), dtype=torch.long)
        world = self._world_points(i, t)  # [N, H, W, 2]
        layers = {}
        if self._map is not None:
            layers.update(zip(MAP_CHANNELS, self._sample_map(world).unbind(1), strict=True))
        layers.update(self._agent_layers(i, t, j))
        zeros = torch.zeros(world.shape[:3], dtype=torch.float32)
        out = torch.stack([layers.get(c, zeros) for c in self.config.channels], dim=1)
        return out.to(self.device)

    def _world_points(self, i: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """World coordinates of every pixel centre of each query, ``[N, H, W, 2]``."""
        pose = self._states[i, t]  # [N, 4]
        c, s = torch.cos(pose[:, 3]), torch.sin(pose[:, 3])
        rot = torch.stack([torch.stack([c, -s], -1), torch.stack([s, c], -1)], -2)  # [N, 2, 2]
        return torch.einsum("nab,hwb->nhwa", rot, self._local) + pose[:, None, None, :2]

    def _sample_map(self, world: torch.Tensor) -> torch.Tensor:
        """Bilinear samples of the world bitmap at ``world [N, H, W, 2]`` -> ``[N, 3, H, W]``."""
        bitmap = self._map
        n, h, w, _ = world.shape
        size = torch.tensor(bitmap.image.shape[:0:-1], dtype=torch.float64)  # (Wm, Hm)
        origin = torch.tensor(bitmap.origin, dtype=torch.float64)
        grid = 2.0 * (world - origin) / (size * bitmap.resolution) - 1.0
        grid = grid.reshape(1, n * h, w, 2).to(torch.float32).to(self.device)
        # the queries are stacked along the grid's height: one input map, no per-query copies
        out = torch.nn.functional.grid_sample(
            self._map_image, grid, mode="bilinear", padding_mode="zeros", align_corners=False
        )
        return out.reshape(3, n, h, w).transpose(0, 1).cpu()

    def _agent_layers(
        self, i: torch.Tensor, t: torch.Tensor, j: torch.Tensor | None
    ) -> dict[str, torch.Tensor]:
        """Box masks of agent i, agent j and the other valid agents, each ``[N, H, W]``."""
        wanted = [c for c in ("agent_i", "agent_j", "others") if c in self.config.channels]
        if not wanted:
            return {}
        rows = torch.arange(i.shape[0])
        pose = self._states[:, t].transpose(0, 1)  # [N, A, 4]
        ego = self._states[i, t]  # [N, 4]
        c, s = torch.cos(ego[:, 3, None]), torch.sin(ego[:, 3, None])
        gap = pose[..., :2] - ego[:, None, :2]
        # candidate centres and headings in agent i's frame
        rel = torch.stack(
            [c * gap[..., 0] + s * gap[..., 1], -s * gap[..., 0] + c * gap[..., 1]], -1
        )
        heading = pose[..., 3] - ego[:, None, 3]
        reach = self._reach + self._half.norm(dim=-1)  # [A]
        near = self._valid[:, t].T & ((rel**2).sum(-1) <= reach**2)
        near[rows, i] = True
        role = torch.zeros(near.shape, dtype=torch.long)  # 0 others, 1 agent i, 2 agent j
        if j is not None:
            role[rows, j] = 2
        role[rows, i] = 1
        # pad the near agents of each query to K candidates
        k = int(near.sum(1).max())
        order = torch.argsort((~near).to(torch.int8), dim=1, stable=True)[:, :k]
        pick = torch.gather(near, 1, order)
        boxes = [torch.gather(x, 1, order) for x in (rel[..., 0], rel[..., 1], heading)]
        half = self._half[order]  # [N, K, 2]
        role = torch.gather(role, 1, order)
        out = {ch: [] for ch in wanted}
        chunk = max(1, _CHUNK_ELEMENTS // (k * self._local.shape[0] * self._local.shape[1]))
        for lo in range(0, i.shape[0], chunk):
            part = slice(lo, lo + chunk)
            inside = _inside_boxes(self._local, *(b[part] for b in boxes), half[part])
            inside &= pick[part, :, None, None]
            for ch in wanted:
                mine = role[part, :, None, None] == _ROLE[ch]
                out[ch].append((inside & mine).any(1).to(torch.float32))
        return {ch: torch.cat(v) for ch, v in out.items()}


def _inside_boxes(
    pixels: torch.Tensor,
    x: torch.Tensor,
    y: torch.Tensor,
    heading: torch.Tensor,
    half: torch.Tensor,
) -> torch.Tensor:
    """Point-in-rotated-box test: pixel centres ``[H, W, 2]`` against boxes centred at
    ``x, y [N, K]`` with ``heading [N, K]`` and half-extents ``half [N, K, 2]`` -> ``[N, K, H, W]``."""
    c, s = (f(heading)[..., None, None].to(torch.float32) for f in (torch.cos, torch.sin))
    px, py = pixels[..., 0].to(torch.float32), pixels[..., 1].to(torch.float32)
    dx = px - x[..., None, None].to(torch.float32)
    dy = py - y[..., None, None].to(torch.float32)
    along = (dx * c + dy * s).abs() <= half[..., 0, None, None].to(torch.float32)
    across = (-dx * s + dy * c).abs() <= half[..., 1, None, None].to(torch.float32)
    return along & across
