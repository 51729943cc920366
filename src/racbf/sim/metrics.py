"""Closed-loop metrics (paper Table 1), per rollout and over a set of rollouts, and the metric
registry :data:`TABLE1` (one definition per row: key, title, unit, the paper's values) that the
evaluator, the CSV/Markdown/JSON writers and the report all read.

Keys (exactly): ``collision_rate`` (share of scenarios where the ego's box overlapped another
box, over the scenarios that do not start in collision), ``starts_in_collision`` (the number of
scenarios whose ego box overlaps another box at t = 0: a logged ego placed over another car's
box collides at once under every method, so these windows are counted apart and left out of
every collision rate), ``off_road_fraction`` (share of ego steps whose box is not inside the drivable area),
``distance_covered`` (mean ego path length per scenario, m), ``mean_slack`` (the filter's
reported slack per step) and ``mean_intervention`` (‖u − u_des‖ per step). Box overlap is the
exact oriented-box test of :func:`racbf.geometry.box_signed_distance` (negative signed
distance); the drivable area is the shapely union of the map's drivable polygons.

Collisions judged by culpability (the registry's ``judged`` rows): each scenario's first ego
collision gets a verdict of who was at fault, ``"ego"``, ``"other"`` or ``"unclear"``, once by
the RA-CBF culpability rule and once by RSS (:mod:`racbf.pipelines.evaluate` judges them, the
forensics layer being above this one); :func:`fault_rates` turns the verdicts into the
fractions of scenarios ``ego_at_fault_collision_rate``, ``other_at_fault_collision_rate``,
``unclear_collision_rate`` (and the same with the prefix ``rss_``), which sum to
``collision_rate`` because every collided scenario has exactly one verdict; scenarios that start
in collision are left out of these too.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import shapely

from racbf.data.drivable import drivable_region
from racbf.data.scene import SceneMap
from racbf.geometry import box_corners_np

if TYPE_CHECKING:
    from racbf.sim.rollout import RolloutResult


@dataclass(frozen=True)
class Metric:
    """One row of Table 1.

    Attributes:
        key: the key in ``closed_loop.json``, ``scenarios.csv`` and :func:`rollout_metrics`.
        title: the row's title in the tables and the report.
        unit: ``"fraction"`` (shown as %), ``"m"``, ``"count"`` (a number of scenarios) or
            ``""``.
        paper: the paper's Table 1 value per method (120 nuScenes scenes, BITS traffic; the
            paper has no unfiltered column), empty where the paper has no such row.
        closed_loop: measured from rollouts (False: from the trained model's validation).
        judged: from the forensic verdicts on the rollouts' collisions (:func:`fault_rates`),
            not from :func:`rollout_metrics`.
    """

    key: str
    title: str
    unit: str
    paper: Mapping[str, float] = field(default_factory=dict)
    closed_loop: bool = True
    judged: bool = False


TABLE1: tuple[Metric, ...] = (
    Metric(
        "validation_constraint_violation",
        "Validation constraint violation",
        "fraction",
        {"worst_case": 0.4399, "even_split": 0.0813, "learned": 0.0951},
        closed_loop=False,
    ),
    Metric(
        "collision_rate",
        "Closed-loop safety violation (collision rate)",
        "fraction",
        {"worst_case": 0.00833, "even_split": 0.0250, "learned": 0.00833},
    ),
    Metric(
        "starts_in_collision",
        "Scenarios starting in collision (out of the collision rates)",
        "count",
    ),
    Metric(
        "ego_at_fault_collision_rate", "Collisions, ego at fault (RA-CBF)", "fraction", judged=True
    ),
    Metric(
        "other_at_fault_collision_rate",
        "Collisions, other at fault (RA-CBF)",
        "fraction",
        judged=True,
    ),
    Metric("unclear_collision_rate", "Collisions, fault unclear (RA-CBF)", "fraction", judged=True),
    Metric(
        "rss_ego_at_fault_collision_rate", "Collisions, ego at fault (RSS)", "fraction", judged=True
    ),
    Metric(
        "rss_other_at_fault_collision_rate",
        "Collisions, other at fault (RSS)",
        "fraction",
        judged=True,
    ),
    Metric(
        "rss_unclear_collision_rate", "Collisions, fault unclear (RSS)", "fraction", judged=True
    ),
    Metric(
        "off_road_fraction",
        "Time spent off road",
        "fraction",
        {"worst_case": 0.0148, "even_split": 0.0059, "learned": 0.0054},
    ),
    Metric(
        "distance_covered",
        "Distance covered (m per scenario)",
        "m",
        {"worst_case": 290.21, "even_split": 309.21, "learned": 307.84},
    ),
    Metric("mean_slack", "Mean slack", ""),
    Metric("mean_intervention", "Mean intervention ‖u − u_des‖", ""),
)
METRICS: dict[str, Metric] = {m.key: m for m in TABLE1}
METRIC_KEYS = tuple(m.key for m in TABLE1 if m.closed_loop and not m.judged)
"""The keys of :func:`rollout_metrics` and :func:`aggregate_metrics`."""
FAULTS = ("ego", "other", "unclear")
"""Verdicts on a collision: the ego at fault, the other agent at fault, or unclear."""
FAULT_KEYS: dict[str, dict[str, str]] = {
    "ra_cbf": {
        "ego": "ego_at_fault_collision_rate",
        "other": "other_at_fault_collision_rate",
        "unclear": "unclear_collision_rate",
    },
    "rss": {
        "ego": "rss_ego_at_fault_collision_rate",
        "other": "rss_other_at_fault_collision_rate",
        "unclear": "rss_unclear_collision_rate",
    },
}
"""Per judge (``"ra_cbf"``, ``"rss"``), the ``closed_loop.json`` key of each verdict's rate."""
JUDGED_KEYS = tuple(k for judge in FAULT_KEYS.values() for k in judge.values())
AREA_TOLERANCE_M = 0.02  # a box touching the region's edge within rounding is on it, m


_AREAS: dict[int, tuple[SceneMap, shapely.Geometry | None]] = {}  # id(map) -> (map, area)
_AREAS_KEPT = 16


def drivable_area(scene_map: SceneMap | None) -> shapely.Geometry | None:
    """The map's drivable region (:func:`racbf.data.drivable.drivable_region`, cracks between
    polygons closed) grown by :data:`AREA_TOLERANCE_M` and prepared for fast queries; None
    without any drivable polygon. Kept for the last few map objects (rollouts of one scene
    under several methods share its map)."""
    if scene_map is None:
        return None
    kept = _AREAS.get(id(scene_map))
    if kept is not None and kept[0] is scene_map:
        return kept[1]
    area = drivable_region(scene_map)
    if area is not None:
        area = area.buffer(AREA_TOLERANCE_M)
        shapely.prepare(area)
    if len(_AREAS) >= _AREAS_KEPT:
        del _AREAS[next(iter(_AREAS))]
    _AREAS[id(scene_map)] = (scene_map, area)
    return area


def off_road_flags(states: np.ndarray, extent: np.ndarray, area: shapely.Geometry) -> np.ndarray:
    """``[T]`` True where the box at ``states [T, 4]`` is not inside ``area``."""
    boxes = shapely.polygons(box_corners_np(states, extent))
    return ~shapely.covers(area, boxes)


def path_length(positions: np.ndarray) -> float:
    """Length of the polyline ``positions [T, 2]``, m."""
    return float(np.linalg.norm(np.diff(positions, axis=0), axis=1).sum())


def rollout_metrics(result: RolloutResult) -> dict[str, float]:
    """The metric keys for one rollout (collision_rate is 0 or 1, NaN where the rollout starts
    in collision; starts_in_collision 0 or 1; off-road NaN without map)."""
    steps = len(result.slack)
    starts = result.starts_in_collision
    return {
        "collision_rate": float("nan") if starts else float(result.collided),
        "starts_in_collision": float(starts),
        "off_road_fraction": float(result.off_road.mean()) if result.has_map else float("nan"),
        "distance_covered": path_length(result.ego_states[:, :2]),
        "mean_slack": float(result.slack.mean()) if steps else 0.0,
        "mean_intervention": float(result.intervention.mean()) if steps else 0.0,
    }


def aggregate_metrics(results: Sequence[RolloutResult]) -> dict[str, float]:
    """The metric keys over rollouts: scenario means (the collision rate over the rollouts that
    do not start in collision, NaN without any; starts_in_collision a count); off-road and
    per-step means pooled over all steps (of the rollouts with a map, for off-road)."""
    if not results:
        raise ValueError("no rollouts to aggregate")
    counted = [r.collided for r in results if not r.starts_in_collision]
    mapped = [r.off_road for r in results if r.has_map]
    slack = np.concatenate([r.slack for r in results])
    intervention = np.concatenate([r.intervention for r in results])
    return {
        "collision_rate": float(np.mean(counted)) if counted else float("nan"),
        "starts_in_collision": len(results) - len(counted),
        "off_road_fraction": float(np.concatenate(mapped).mean()) if mapped else float("nan"),
        "distance_covered": float(np.mean([path_length(r.ego_states[:, :2]) for r in results])),
        "mean_slack": float(slack.mean()) if len(slack) else 0.0,
        "mean_intervention": float(intervention.mean()) if len(intervention) else 0.0,
    }


def fault_rates(
    faults: Sequence[str | None], judge: str, starts_in_collision: Sequence[bool] | None = None
) -> dict[str, float]:
    """The fractions of scenarios whose first ego collision ``judge`` (a key of
    :data:`FAULT_KEYS`) put on the ego, the other agent or neither.

    Args:
        faults: per scenario, the verdict (one of :data:`FAULTS`) on its first ego collision,
            None where the ego did not collide.
        starts_in_collision: per scenario, True where it starts in collision: left out of the
            fractions (their denominator too; all NaN when every scenario is left out).
    """
    if not faults:
        raise ValueError("no scenarios to aggregate")
    bad = sorted({str(f) for f in faults if f is not None and f not in FAULTS})
    if bad:
        raise ValueError(f"unknown verdicts {bad}; expected one of {FAULTS} or None")
    if starts_in_collision is not None:
        if len(starts_in_collision) != len(faults):
            raise ValueError("starts_in_collision needs one flag per scenario")
        faults = [f for f, s in zip(faults, starts_in_collision, strict=True) if not s]
    return {
        key: sum(f == fault for f in faults) / len(faults) if faults else float("nan")
        for fault, key in FAULT_KEYS[judge].items()
    }
