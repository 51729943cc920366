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

from racbf.config import validate_finite
from racbf.data.scene import Scene, SceneMap
from racbf.errors import RacbfError

CHANNELS = ("drivable", "lane_lines", "crossings", "agent_i", "agent_j", "others")
MAP_CHANNELS = CHANNELS[:3]
_CHUNK_ELEMENTS = 2_000_000  # bound on the [boxes, P, P] box-test arrays
_SHIFT = 4  # sub-pixel precision of cv2 drawing (1/16 px)
_SAFE_PX = 2.0**24  # |pixel coordinate| below which the int32 cast with _SHIFT bits is safe
_CLIP_PX = 1e15  # beyond, shapely's clip_by_rect loses the geometry (products overflow)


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
        validate_finite(self)
        unknown = sorted(set(self.channels) - set(CHANNELS))
        if unknown:
            raise ValueError(f"unknown raster channels {unknown}; known: {list(CHANNELS)}")
        if not self.channels or len(set(self.channels)) != len(self.channels):
            raise ValueError(
                f"raster channels must be distinct and at least one, got {list(self.channels)}"
            )
        if self.size_px < 1 or self.resolution_m_per_px <= 0:
            raise ValueError("raster size_px must be ≥ 1 and resolution_m_per_px > 0")
        if self.map_supersample < 1 or self.max_map_px < 1 or self.lane_line_width_m < 0:
            raise ValueError("map_supersample and max_map_px must be ≥ 1, lane_line_width_m ≥ 0")
        if not all(0.0 <= f <= 1.0 for f in self.agent_offset):
            raise ValueError(f"agent_offset fractions must lie in [0, 1], got {self.agent_offset}")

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

    size = np.ceil((bounds[1] - bounds[0]) / resolution).astype(int) + 1
    layers = np.zeros((3, size[1], size[0]), dtype=np.uint8)
    width = max(1, round(line_m / resolution))

    def to_px(points: np.ndarray, closed: bool) -> list[np.ndarray]:
        px = (np.asarray(points, dtype=np.float64)[:, :2] - bounds[0]) / resolution - 0.5
        return [
            np.round(p * (1 << _SHIFT)).astype(np.int32)
            for p in _fit_int32(px, size, closed, width)
        ]

    areas = [q for p in scene_map.drivable_areas if len(p) >= 3 for q in to_px(p, True)]
    crossings = [q for p in scene_map.crossings if len(p) >= 3 for q in to_px(p, True)]
    lines = []
    for lane in scene_map.lanes:
        bounds_known = [b for b in (lane.left_boundary, lane.right_boundary) if b is not None]
        lines += [
            q for b in (bounds_known or [lane.centerline]) if len(b) >= 2 for q in to_px(b, False)
        ]
    # one polygon per call: a multi-polygon fillPoly uses the even-odd rule, so overlapping
    # drivable areas would cancel out
    on = (255,)  # a cv2 Scalar; on one-channel layers the same as a bare 255
    for polygon in areas:
        cv2.fillPoly(layers[0], [polygon], on, cv2.LINE_AA, _SHIFT)
    for polygon in crossings:
        cv2.fillPoly(layers[2], [polygon], on, cv2.LINE_AA, _SHIFT)
    if lines:
        cv2.polylines(layers[1], lines, False, on, width, cv2.LINE_AA, _SHIFT)
    return MapBitmap(
        layers.astype(np.float32) / 255.0, (float(bounds[0, 0]), float(bounds[0, 1])), resolution
    )


def _covers(bitmap: MapBitmap, bounds: np.ndarray, resolution: float) -> bool:
    """Whether ``bitmap`` is drawn at ``resolution`` over all of ``bounds [2, 2]``."""
    size = np.array(bitmap.image.shape[:0:-1], dtype=np.float64)  # (width, height) px
    low = np.asarray(bitmap.origin)
    high = low + (size - 1) * bitmap.resolution
    return bool(
        bitmap.resolution == resolution and (bounds[0] >= low).all() and (bounds[1] <= high).all()
    )


