"""``commonroad`` source: CommonRoad benchmark scenarios (XML, format versions 2018b and 2020a).

A path is one scenario file or a folder searched recursively for ``*.xml`` (sorted). Files are
read with commonroad-io's ``CommonRoadFileReader`` (imported only here), through
:class:`GrowingReads`: expat re-scans a token cut by a read boundary from its start, so fixed
64 KiB reads made a huge comment or tag quadratic (16 MB: 7 s, and a signal waited for the
whole parse); reads that grow with what was read keep it linear, and a signal is handled
between them. A file over :data:`MAX_FILE_MIB` MiB is refused before it is read (the largest
shared scenario is 2.6 MB; a parsed tree takes about ten times its file). In a folder, a file
that cannot be used (malformed or truncated XML, an unsupported format version, bad values: any
:class:`RacbfError` below) is reported in one warning line naming it and skipped
(:mod:`racbf.data.skipped`); a folder without one usable scenario, or a single file given
directly that fails, raises a RacbfError naming it.

Scene: ``scene_id`` is the file's ``benchmarkID`` attribute (commonroad-io renames IDs outside
its grammar, e.g. ``DEU_AAH4-0_66_T-1``), else ``str(scenario.scenario_id)``. ``dataset`` is
``commonroad/<recorded dataset>`` by the ID's location (:data:`DATASETS`: ``USA_US101`` ->
``commonroad/NGSIM``, ``DEU_Aachen…`` -> ``commonroad/inD``, ...), else ``commonroad``.
IDs that share the map part (``USA_US101-13`` of ``USA_US101-13_1_T-1``, ``…-13_2_T-1``) are
overlapping windows of one recording that share vehicles: :func:`recording_of` is that part,
what validation splits must keep together. Time 0 is the
earliest time step of any obstacle. Agents are the dynamic obstacles, ids = obstacle ids as
strings, types by :data:`AGENT_TYPES` (static obstacles are not agents). A track is the initial
state plus the trajectory's states (an obstacle without a trajectory has one sample): position
(m, shape centre) and orientation (rad); the recorded velocity is not used, v comes from the fit
as in every source. Extents: a rectangle's (length, width), a circle's diameter, other shapes
their bounding box at orientation 0.

Time step (option ``dt``): by default every scene is put on a uniform 0.1 s grid (NGSIM files
are 0.1 s already, inD/highD 0.2 s, MONA and ``DEU_AAH4`` 0.04 s). Positions are interpolated
linearly between consecutive recorded samples of a track and headings along the shorter arc
(unwrapped), so a grid time that coincides with a recorded stamp keeps the recorded values
exactly; a grid time between two samples is valid only when both are. ``dt=0`` or
``dt="native"`` keeps the file's own step.

Ego: CommonRoad records no ego car (the planning problem's vehicle is not among the obstacles).
The ego is the vehicle with the most interactions on the file's native grid: the number of
other vehicles whose centre is within ``ego_radius`` m, summed over the steps; ties go to the
lowest obstacle id. Candidates are the vehicles observed on the output grid that drive: their
centre gets at least :data:`EGO_MIN_TRAVEL_M` from where it was first recorded, and at least
:data:`EGO_MIN_ON_LANES` of their recorded centres lie on a lane's lanelet (the map's drivable
areas below). Without this, inD files gave a car parked beside the road, off the lanelets,
which every passing car counts as a neighbour. Where no vehicle drives on the lanelets, the
vehicles that move are the candidates, and where none moves, all of them (a file with a
vehicle always has an ego).

Map: one :class:`Lane` per lanelet except crosswalks and sidewalks: centreline =
``center_vertices``, boundaries = left / right vertices (all in the lanelet's driving direction,
consecutive repeated points dropped), ``lane_id`` = the lanelet id. Drivable areas = those
lanelets' polygons; crossings = the polygons of ``crosswalk`` lanelets (2018b files have no
lanelet types, so no crossings).

Checks (each a RacbfError naming the file): the file's size, ``timeStepSize`` in the
plausible range and the plausibility bounds of :mod:`racbf.data.sources` (positions,
extents, lanelet vertices), at most :data:`MAX_DURATION_S` s of time steps and the dense
arrays' size bound (both before allocating), positions and orientations finite, no repeated
time step in a track, headings that agree with the direction of motion (radians), at least one
vehicle, lanelet vertices finite, and every successor / predecessor / adjacent reference to an
existing lanelet (commonroad-io accepts dangling references silently; they mean a cut or
edited map, so the file is rejected rather than loaded with a broken lane graph).

Reading takes 0.03–0.6 s per file (about 0.2 s on average over the 54 shared scenarios).

Data: CommonRoad scenarios (TUM) of the user's copy; nothing is downloaded.
"""

