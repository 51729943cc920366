"""A tiny nuScenes database in the published table format, with known trajectories.

Sizes are nuScenes (width, length, height). Scene ``scene-0001`` (Boston Seaport, 20 keyframes
at 2 Hz with ±4 ms jitter, LIDAR_TOP sweeps at 20 Hz) holds: the ego (rear-axle pose, v = 8 m/s, ω = 0.1 rad/s), ``car-acc`` (straight, heading
1.0 rad, v = 5 + 1·t m/s), ``car-parked`` (annotation jitter 5 cm, 1° yaw jitter), ``ped``
(1.4 m/s), ``car-gap`` (misses keyframes 8 and 9) and a traffic cone. Scene ``scene-0002``
(Singapore) has only an ego. With ``with_map`` the Boston map expansion has a drivable square,
one crossing, one straight lane along y = 1600, the lane connector ``lc-turn`` (an ``LSR``
arcline path: :func:`turn_point` gives its closed form) and ``lane-far``, a lane 1 km away
from every agent.
"""

from __future__ import annotations

import json
import math
from itertools import pairwise
from pathlib import Path

import numpy as np
from PIL import Image

VERSION = "v1.0-mini"
KEYFRAMES = 20
EGO = {"x0": 600.0, "y0": 1600.0, "theta0": 0.3, "v": 8.0, "w": 0.1}


def ego_pose(t: float) -> tuple[float, float, float]:
    """Rear-axle (x, y, yaw) of the ego at t (constant v and ω, closed form)."""
    th = EGO["theta0"] + EGO["w"] * t
    x = EGO["x0"] + EGO["v"] / EGO["w"] * (math.sin(th) - math.sin(EGO["theta0"]))
    y = EGO["y0"] - EGO["v"] / EGO["w"] * (math.cos(th) - math.cos(EGO["theta0"]))
    return x, y, th


def car_acc(t: float) -> tuple[float, float, float]:
    s = 5.0 * t + 0.5 * t * t
    return 620.0 + s * math.cos(1.0), 1580.0 + s * math.sin(1.0), 1.0


TURN = {"x0": 760.0, "y0": 1600.0, "radius": 10.0, "straight": 20.0}


def turn_point(s: float) -> tuple[float, float]:
    """Point ``s`` m along ``lc-turn``: from (760, 1600) heading east, a left quarter circle
    about (760, 1610), 20 m north, a right quarter circle about (780, 1630) to (780, 1640)."""
    r, quarter, straight = TURN["radius"], math.pi * TURN["radius"] / 2, TURN["straight"]
    if s <= quarter:
        a = -math.pi / 2 + s / r
        return TURN["x0"] + r * math.cos(a), TURN["y0"] + r + r * math.sin(a)
    if s <= quarter + straight:
        return TURN["x0"] + r, TURN["y0"] + r + (s - quarter)
    a = math.pi - (s - quarter - straight) / r
    return TURN["x0"] + 2 * r + r * math.cos(a), TURN["y0"] + r + straight + r * math.sin(a)


def quat(yaw: float) -> list[float]:
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


def write_nuscenes(root: Path, with_map: bool = True) -> Path:
    """Write the database under ``root`` (the dataroot); returns ``root``."""
    rng = np.random.default_rng(7)
    tables: dict[str, list] = {
        name: []
        for name in (
            "category",
            "attribute",
            "visibility",
            "instance",
            "sensor",
            "calibrated_sensor",
            "ego_pose",
            "log",
            "scene",
            "sample",
            "sample_data",
            "sample_annotation",
            "map",
        )
    }
    tables["category"] = [
        {"token": f"cat-{n}", "name": n, "description": ""}
        for n in ("vehicle.car", "human.pedestrian.adult", "movable_object.trafficcone")
    ]
    tables["attribute"] = [{"token": "attr-moving", "name": "vehicle.moving", "description": ""}]
    tables["visibility"] = [{"token": "4", "level": "v80-100", "description": "visible"}]
    tables["sensor"] = [{"token": "sensor-lidar", "channel": "LIDAR_TOP", "modality": "lidar"}]
    tables["calibrated_sensor"] = [
        {
            "token": "cs-lidar",
            "sensor_token": "sensor-lidar",
            "translation": [0.9, 0.0, 1.8],
            "rotation": [1, 0, 0, 0],
            "camera_intrinsic": [],
        }
    ]
    for name, location in (("b", "boston-seaport"), ("s", "singapore-onenorth")):
        tables["log"].append(
            {
                "token": f"log-{name}",
                "logfile": f"log-{name}",
                "vehicle": "n015",
                "date_captured": "2018-08-01",
                "location": location,
            }
        )
        tables["map"].append(
            {
                "token": f"map-{name}",
                "log_tokens": [f"log-{name}"],
                "category": "semantic_prior",
                "filename": f"maps/{name}.png",
            }
        )
    (root / "maps").mkdir(parents=True, exist_ok=True)
    for name in ("b", "s"):
        Image.fromarray(np.zeros((8, 8), np.uint8)).save(root / "maps" / f"{name}.png")
    t0 = 1_533_000_000_000_000
    jitter = rng.integers(-4000, 4001, KEYFRAMES)
    stamps = [t0 + k * 500_000 + int(jitter[k]) * (0 < k < KEYFRAMES - 1) for k in range(KEYFRAMES)]
    _scene(tables, "scene-0001", "log-b", stamps, with_agents=True, rng=rng)
    _scene(
        tables,
        "scene-0002",
        "log-s",
        [t0 + 10**9 + k * 500_000 for k in range(4)],
        with_agents=False,
        rng=rng,
    )
    table_root = root / VERSION
    table_root.mkdir(parents=True, exist_ok=True)
    for name, records in tables.items():
        (table_root / f"{name}.json").write_text(json.dumps(records))
    if with_map:
        _map(root / "maps" / "expansion")
    return root


