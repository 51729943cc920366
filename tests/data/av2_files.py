"""Synthetic Argoverse 2 files in the exact AV2 formats, with known city-frame truth.

Sensor log: the ego (rear-axle pose, pitched by 0.02 rad) drives a circle arc at v = 6 m/s,
ω = 0.2 rad/s; poses at 100 Hz, sweeps at 10 Hz with ±0.3 ms jitter. Cuboids are written in
the ego frame of their sweep, computed from city truth: ``parked`` at (30, 12) yaw 0.5,
``mover`` along y = 20 at 4 m/s, a pedestrian and a bollard. Scenario-mining log: the same,
in ``annotations_with_ego.feather`` with the ego as an ``EGO_VEHICLE`` track at the ego-frame
origin and the rows shuffled. Scenario: tracks ``AV``, ``101`` (vehicle, 5 m/s), ``102``
(pedestrian) and ``103`` (static) over 110 steps.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.spatial.transform import Rotation

EGO_V, EGO_W, EGO_PITCH = 6.0, 0.2, 0.02
SWEEPS = 60
T0 = 315_970_000_000_000_000


def ego_pose(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rear-axle rotation ``[n, 3, 3]`` and translation ``[n, 3]`` of the ego at times t."""
    yaw = EGO_W * t
    x = EGO_V / EGO_W * np.sin(yaw)
    y = EGO_V / EGO_W * (1 - np.cos(yaw))
    rot = Rotation.from_euler("zyx", np.stack([yaw, np.full_like(t, EGO_PITCH), 0 * t], -1))
    return rot.as_matrix(), np.stack([x, y, np.full_like(t, 0.3)], -1)


def city_truth(name: str, t: float) -> tuple[float, float, float]:
    return {
        "parked": (30.0, 12.0, 0.5),
        "mover": (20.0 + 4.0 * t, 20.0, 0.0),
        "ped": (15.0, -3.0 + 1.2 * t, math.pi / 2),
        "bollard": (25.0, 8.0, 0.0),
    }[name]


SIZES = {"parked": (4.6, 1.9), "mover": (4.4, 1.8), "ped": (0.6, 0.6), "bollard": (0.3, 0.3)}
CATEGORIES = {
    "parked": "REGULAR_VEHICLE",
    "mover": "REGULAR_VEHICLE",
    "ped": "PEDESTRIAN",
    "bollard": "BOLLARD",
}


def quat_wxyz(rot: np.ndarray) -> np.ndarray:
    return Rotation.from_matrix(rot).as_quat()[..., [3, 0, 1, 2]]


def write_sensor_log(log_dir: Path) -> Path:
    """Write annotations.feather, city_SE3_egovehicle.feather and map/ under ``log_dir``."""
    rng = np.random.default_rng(3)
    (log_dir / "map").mkdir(parents=True, exist_ok=True)
    pose_ns = (
        T0
        + np.arange(0, SWEEPS * 10 + 1) * 10_000_000
        + rng.integers(-300_000, 300_000, SWEEPS * 10 + 1)
    )
    rot, trans = ego_pose((pose_ns - T0) / 1e9)
    q = quat_wxyz(rot)
    pd.DataFrame(
        {
            "timestamp_ns": pose_ns,
            "qw": q[:, 0],
            "qx": q[:, 1],
            "qy": q[:, 2],
            "qz": q[:, 3],
            "tx_m": trans[:, 0],
            "ty_m": trans[:, 1],
            "tz_m": trans[:, 2],
        }
    ).to_feather(log_dir / "city_SE3_egovehicle.feather")
    rows = []
    for k in range(SWEEPS):
        p = k * 10  # every 10th pose is a sweep
        t = (pose_ns[p] - T0) / 1e9
        for name in SIZES:
            x, y, yaw = city_truth(name, t)
            centre = rot[p].T @ (np.array([x, y, 0.8]) - trans[p])
            obj = quat_wxyz(rot[p].T @ Rotation.from_euler("z", yaw).as_matrix())
            rows.append(
                {
                    "timestamp_ns": pose_ns[p],
                    "track_uuid": f"uuid-{name}",
                    "category": CATEGORIES[name],
                    "length_m": SIZES[name][0],
                    "width_m": SIZES[name][1],
                    "height_m": 1.5,
                    "qw": obj[0],
                    "qx": obj[1],
                    "qy": obj[2],
                    "qz": obj[3],
                    "tx_m": centre[0],
                    "ty_m": centre[1],
                    "tz_m": centre[2],
                    "num_interior_pts": 20,
                }
            )
    pd.DataFrame(rows).to_feather(log_dir / "annotations.feather")
    write_map(log_dir / "map" / f"log_map_archive_{log_dir.name}____PIT_city_1.json")
    return log_dir