from __future__ import annotations

import logging
import re
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Self

import numpy as np

from racbf.data.fitting import FitConfig
from racbf.data.scene import Lane, Scene, SceneMap
from racbf.data.skipped import load_each
from racbf.data.sources import (
    MAX_COORDINATE_M,
    MAX_DT_S,
    MIN_DT_S,
    check_dt,
    check_heading_matches_motion,
    check_plausible,
    check_scene_size,
    fit_config,
    input_path,
    scene_from_tracks,
)
from racbf.errors import RacbfError
from racbf.geometry import wrap_angle

DEFAULT_DT_S = 0.1  # s, the project's uniform step (NGSIM's own)
EGO_RADIUS_M = 30.0  # m, as the default pair radius of ``racbf data prepare``
EGO_MIN_TRAVEL_M = 5.0  # m from the first recorded centre: a parked car's jitter stays far below
EGO_MIN_ON_LANES = 0.5  # share of recorded centres on a lanelet: a driving car's is about 1
STAMP_TOLERANCE = 1e-6  # in native steps: a grid time this close to a stamp is that stamp
MAX_FILE_MIB = 64  # MiB, the largest scenario file read
MAX_DURATION_S = 3600.0  # s, from the earliest to the latest time step of a scenario
FIRST_READ_BYTES = 64 * 1024  # then each read is as long as all before it

AGENT_TYPES = {  # CommonRoad ObstacleType value -> Scene type; any other value -> "other"
    **dict.fromkeys(("car", "truck", "bus", "priorityVehicle", "taxi", "parkedVehicle"), "vehicle"),
    "pedestrian": "pedestrian",
    # two-wheelers are cyclists in every racbf source (av2, nuscenes, csv)
    **dict.fromkeys(("bicycle", "motorcycle"), "cyclist"),
}
DATASETS = (  # benchmark ID prefix (location) -> the dataset its traffic was recorded in
    ("USA_US101", "NGSIM"),
    ("USA_Lanker", "NGSIM"),
    ("USA_Peach", "NGSIM"),
    ("DEU_Aachen", "inD"),
    ("DEU_AAH", "inD"),  # inD's Aseag location under a non-standard ID
    ("DEU_Location", "highD"),
    ("DEU_MONA", "MONA"),
)
# <country>_<scene>-<map id>, then _<configuration id>[_<T|I|S|C>-<prediction id(s)>]
BENCHMARK_ID = re.compile(r"(?P<map>[A-Z]{3}_[A-Za-z0-9]+-\d+)_\d+(?:_[A-Z]+-\d+(?:-\d+)*)?")
NOT_LANES = ("crosswalk", "sidewalk")  # lanelet types that are not driven on
CROSSING_TYPE = "crosswalk"


@dataclass(frozen=True)
class Tracks:
    """Raw obstacle tracks of one scenario on a uniform grid of step ``dt`` (s).

    Attributes:
        positions: ``[A, K, 2]`` shape centres, m (zeros where not valid).
        yaw: ``[A, K]`` orientations, rad.
        valid: ``[A, K]`` bool, recorded samples.
        agent_ids: ``A`` obstacle ids as strings.
        agent_types: ``A`` Scene types.
        extents: ``[A, 2]`` (length, width), m.
    """

    dt: float
    positions: np.ndarray
    yaw: np.ndarray
    valid: np.ndarray
    agent_ids: list[str]
    agent_types: list[str]
    extents: np.ndarray