def _chain(records: list[dict]) -> None:
    for a, b in pairwise(records):
        a["next"], b["prev"] = b["token"], a["token"]


def _scene(tables, name, log, stamps, with_agents, rng) -> None:
    samples = [
        {"token": f"{name}-s{k}", "timestamp": t, "prev": "", "next": "", "scene_token": name}
        for k, t in enumerate(stamps)
    ]
    _chain(samples)
    tables["sample"] += samples
    tables["scene"].append(
        {
            "token": name,
            "log_token": log,
            "nbr_samples": len(samples),
            "first_sample_token": samples[0]["token"],
            "last_sample_token": samples[-1]["token"],
            "name": name,
            "description": "",
        }
    )
    sweeps = []
    for k in range(len(stamps) - 1):  # 10 sweeps per keyframe interval (20 Hz)
        for j in range(10):
            sweeps.append((stamps[k] + j * (stamps[k + 1] - stamps[k]) // 10, k, j == 0))
    sweeps.append((stamps[-1], len(stamps) - 1, True))
    data = []
    for n, (t, k, key) in enumerate(sweeps):
        x, y, yaw = ego_pose((t - stamps[0]) / 1e6)
        token = f"{name}-sd{n}"
        tables["ego_pose"].append(
            {
                "token": f"{token}-ep",
                "timestamp": t,
                "translation": [x, y, 0.0],
                "rotation": quat(yaw),
            }
        )
        data.append(
            {
                "token": token,
                "sample_token": samples[k if key else k + 1]["token"],
                "ego_pose_token": f"{token}-ep",
                "calibrated_sensor_token": "cs-lidar",
                "timestamp": t,
                "fileformat": "pcd",
                "is_key_frame": key,
                "height": 0,
                "width": 0,
                "filename": f"sweeps/LIDAR_TOP/{token}.pcd.bin",
                "prev": "",
                "next": "",
            }
        )
    _chain(data)
    tables["sample_data"] += data
    if with_agents:
        _agents(tables, samples, stamps, rng)


def _agents(tables, samples, stamps, rng) -> None:
    tau = [(t - stamps[0]) / 1e6 for t in stamps]
    tracks = {
        "car-acc": ("cat-vehicle.car", [1.8, 4.0, 1.5], {k: car_acc(t) for k, t in enumerate(tau)}),
        "car-parked": (
            "cat-vehicle.car",
            [1.9, 4.6, 1.5],
            {
                k: (
                    640.0 + rng.normal(0, 0.05),
                    1610.0 + rng.normal(0, 0.05),
                    2.0 + rng.normal(0, math.radians(1)),
                )
                for k in range(len(tau))
            },
        ),
        "ped": (
            "cat-human.pedestrian.adult",
            [0.7, 0.6, 1.7],
            {k: (610.0 + 1.4 * t, 1620.0, 0.0) for k, t in enumerate(tau)},
        ),
        "car-gap": (
            "cat-vehicle.car",
            [1.8, 4.2, 1.5],
            {k: (650.0 + 6.0 * t, 1590.0, 0.0) for k, t in enumerate(tau) if k not in (8, 9)},
        ),
        "cone": (
            "cat-movable_object.trafficcone",
            [0.3, 0.3, 0.8],
            {k: (630.0, 1630.0, 0.0) for k in range(len(tau))},
        ),
    }
    for instance, (category, size, poses) in tracks.items():
        anns = [
            {
                "token": f"{instance}-a{k}",
                "sample_token": samples[k]["token"],
                "instance_token": instance,
                "visibility_token": "4",
                "attribute_tokens": [],
                "translation": [x, y, 1.0],
                "size": size,
                "rotation": quat(yaw),
                "prev": "",
                "next": "",
                "num_lidar_pts": 10,
                "num_radar_pts": 0,
            }
            for k, (x, y, yaw) in poses.items()
        ]
        _chain(anns)
        tables["sample_annotation"] += anns
        tables["instance"].append(
            {
                "token": instance,
                "category_token": category,
                "nbr_annotations": len(anns),
                "first_annotation_token": anns[0]["token"],
                "last_annotation_token": anns[-1]["token"],
            }
        )


def _map(folder: Path) -> None:
    """Map expansion v1.3 for boston-seaport: drivable square, a crossing, a straight lane."""
    folder.mkdir(parents=True, exist_ok=True)
    nodes, polygons = [], []

    def polygon(token: str, corners: list[tuple[float, float]]) -> str:
        ids = []
        for k, (x, y) in enumerate(corners):
            nodes.append({"token": f"{token}-n{k}", "x": x, "y": y})
            ids.append(f"{token}-n{k}")
        polygons.append({"token": token, "exterior_node_tokens": ids, "holes": []})
        return token

    square = polygon("p-drive", [(500, 1500), (760, 1500), (760, 1760), (500, 1760)])
    crossing = polygon("p-cross", [(700, 1590), (706, 1590), (706, 1610), (700, 1610)])
    lane = polygon("p-lane", [(500, 1598), (760, 1598), (760, 1602), (500, 1602)])
    turn = polygon("p-turn", [(758, 1598), (782, 1598), (782, 1642), (758, 1642)])
    far = polygon("p-far", [(2000, 1598), (2100, 1598), (2100, 1602), (2000, 1602)])
    expansion = {
        "version": "1.3",
        "canvas_edge": [3000.0, 3000.0],
        "node": nodes,
        "polygon": polygons,
        "line": [],
        "drivable_area": [{"token": "da-1", "polygon_tokens": [square]}],
        "road_segment": [],
        "road_block": [],
        "walkway": [],
        "stop_line": [],
        "carpark_area": [],
        "road_divider": [],
        "lane_divider": [],
        "traffic_light": [],
        "ped_crossing": [{"token": "pc-1", "polygon_token": crossing, "road_segment_token": ""}],
        "lane": [
            {
                "token": token,
                "polygon_token": shape,
                "lane_type": "CAR",
                "from_edge_line_token": "",
                "to_edge_line_token": "",
                "left_lane_divider_segments": [],
                "right_lane_divider_segments": [],
            }
            for token, shape in (("lane-1", lane), ("lane-far", far))
        ],
        "lane_connector": [{"token": "lc-turn", "polygon_token": turn}],
        "arcline_path_3": {
            "lane-1": [
                {
                    "start_pose": [500.0, 1600.0, 0.0],
                    "end_pose": [760.0, 1600.0, 0.0],
                    "shape": "LSL",
                    "radius": 999.0,
                    "segment_length": [0.0, 260.0, 0.0],
                }
            ],
            "lc-turn": [
                {
                    "start_pose": [TURN["x0"], TURN["y0"], 0.0],
                    "end_pose": [TURN["x0"] + 2 * TURN["radius"], 1640.0, 0.0],
                    "shape": "LSR",
                    "radius": TURN["radius"],
                    "segment_length": [
                        math.pi * TURN["radius"] / 2,
                        TURN["straight"],
                        math.pi * TURN["radius"] / 2,
                    ],
                }
            ],
            "lane-far": [
                {
                    "start_pose": [2000.0, 1600.0, 0.0],
                    "end_pose": [2100.0, 1600.0, 0.0],
                    "shape": "LSL",
                    "radius": 999.0,
                    "segment_length": [0.0, 100.0, 0.0],
                }
            ],
        },
        "connectivity": {
            token: {"incoming": [], "outgoing": []} for token in ("lane-1", "lc-turn", "lane-far")
        },
    }
    (folder / "boston-seaport.json").write_text(json.dumps(expansion))