def _fit_int32(px: np.ndarray, size: np.ndarray, closed: bool, width: int) -> list[np.ndarray]:
    """Pixel coordinates ``px [P, 2]`` (float) as parts that survive cv2's int32 cast.

    cv2 draws int32 points with :data:`_SHIFT` fractional bits, so a vertex more than
    2³¹ / 2^shift ≈ 1.3e8 px away (1e12 m in a projected frame) would wrap around and land
    anywhere in the bitmap. A polygon or polyline reaching beyond :data:`_SAFE_PX` is clipped
    (shapely, exactly) to the bitmap plus a margin first; what lies inside is unchanged.
    Non-finite coordinates, and ones beyond :data:`_CLIP_PX` (where GEOS's clipping overflows),
    are refused.
    """
    if not np.isfinite(px).all():
        raise ValueError("map polygon or polyline has non-finite coordinates")
    reach = np.abs(px).max()
    if reach < _SAFE_PX:
        return [px]
    if reach > _CLIP_PX:
        raise ValueError(
            f"map coordinates lie {reach:.3g} px from the scene's agents, beyond "
            f"{_CLIP_PX:.0e} px: not a map in the scene's frame"
        )
    import shapely

    margin = 16.0 + width
    geometry = shapely.Polygon(px) if closed else shapely.LineString(px)
    clipped = shapely.clip_by_rect(geometry, -margin, -margin, size[0] + margin, size[1] + margin)
    parts = []
    for part in shapely.get_parts(clipped):
        if closed and isinstance(part, shapely.Polygon) and not part.is_empty:
            parts.append(np.asarray(part.exterior.coords)[:-1])
        elif not closed and isinstance(part, shapely.LineString) and not part.is_empty:
            parts.append(np.asarray(part.coords))
    return parts