def load_commonroad_scenes(
    path: str | Path | None,
    fit: FitConfig | dict | None = None,
    dt: float | str = DEFAULT_DT_S,
    ego_radius: float = EGO_RADIUS_M,
) -> list[Scene]:
    """Scenes of every CommonRoad scenario under ``path`` (see the module docstring).

    Args:
        path: a scenario ``.xml`` file or a folder of them.
        fit: Bézier fit settings (None: defaults; a dict of :class:`FitConfig` fields).
        dt: output time step, s; 0 or ``"native"``: the file's own step.
        ego_radius: m, distance within which two vehicles interact for the ego rule.
    """
    config = fit_config(fit)
    step = parse_dt(dt)
    radius = _positive("ego_radius", ego_radius)
    return load_each(  # in a folder, a bad file is skipped (racbf.data.skipped)
        path,
        find_commonroad(path),
        lambda file: [load_scenario(file, config, step, radius)],
        ".xml file(s)",
    )


def find_commonroad(path: str | Path | None) -> list[Path]:
    """The scenario files of ``path``: itself if a file, else its ``*.xml`` (sorted)."""
    if path is None:
        raise RacbfError("the commonroad source needs --path (a scenario .xml or a folder)")
    path = input_path(path)
    if path.is_file():
        return [path]
    files = sorted(p for p in path.rglob("*.xml") if p.is_file())
    if not files:
        raise RacbfError(f"{path}: no CommonRoad scenarios (*.xml)")
    return files


def list_commonroad_recordings(path: str | Path | None) -> list[str]:
    """The recordings of ``path`` (:func:`racbf.data.loader.recordings`): one per scenario
    file. A bad file of a folder is skipped (:mod:`racbf.data.skipped`)."""
    return [str(file) for file in find_commonroad(path)]


def parse_dt(dt: float | str) -> float | None:
    """The ``dt`` option -> output step in s, or None for the file's own step."""
    if isinstance(dt, str) and dt.strip().lower() == "native":
        return None
    if (
        isinstance(dt, bool)
        or not isinstance(dt, int | float)
        or not (dt == 0 or MIN_DT_S <= dt <= MAX_DT_S)
    ):
        raise RacbfError(
            f"dt: expected a step in seconds ({MIN_DT_S:g} to {MAX_DT_S:g}), 0 or 'native', "
            f"got {dt!r}"
        )
    return float(dt) if dt > 0 else None


