"""The nuScenes map expansion (``<dataroot>/maps/expansion/<location>.json``, version >= 1.3).

Reads, with :mod:`json` and shapely, what :mod:`racbf.data.sources.nuscenes` takes from a map:
polygons from the ``node`` (x, y in m) and ``polygon`` (``exterior_node_tokens``, ``holes``)
tables; the records of the polygon layers ``drivable_area`` (several ``polygon_tokens``),
``ped_crossing``, ``lane`` and ``lane_connector`` (one ``polygon_token``) whose polygons
intersect a box, as the devkit's ``get_records_in_patch(..., mode="intersect")``; and lane
centrelines from ``arcline_path_3`` (:mod:`racbf.data.sources.nuscenes_arcline`). The file is
at most :data:`MAX_MAP_BYTES`; every error names it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import shapely

from racbf.data.sources.nuscenes_arcline import (
    MAX_LANE_LENGTH_M,
    check_arcline,
    discretize_lane,
    lane_length,
)
from racbf.data.sources.nuscenes_db import read_json
from racbf.errors import RacbfError

MAX_MAP_BYTES = 2 << 30  # well above the published expansions
LAYERS = ("drivable_area", "ped_crossing", "lane", "lane_connector")
TABLES = ("node", "polygon", *LAYERS)


class NuScenesMapExpansion:
    """One location's map expansion: records by token, polygons and lane centrelines."""

    def __init__(self, file: Path):
        self.file = file
        data = read_json(file, MAX_MAP_BYTES, "nuScenes map expansion")
        if not isinstance(data, dict):
            raise RacbfError(f"{file}: not a nuScenes map expansion (not a JSON object)")
        version = data.get("version", "1.0")
        if not isinstance(version, str) or _version(version) < (1, 3):
            raise RacbfError(f"{file}: map expansion version {version!r}; 1.3 or later needed")
        self.records: dict[str, dict[str, dict]] = {}
        for name in TABLES:
            table = data.get(name)
            if not isinstance(table, list) or not all(
                isinstance(r, dict) and isinstance(r.get("token"), str) for r in table
            ):
                raise RacbfError(f"{file}: layer {name!r} is not a list of records with a 'token'")
            self.records[name] = {r["token"]: r for r in table}
        self.arclines = data.get("arcline_path_3", {})
        if not isinstance(self.arclines, dict):
            raise RacbfError(f"{file}: 'arcline_path_3' is not an object of lane token -> paths")
        self._geometry: dict[str, np.ndarray] = {}

    def get(self, layer: str, token: str) -> dict:
        """The record of ``layer`` with ``token``."""
        try:
            return self.records[layer][token]
        except KeyError:
            raise RacbfError(f"{self.file}: no {layer} record {token!r}") from None

    def polygon(self, token: str) -> shapely.Polygon:
        """The polygon record ``token`` (exterior and holes from its nodes)."""
        record = self.get("polygon", token)
        try:
            exterior = self._nodes(record["exterior_node_tokens"])
            holes = [self._nodes(h["node_tokens"]) for h in record["holes"]]
            return shapely.Polygon(exterior, [h for h in holes if len(h)])
        except (KeyError, TypeError, ValueError, shapely.errors.ShapelyError) as err:
            raise RacbfError(
                f"{self.file}: polygon {token!r}: not a polygon of nodes ({type(err).__name__}: "
                f"{err})"
            ) from err

    def ring(self, token: str) -> np.ndarray:
        """Exterior ring ``[P + 1, 2]`` of polygon ``token`` (closed: the first node repeated)."""
        return np.asarray(self.polygon(token).exterior.coords)[:, :2]

    def polygon_tokens(self, layer: str, token: str) -> list[str]:
        """The polygons of one record of ``layer`` (drivable areas have several)."""
        record = self.get(layer, token)
        tokens = (
            record.get("polygon_tokens")
            if layer == "drivable_area"
            else [record.get("polygon_token")]
        )
        if not isinstance(tokens, list) or not all(isinstance(t, str) for t in tokens):
            raise RacbfError(f"{self.file}: {layer} {token!r}: no polygon token(s)")
        return tokens

    def records_in_patch(self, box: tuple[float, float, float, float]) -> dict[str, list[str]]:
        """Tokens per layer of :data:`LAYERS` (table order) whose polygons intersect the box
        (x_min, y_min, x_max, y_max), m."""
        patch = shapely.box(*box)
        found = {}
        for layer in LAYERS:
            tokens = list(self.records[layer])
            if layer not in self._geometry:
                shapes = np.empty(len(tokens), dtype=object)
                for k, t in enumerate(tokens):
                    parts = [self.polygon(p) for p in self.polygon_tokens(layer, t)]
                    shapes[k] = shapely.MultiPolygon(parts)
                shapely.prepare(shapes)
                self._geometry[layer] = shapes
            try:
                hits = shapely.intersects(self._geometry[layer], patch)
            except shapely.errors.ShapelyError as err:
                raise RacbfError(f"{self.file}: {layer}: unusable polygons ({err})") from err
            found[layer] = [t for t, hit in zip(tokens, hits, strict=True) if hit]
        return found

    def lane_centrelines(self, tokens: list[str], resolution: float) -> dict[str, np.ndarray]:
        """Poses ``[P, 3]`` (x, y, yaw) along each lane / lane connector ``tokens`` from its
        ``arcline_path_3`` paths, ``resolution`` m apart at most (``[0, 3]`` without paths)."""
        out = {}
        for token in tokens:
            lane = self.arclines.get(token, [])
            if not isinstance(lane, list):
                raise RacbfError(f"{self.file}: arcline_path_3 {token!r}: not a list of paths")
            for k, path in enumerate(lane, start=1):
                problem = check_arcline(path)
                if problem:
                    raise RacbfError(f"{self.file}: arcline_path_3 {token!r}, path {k}: {problem}")
            if lane_length(lane) > MAX_LANE_LENGTH_M:
                raise RacbfError(
                    f"{self.file}: arcline_path_3 {token!r}: {lane_length(lane):.0f} m long, "
                    f"more than {MAX_LANE_LENGTH_M:.0f} m"
                )
            out[token] = discretize_lane(lane, resolution)
        return out

    def _nodes(self, tokens: list[str]) -> np.ndarray:
        """(x, y) ``[N, 2]`` of node tokens; finite numbers."""
        xy = np.array(
            [[self.records["node"][t]["x"], self.records["node"][t]["y"]] for t in tokens]
        )
        if xy.size and (xy.dtype.kind not in "fi" or not np.isfinite(xy).all()):
            raise ValueError("node coordinates are not finite numbers")
        return xy.reshape(-1, 2)


def _version(text: str) -> tuple[int, ...]:
    """``"1.3"`` -> (1, 3); unreadable parts count as 0."""
    return tuple(int(p) if p.isdigit() else 0 for p in text.split("."))