MINING_EGO_BOX = (4.877, 2.0, 1.473)  # m, the box of the real scenario-mining files
MINING_EGO_UUID = "uuid-ego-vehicle"


def write_mining_log(log_dir: Path, seed: int = 5) -> Path:
    """The sensor log of :func:`write_sensor_log` in the scenario-mining layout."""
    write_sensor_log(log_dir)
    sensor = log_dir / "annotations.feather"
    ann = pd.read_feather(sensor)
    sensor.unlink()
    stamps = np.unique(ann["timestamp_ns"])
    ego = pd.DataFrame(
        {
            "timestamp_ns": stamps,
            "track_uuid": MINING_EGO_UUID,
            "category": "EGO_VEHICLE",
            "length_m": MINING_EGO_BOX[0],
            "width_m": MINING_EGO_BOX[1],
            "height_m": MINING_EGO_BOX[2],
            **dict.fromkeys(("qx", "qy", "qz", "tx_m", "ty_m", "tz_m"), 0.0),
            "qw": 1.0,
            "num_interior_pts": 1,
        }
    )[list(ann.columns)]
    rows = pd.concat([ann, ego], ignore_index=True)
    order = np.random.default_rng(seed).permutation(len(rows))
    rows.iloc[order].reset_index(drop=True).to_feather(log_dir / "annotations_with_ego.feather")
    return log_dir


def write_map(file: Path) -> None:
    """An AV2 vector map: one drivable square, one lane segment, one crossing."""

    def pts(xy):
        return [{"x": x, "y": y, "z": 0.0} for x, y in xy]

    data = {
        "drivable_areas": {
            "1": {"id": 1, "area_boundary": pts([(-50, -50), (90, -50), (90, 60), (-50, 60)])}
        },
        "lane_segments": {
            "2": {
                "id": 2,
                "is_intersection": False,
                "lane_type": "VEHICLE",
                "left_lane_boundary": pts([(0, 22), (80, 22)]),
                "right_lane_boundary": pts([(0, 18), (80, 18)]),
                "left_lane_mark_type": "SOLID_WHITE",
                "right_lane_mark_type": "DASHED_WHITE",
                "successors": [],
                "predecessors": [],
                "right_neighbor_id": None,
                "left_neighbor_id": None,
            }
        },
        "pedestrian_crossings": {
            "3": {"id": 3, "edge1": pts([(40, 10), (40, 30)]), "edge2": pts([(44, 10), (44, 30)])}
        },
    }
    file.write_text(json.dumps(data))


def write_scenario(folder: Path, scenario_id: str = "scen-1") -> Path:
    """Write scenario_<id>.parquet and log_map_archive_<id>.json; returns the parquet path."""
    folder.mkdir(parents=True, exist_ok=True)
    rows = []
    tracks = {
        "AV": ("vehicle", 0.0, 3.0),
        "101": ("vehicle", 5.0, 0.0),
        "102": ("pedestrian", 1.0, -6.0),
        "103": ("static", 0.0, 9.0),
    }
    for track, (kind, speed, y) in tracks.items():
        for k in range(110):
            rows.append(
                {
                    "observed": k < 50,
                    "track_id": track,
                    "object_type": kind,
                    "object_category": 2,
                    "timestep": k,
                    "position_x": speed * k * 0.1,
                    "position_y": y,
                    "heading": 0.0,
                    "velocity_x": speed,
                    "velocity_y": 0.0,
                    "scenario_id": scenario_id,
                    "start_timestamp": float(T0),
                    "end_timestamp": float(T0 + 109 * 100_000_000),
                    "num_timestamps": 110,
                    "focal_track_id": "101",
                    "city": "pittsburgh",
                    "map_id": 1,
                    "slice_id": "s",
                }
            )
    path = folder / f"scenario_{scenario_id}.parquet"
    pd.DataFrame(rows).to_parquet(path)
    write_map(folder / f"log_map_archive_{scenario_id}.json")
    return path