def _positive(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
        raise RacbfError(f"{name}: expected a positive number, got {value!r}")
    return float(value)


def load_scenario(file: Path, fit: FitConfig, dt: float | None, radius: float) -> Scene:
    """One scenario file -> Scene (see the module docstring)."""
    scenario = read_scenario(file)
    tracks = read_tracks(file, scenario)
    check_plausible(
        str(file), tracks.dt, tracks.positions, tracks.valid, tracks.extents, tracks.agent_ids
    )
    scene_map = read_map(file, scenario.lanelet_network)
    if dt is not None:
        check_scene_size(str(file), len(tracks.agent_ids), grid_steps(tracks, dt))
    out = tracks if dt is None else resample(tracks, dt)
    ego = pick_ego(tracks, radius, candidates=ego_candidates(tracks, scene_map, out.valid))
    if ego is None:
        raise RacbfError(f"{file}: no vehicle is observed on the {out.dt:g} s grid")
    scene_id = benchmark_id(file) or str(scenario.scenario_id)
    scene = scene_from_tracks(
        scene_id,
        out.dt,
        out.positions,
        out.yaw,
        out.valid,
        out.agent_ids,
        out.agent_types,
        out.extents,
        scene_map,
        fit,
        ego_id=ego,
    )
    return replace(scene, dataset=dataset_of(scene_id))


def dataset_of(scene_id: str) -> str:
    """``commonroad/<dataset>`` of a benchmark ID by its location (:data:`DATASETS`)."""
    for prefix, name in DATASETS:
        if scene_id.startswith(prefix):
            return f"commonroad/{name}"
    return "commonroad"


def recording_of(scene_id: str) -> str:
    """The recording a benchmark ID (or a window ``<ID>@<start>`` of it) is part of: its map
    part (``USA_US101-13_2_T-1`` -> ``USA_US101-13``); an ID outside CommonRoad's grammar is
    its own recording."""
    benchmark = scene_id.rsplit("@", 1)[0]
    match = BENCHMARK_ID.fullmatch(benchmark)
    return match.group("map") if match else benchmark


def read_scenario(file: Path):
    """The commonroad-io ``Scenario`` of ``file``; any reader failure -> one-line RacbfError."""
    with warnings.catch_warnings():
        # commonroad-io warns about tags and values it does not know (and on its own imports):
        # none of it matters here
        warnings.filterwarnings("ignore", module=r"commonroad(\.|$)")
        # and overflows in its geometry (shapely) from huge vertices, which the checks below
        # name as such
        warnings.filterwarnings("ignore", category=RuntimeWarning)
        try:
            from commonroad.common.file_reader import CommonRoadFileReader
        except ImportError as err:
            raise RacbfError(
                f"the commonroad source needs the package 'commonroad-io' ({err})"
            ) from err
        quiet = logging.getLogger("commonroad")  # newer releases log format notes per lanelet
        level = quiet.level
        quiet.setLevel(logging.ERROR)
        try:
            with GrowingReads(file) as reads:
                # the reader hands its argument to ElementTree.parse, which takes a file object
                scenario, _ = CommonRoadFileReader(reads).open()  # type: ignore[arg-type]
        except RacbfError:
            raise
        except OSError as err:
            raise RacbfError(f"{file}: cannot be read ({err.strerror or err})") from err
        except Exception as err:  # the reader raises many types (ParseError, AssertionError, ...)
            # the reader's messages repeat the whole path: the line names it once already
            reason = " ".join(str(err).replace(str(file), file.name).split())[:200]
            raise RacbfError(
                f"{file}: not a readable CommonRoad scenario ({type(err).__name__}: {reason or '-'})"
            ) from err
        finally:
            quiet.setLevel(level)
    return scenario


def benchmark_id(file: Path) -> str | None:
    """The ``benchmarkID`` attribute of the root element (read up to the first tag only)."""
    parser: ET.XMLPullParser = ET.XMLPullParser(events=("start",))
    try:
        with GrowingReads(file) as reads:
            while data := reads.read(FIRST_READ_BYTES):
                parser.feed(data)
                for event in parser.read_events():  # only "start": (event, Element)
                    return event[1].get("benchmarkID")  # type: ignore[misc, union-attr]
    except (ET.ParseError, OSError):
        return None
    return None


class GrowingReads:
    """``file`` opened for reading (binary) in reads that grow with what was read: the first
    :data:`FIRST_READ_BYTES`, then each as long as all before it (so a file takes about
    log2 of its size / 64 KiB reads). A file over :data:`MAX_FILE_MIB` MiB is a RacbfError.

    expat (ElementTree's parser) re-scans a token that a read boundary cuts from the token's
    start at every read: fixed reads make a token of n bytes cost n² / read size, growing
    reads about 2 n. Use as a context manager (it closes the file).
    """

    def __init__(self, file: Path) -> None:
        size = file.stat().st_size
        if size > MAX_FILE_MIB * 2**20:
            raise RacbfError(
                f"{file}: {size / 2**20:.0f} MiB, over the {MAX_FILE_MIB} MiB limit of a "
                "CommonRoad scenario file"
            )
        self.name = str(file)
        self._handle = open(file, "rb")  # noqa: SIM115 (closed by __exit__)
        self._done = 0

    def read(self, size: int = -1) -> bytes:
        """At least ``size`` bytes (all when negative) unless the file ends first."""
        data = self._handle.read(-1 if size < 0 else max(size, self._done))
        self._done += len(data)
        return data

    def __str__(self) -> str:  # commonroad-io's messages name the file by it
        return self.name

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self._handle.close()


def read_tracks(file: Path, scenario) -> Tracks:
    """Dynamic obstacles of ``scenario`` -> checked :class:`Tracks` on the file's own step."""
    obstacles = list(scenario.dynamic_obstacles)
    samples = [_samples(file, ob) for ob in obstacles]
    if not samples:
        raise RacbfError(f"{file}: no dynamic obstacles")
    dt = check_dt(str(file), scenario.dt, "timeStepSize")
    first = min(int(s[0].min()) for s in samples)
    num_steps = max(int(s[0].max()) for s in samples) - first + 1
    if (num_steps - 1) * dt > MAX_DURATION_S:
        raise RacbfError(
            f"{file}: time steps {first} to {first + num_steps - 1} of {dt:g} s span "
            f"{(num_steps - 1) * dt:g} s, over the {MAX_DURATION_S:g} s a scenario may last"
        )
    check_scene_size(str(file), len(samples), num_steps)
    positions = np.zeros((len(samples), num_steps, 2))
    yaw = np.zeros((len(samples), num_steps))
    valid = np.zeros((len(samples), num_steps), dtype=bool)
    for a, (steps, xy, theta) in enumerate(samples):
        k = steps - first
        positions[a, k], yaw[a, k], valid[a, k] = xy, theta, True
    types = [AGENT_TYPES.get(ob.obstacle_type.value, "other") for ob in obstacles]
    if "vehicle" not in types:
        raise RacbfError(f"{file}: no vehicles among its {len(obstacles)} dynamic obstacle(s)")
    motion = np.zeros_like(positions)  # forward differences, for the heading check
    motion[:, :-1] = np.diff(positions, axis=1) / dt
    check_heading_matches_motion(
        str(file), yaw[:, :-1], motion[:, :-1], valid[:, :-1] & valid[:, 1:]
    )
    return Tracks(
        dt,
        positions,
        yaw,
        valid,
        [str(ob.obstacle_id) for ob in obstacles],
        types,
        np.array([_extent(file, ob) for ob in obstacles]).reshape(-1, 2),
    )


def _samples(file: Path, obstacle) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(time steps ``[N]``, positions ``[N, 2]``, orientations ``[N]``) of one obstacle."""
    states = [obstacle.initial_state]
    trajectory = getattr(obstacle.prediction, "trajectory", None)
    if trajectory is not None:
        states += list(trajectory.state_list)
    where = f"{file}: obstacle {obstacle.obstacle_id}"
    try:
        steps = np.array([int(s.time_step) for s in states])
        xy = np.array([np.asarray(s.position, dtype=np.float64).reshape(2) for s in states])
        theta = np.array([float(s.orientation) for s in states])
    except (TypeError, ValueError, AttributeError) as err:
        raise RacbfError(
            f"{where}: states need an exact time step, position and orientation"
        ) from err
    bad = ~(np.isfinite(xy).all(axis=1) & np.isfinite(theta))
    if bad.any():
        raise RacbfError(
            f"{where}, time step {steps[np.argmax(bad)]}: position or orientation not finite"
        )
    if len(np.unique(steps)) != len(steps) or np.any(steps < 0):
        raise RacbfError(f"{where}: repeated or negative time steps")
    return steps, xy, theta


def _extent(file: Path, obstacle) -> tuple[float, float]:
    """(length, width) of the obstacle's shape, m (bounding box at orientation 0 if not a box)."""
    shape = obstacle.obstacle_shape
    if hasattr(shape, "length") and hasattr(shape, "width"):
        size = (float(shape.length), float(shape.width))
    elif hasattr(shape, "radius"):
        size = (2.0 * float(shape.radius),) * 2
    else:
        from shapely.ops import unary_union

        parts = getattr(shape, "shapes", [shape])
        low_x, low_y, high_x, high_y = unary_union([p.shapely_object for p in parts]).bounds
        size = (high_x - low_x, high_y - low_y)
    if not all(np.isfinite(size)) or min(size) <= 0:
        raise RacbfError(f"{file}: obstacle {obstacle.obstacle_id}: shape size must be positive")
    return size


def read_map(file: Path, network) -> SceneMap:
    """The lanelet network -> :class:`SceneMap` (see the module docstring)."""
    lanelets = list(network.lanelets)
    known = {ll.lanelet_id for ll in lanelets}
    lanes, areas, crossings = [], [], []
    for ll in lanelets:
        refs = {
            "successor": list(ll.successor),
            "predecessor": list(ll.predecessor),
            "adjacentLeft": [ll.adj_left] if ll.adj_left is not None else [],
            "adjacentRight": [ll.adj_right] if ll.adj_right is not None else [],
        }
        for kind, ids in refs.items():
            for ref in ids:
                if ref not in known:
                    raise RacbfError(
                        f"{file}: lanelet {ll.lanelet_id}: {kind} refers to unknown lanelet {ref}"
                    )
        lines = [
            np.asarray(v, dtype=np.float64)
            for v in (ll.center_vertices, ll.left_vertices, ll.right_vertices)
        ]
        if not all(np.isfinite(line).all() for line in lines):
            raise RacbfError(f"{file}: lanelet {ll.lanelet_id}: vertices not finite")
        if not all((np.abs(line) <= MAX_COORDINATE_M).all() for line in lines):
            raise RacbfError(
                f"{file}: lanelet {ll.lanelet_id}: vertices must lie within ±{MAX_COORDINATE_M:g} m"
            )
        lines = [_without_repeats(line) for line in lines]
        polygon = np.asarray(ll.polygon.vertices, dtype=np.float64)
        types = {t.value for t in ll.lanelet_type}
        if CROSSING_TYPE in types:
            crossings.append(polygon)
        elif not types & set(NOT_LANES):
            lanes.append(Lane(lines[0], lines[1], lines[2], str(ll.lanelet_id)))
            areas.append(polygon)
    return SceneMap(areas, lanes, crossings)


def _without_repeats(line: np.ndarray) -> np.ndarray:
    """``line [P, 2]`` without consecutive repeated points (MONA's maps have some), so that
    no segment of a lane has zero length (no direction)."""
    keep = np.concatenate(([True], np.any(np.diff(line, axis=0) != 0.0, axis=1)))
    return line[keep]


def grid_steps(tracks: Tracks, dt: float) -> int:
    """The number of steps of the grid of step ``dt`` (s) over the span of ``tracks``."""
    return int(np.floor((tracks.valid.shape[1] - 1) * tracks.dt / dt + STAMP_TOLERANCE)) + 1


def resample(tracks: Tracks, dt: float) -> Tracks:
    """``tracks`` on a grid of step ``dt`` (s), interpolated as in the module docstring."""
    num_native = tracks.valid.shape[1]
    num_steps = grid_steps(tracks, dt)
    u = np.arange(num_steps) * (dt / tracks.dt)  # grid times in native steps
    near = np.round(u)
    u = np.where(np.abs(u - near) < STAMP_TOLERANCE, near, u)
    lo = np.minimum(np.floor(u).astype(np.int64), num_native - 1)
    hi = np.minimum(lo + 1, num_native - 1)
    frac = u - lo
    exact = frac == 0.0
    valid = tracks.valid[:, lo] & (exact | tracks.valid[:, hi])
    p_lo, p_hi = tracks.positions[:, lo], tracks.positions[:, hi]
    positions = np.where(exact[None, :, None], p_lo, p_lo + frac[None, :, None] * (p_hi - p_lo))
    y_lo = tracks.yaw[:, lo]
    turn = wrap_angle(tracks.yaw[:, hi] - y_lo)  # the shorter arc between the two samples
    yaw = np.where(exact[None], y_lo, wrap_angle(y_lo + frac[None] * turn))
    return Tracks(
        float(dt),
        np.where(valid[..., None], positions, 0.0),
        np.where(valid, yaw, 0.0),
        valid,
        tracks.agent_ids,
        tracks.agent_types,
        tracks.extents,
    )


def ego_candidates(tracks: Tracks, scene_map: SceneMap, grid_valid: np.ndarray) -> np.ndarray:
    """``[A]`` bool, the agents the ego may be (the module docstring's rule, fallbacks
    included): observed on the output grid (``grid_valid [A, T]``) and driving on the lanes."""
    observed = grid_valid.any(axis=1) & (np.asarray(tracks.agent_types) == "vehicle")
    moving = observed & (travel(tracks) >= EGO_MIN_TRAVEL_M)
    driving = moving & (share_on_lanes(tracks, scene_map, moving) >= EGO_MIN_ON_LANES)
    return next(c for c in (driving, moving, observed) if c.any()) if observed.any() else observed


def travel(tracks: Tracks) -> np.ndarray:
    """``[A]`` m, the farthest each agent's recorded centre gets from its first one (0 for an
    agent never recorded)."""
    first = np.argmax(tracks.valid, axis=1)
    start = tracks.positions[np.arange(len(first)), first]  # [A, 2]
    gap = np.linalg.norm(tracks.positions - start[:, None], axis=-1)  # [A, K]
    return np.where(tracks.valid, gap, 0.0).max(axis=1, initial=0.0)


def share_on_lanes(tracks: Tracks, scene_map: SceneMap, which: np.ndarray) -> np.ndarray:
    """``[A]``, the share of each agent's recorded centres that lie on one of the map's
    drivable areas (its lanes' lanelets, edges included); 0 for the agents not in ``which``
    ``[A]`` (not computed) and for every agent of a map without lanes."""
    import shapely

    share = np.zeros(len(which))
    if not scene_map.drivable_areas or not which.any():
        return share
    # a lanelet's polygon may cross itself (a bound drawn back over the other): made valid,
    # it covers the same ground
    polygons = [shapely.make_valid(shapely.Polygon(a)) for a in scene_map.drivable_areas]
    tree = shapely.STRtree(polygons)
    agent, step = np.nonzero(tracks.valid & which[:, None])
    xy = tracks.positions[agent, step]
    hit, _ = tree.query(shapely.points(xy), predicate="intersects")
    on = np.zeros(len(xy), dtype=bool)
    on[hit] = True
    share[which] = np.bincount(agent, weights=on, minlength=len(which))[which] / np.maximum(
        tracks.valid[which].sum(axis=1), 1
    )
    return share


def pick_ego(tracks: Tracks, radius: float, candidates: np.ndarray | None = None) -> str | None:
    """The ego of the module docstring's rule, or None when no vehicle is a candidate.

    Args:
        candidates: ``[A]`` bool, agents that may be chosen (default: all).
    """
    vehicle = np.asarray(tracks.agent_types) == "vehicle"
    present = tracks.valid & vehicle[:, None]  # [A, K]
    count = np.zeros(len(vehicle), dtype=np.int64)
    for k in range(present.shape[1]):  # step by step: memory stays O(vehicles²)
        (idx,) = np.nonzero(present[:, k])
        gap = tracks.positions[idx, None, k] - tracks.positions[None, idx, k]  # [N, N, 2]
        count[idx] += (np.hypot(gap[..., 0], gap[..., 1]) <= radius).sum(axis=1) - 1
    allowed = vehicle if candidates is None else vehicle & candidates
    if not allowed.any():
        return None
    order = sorted(np.nonzero(allowed)[0], key=lambda a: (-count[a], _id_key(tracks.agent_ids[a])))
    return tracks.agent_ids[order[0]]


def _id_key(agent_id: str) -> tuple[int, int | str]:
    """Obstacle ids are integers: order them as numbers (any other id after, as text)."""
    return (0, int(agent_id)) if agent_id.lstrip("-").isdigit() else (1, agent_id)