class SceneRasterizer:
    """Renders :class:`RasterConfig` rasters of one scene; the map is drawn once, here.

    Args:
        scene: the scene (states give every agent's pose, extents its box).
        config: raster geometry and channels.
        device: torch device of the rendered tensors.
    """

    def __init__(
        self,
        scene: Scene,
        config: RasterConfig = RasterConfig(),
        device: str = "cpu",
        map_bitmap: MapBitmap | None = None,
        map_margin_m: float = 0.0,
    ):
        self.scene, self.config, self.device = scene, config, torch.device(device)
        self._states = torch.as_tensor(scene.states, dtype=torch.float64).to(device=self.device)
        self._half = (
            torch.as_tensor(scene.extents, dtype=torch.float64).to(device=self.device) / 2.0
        )
        self._valid = torch.as_tensor(scene.valid, dtype=torch.bool).to(device=self.device)
        # odd side of the pixel patch around a box's centre pixel that holds it at any heading
        diagonal = np.hypot(*np.asarray(scene.extents, dtype=np.float64).reshape(-1, 2).T)
        patch = 2 * np.ceil((diagonal / config.resolution_m_per_px + 1) / 2) + 1
        self._patch = torch.as_tensor(patch, dtype=torch.long).to(device=self.device)
        corner = np.abs(config.pixel_centres()).max(axis=(0, 1))
        self._reach = float(np.hypot(*corner)) + config.resolution_m_per_px
        self._map = self._draw_map(map_bitmap, map_margin_m)

    @property
    def map_bitmap(self) -> MapBitmap | None:
        """The world bitmap the rasters sample (None without a map): pass it to the next
        rasterizer of a scene on the same map (e.g. the next step of a closed loop)."""
        return self._map

    def _draw_map(self, cached: MapBitmap | None, margin_m: float) -> MapBitmap | None:
        """World bitmap of the map around every valid agent position (None without a map).

        ``cached`` is used as it is when it covers that area at the resolution this scene
        needs; otherwise the bitmap is drawn, ``margin_m`` wider on every side (a whole
        number of pixels, within ``max_map_px``) so that later, larger scenes on the same
        map can reuse it. The pixel grid stays anchored where the scene's own bounds put it.
        """
        if self.scene.map is None or not any(c in MAP_CHANNELS for c in self.config.channels):
            return None
        xy = self.scene.states[..., :2][self.scene.valid]
        if xy.shape[0] == 0:
            return None
        bounds = np.stack([xy.min(0) - self._reach, xy.max(0) + self._reach])
        res = self.config.resolution_m_per_px / self.config.map_supersample
        res = max(res, float((bounds[1] - bounds[0]).max()) / self.config.max_map_px)
        if cached is not None and _covers(cached, bounds, res):
            self._map_image = torch.as_tensor(cached.image, device=self.device)[None]
            return cached
        spare_px = (self.config.max_map_px - float((bounds[1] - bounds[0]).max()) / res) / 2
        pad = np.floor(min(margin_m / res, max(spare_px - 1.0, 0.0))) * res
        bounds = bounds + np.array([[-pad], [pad]])
        try:
            bitmap = draw_map(self.scene.map, bounds, res, self.config.lane_line_width_m)
        except ValueError as err:  # a map that cannot be drawn is bad input: name its scene
            raise RacbfError(f"scene {self.scene.scene_id!r}: {err}") from err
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
        i, t = (self._index(x) for x in (agent_idx, t_idx))
        j = None if other_idx is None else self._index(other_idx)
        size, channels = self.config.size_px, self.config.channels
        out = torch.zeros(i.shape[0], len(channels), size, size, device=self.device)
        if self._map is not None:
            wanted = [c for c in MAP_CHANNELS if c in channels]
            layers = self._sample_map(i, t)  # [N, 3, H, W]
            for name in wanted:
                out[:, channels.index(name)] = layers[:, MAP_CHANNELS.index(name)]
        self._draw_boxes(out, i, t, j)
        return out

    def _index(self, values) -> torch.Tensor:
        if isinstance(values, torch.Tensor):
            return values.to(device=self.device, dtype=torch.long).reshape(-1)
        return torch.as_tensor(np.asarray(values), dtype=torch.long, device=self.device).reshape(-1)

    def _sample_map(self, i: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """Bilinear samples of the world bitmap in each query's frame -> ``[N, 3, H, W]``.

        Output pixel -> agent frame -> world -> bitmap coordinates is one affine map per query
        (``affine_grid``); the queries are stacked along the grid's height so the one map
        tensor is sampled without per-query copies.
        """
        bitmap, n, size = self._map, i.shape[0], self.config.size_px
        assert bitmap is not None  # only called when the scene has a map bitmap
        res, (ox, oy) = self.config.resolution_m_per_px, self.config.agent_offset
        pose = self._states[i, t]  # [N, 4]
        c, s = torch.cos(pose[:, 3]), torch.sin(pose[:, 3])
        # agent frame (lx, ly) from normalised output coords (u, v) in [-1, 1]
        half = size * res / 2.0
        lx_u, lx_0 = half, size * res * (0.5 - ox)
        ly_v, ly_0 = -half, size * res * (oy - 0.5)
        scale = 2.0 / (
            torch.tensor(bitmap.image.shape[:0:-1], device=self.device) * bitmap.resolution
        )
        origin = torch.tensor(bitmap.origin, device=self.device, dtype=torch.float64)
        theta = torch.zeros(n, 2, 3, dtype=torch.float64, device=self.device)
        for row, (cos_part, sin_part) in enumerate(((c, -s), (s, c))):
            theta[:, row, 0] = scale[row] * cos_part * lx_u
            theta[:, row, 1] = scale[row] * sin_part * ly_v
            world = pose[:, row] + cos_part * lx_0 + sin_part * ly_0
            theta[:, row, 2] = scale[row] * (world - origin[row]) - 1.0
        grid = torch.nn.functional.affine_grid(
            theta.to(torch.float32), [n, 1, size, size], align_corners=False
        )
        out = torch.nn.functional.grid_sample(
            self._map_image,
            grid.reshape(1, n * size, size, 2),
            mode="bilinear",
            padding_mode="zeros",
            align_corners=False,
        )
        return out.reshape(3, n, size, size).transpose(0, 1)

    def _draw_boxes(
        self, out: torch.Tensor, i: torch.Tensor, t: torch.Tensor, j: torch.Tensor | None
    ) -> None:
        """Set the agent-i, agent-j and other-agent box pixels of ``out [N, C, H, W]``.

        Each visible box is tested only on a P×P pixel patch around its centre (P covers the
        box at any heading; boxes are grouped by P), then scattered into its channel.
        """
        channels = self.config.channels
        target = torch.tensor(
            [channels.index(c) if c in channels else -1 for c in ("others", "agent_i", "agent_j")],
            device=self.device,
        )
        q, a, col, row, heading = self._visible_boxes(i, t)
        role = torch.zeros_like(a)  # 0 others, 1 agent i, 2 agent j
        if j is not None:
            role[a == j[q]] = 2
        role[a == i[q]] = 1
        channel = target[role]
        keep = channel >= 0
        q, a, col, row, heading, channel = (x[keep] for x in (q, a, col, row, heading, channel))
        patch = self._patch[a]
        for size in torch.unique(patch).tolist():
            pick = patch == size
            self._scatter_boxes(
                out.view(-1),
                q[pick],
                a[pick],
                col[pick],
                row[pick],
                heading[pick],
                channel[pick],
                int(size),
            )

    def _scatter_boxes(self, flat, q, a, col, row, heading, channel, patch: int) -> None:
        """Set the pixels of each box's P×P patch whose centres lie in the box to 1."""
        n_channels, size = len(self.config.channels), self.config.size_px
        res = self.config.resolution_m_per_px
        offsets = torch.arange(patch, device=self.device) - patch // 2
        step = max(1, _CHUNK_ELEMENTS // patch**2)
        for lo in range(0, q.shape[0], step):
            part = slice(lo, lo + step)
            cols = torch.round(col[part]).long()[:, None] + offsets  # [M, P]
            rows = torch.round(row[part]).long()[:, None] + offsets
            dx = (cols - col[part, None]) * res  # pixel-centre offsets from the box centre, m
            dy = (row[part, None] - rows) * res
            dx = torch.where((cols >= 0) & (cols < size), dx, torch.inf)
            low, high = _box_spans(dy, heading[part], self._half[a[part]])  # [M, P rows]
            inside = (dx[:, None, :] >= low[..., None]) & (dx[:, None, :] <= high[..., None])
            m, r, c = torch.nonzero(
                inside & ((rows >= 0) & (rows < size))[..., None], as_tuple=True
            )
            plane = q[part][m] * n_channels + channel[part][m]
            flat[(plane * size + rows[m, r]) * size + cols[m, c]] = 1.0

    def _visible_boxes(self, i: torch.Tensor, t: torch.Tensor):
        """(query, agent) of every valid box that may touch the image, with the box centre in
        continuous pixel coordinates (col, row) and its heading relative to agent i."""
        ego = self._states[i, t]  # [N, 4]
        pose = self._states[:, t].transpose(0, 1)  # [N, A, 4]
        c, s = torch.cos(ego[:, 3, None]), torch.sin(ego[:, 3, None])
        gap = pose[..., :2] - ego[:, None, :2]
        n, res, (ox, oy) = (
            self.config.size_px,
            self.config.resolution_m_per_px,
            self.config.agent_offset,
        )
        col = (c * gap[..., 0] + s * gap[..., 1]) / res + n * ox - 0.5
        row = n * oy - (-s * gap[..., 0] + c * gap[..., 1]) / res - 0.5
        margin = self._patch[None, :] / 2 + 1
        visible = self._valid[:, t].T & (col > -margin) & (col < n + margin)
        visible &= (row > -margin) & (row < n + margin)
        visible[torch.arange(i.shape[0], device=self.device), i] = True
        q, a = torch.nonzero(visible, as_tuple=True)
        return q, a, col[q, a], row[q, a], (pose[q, a, 3] - ego[q, 3])


def _box_spans(
    dy: torch.Tensor, heading: torch.Tensor, half: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """For rows at offsets ``dy [M, R]`` (m) from box centres, the interval of x offsets
    [low, high] ``[M, R]`` inside boxes with ``heading [M]`` and half-extents ``half [M, 2]``.

    A point (x, y) is in the box when |x c + y s| ≤ l/2 and |−x s + y c| ≤ w/2 (c, s = cos, sin
    of the heading); each slab bounds x on the row y (or holds for every x when its
    coefficient vanishes), and the box is their intersection.
    """
    c, s = torch.cos(heading)[:, None], torch.sin(heading)[:, None]
    length, width = half[:, 0, None], half[:, 1, None]
    low1, high1 = _slab(c, -dy * s, length)
    low2, high2 = _slab(-s, -dy * c, width)
    return torch.maximum(low1, low2), torch.minimum(high1, high2)


def _slab(coef: torch.Tensor, shift: torch.Tensor, bound: torch.Tensor):
    """x interval where |coef·x − shift| ≤ bound (the whole line or nothing if coef ≈ 0)."""
    flat = coef.abs() < 1e-12
    safe = torch.where(flat, torch.ones_like(coef), coef)
    a, b = (shift - bound) / safe, (shift + bound) / safe
    low, high = torch.minimum(a, b), torch.maximum(a, b)
    holds = shift.abs() <= bound
    low = torch.where(flat, torch.where(holds, -torch.inf, torch.inf), low)
    high = torch.where(flat, torch.where(holds, torch.inf, -torch.inf), high)
    return low, high
