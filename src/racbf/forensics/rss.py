"""The Responsibility-Sensitive Safety verdict on a crash, from Intel's ``ad-rss`` (v5).

RSS (Shalev-Shwartz et al., 2017) blames the agent that did not follow its *proper response*
once the situation became dangerous. For each step of the window before first contact we build
ad-rss's structured world model twice, once with each agent as the ego, run ``RssCheck`` (which
keeps the history that decides the proper response), and compare the agent's actual inputs
with the acceleration restrictions RSS imposed on it:

    E_k = Σ_t Δt · ( [a_k − a_max]₊  (longitudinal, when RSS demands a response)
                   + [±v_k ω_k − a_lat,max]₊ (lateral left / right, when demanded) )

An agent with E_k above ``min_improper`` failed its proper response; RSS deems responsible
the agent that failed while the other complied ("both" / "neither" otherwise).

The data have no lanes with driving directions or right-of-way, so the structured model is
built from the two boxes alone, anew at every step. The pair is *same direction* when the
headings differ by ≤ 45°, *opposite direction* when by ≥ 135°, an *intersection* otherwise.
Same/opposite direction: one straight road along the bisector of the two directions of travel,
velocities and accelerations are its components (longitudinal a cos δ − vω sin δ, lateral
a sin δ + vω cos δ for a heading δ off the road); in opposite direction each car is taken to be
in the lane on its side of the midline between them. Intersection: each car on a straight road
along its heading, the intersecting area where the two cars' straight swept paths cross. Right
of way is given (``priority``) or inferred: a car that was (nearly) stopped in the window while
the other was not is taken to have waited at a stop or yield line.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from racbf.config import validate_finite
from racbf.data.scene import Scene
from racbf.forensics.crashes import Crash
from racbf.forensics.verdict import hold_durations, window_steps
from racbf.geometry import box_corners_np

SAME, OPPOSITE, INTERSECTION = "same_direction", "opposite_direction", "intersection"
NOT_APPLICABLE = "not applicable"


@dataclass(frozen=True)
class RssConfig:
    """RSS dynamics (the same for both cars; m/s², s, m) and how situations are built.

    Attributes:
        response_time: ρ.  accel_max: a_max,accel.  brake_max, brake_min, brake_min_correct:
            longitudinal braking bounds (negative).  lat_accel_max, lat_brake_min: lateral.
        lateral_fluctuation_margin: μ, m.
        same_direction_deg, opposite_direction_deg: heading-difference thresholds, deg.
        stop_speed: m/s; a car this slow in the window is taken to have stopped (priority).
        accel_tolerance: m/s² above a restriction that is still taken as complying (fitting noise).
        min_improper: E_k (m/s) at or below which an agent complied.
    """

    response_time: float = 1.0
    accel_max: float = 3.5
    brake_max: float = -8.0
    brake_min: float = -4.0
    brake_min_correct: float = -3.0
    lat_accel_max: float = 0.2
    lat_brake_min: float = -0.8
    lateral_fluctuation_margin: float = 0.1
    same_direction_deg: float = 45.0
    opposite_direction_deg: float = 135.0
    stop_speed: float = 0.5
    accel_tolerance: float = 0.1
    min_improper: float = 0.05

    def __post_init__(self) -> None:
        validate_finite(self)


@dataclass(frozen=True)
class RssVerdict:
    """What RSS says about one crash.

    Attributes:
        applicable: False when the pair cannot be expressed (``reason`` says why).
        responsible: agent id, "both", "neither", or "not applicable".
        situation: same_direction, opposite_direction or intersection (at the last step judged).
        priority: at an intersection, the agent with right of way (None: same priority).
        improper: (E_a, E_b), m/s.
        dangerous_steps: steps at which RSS demanded a response from (a, b).
        reason: the verdict in words.
    """

    applicable: bool
    responsible: str
    situation: str | None
    priority: str | None
    improper: tuple[float, float]
    dangerous_steps: tuple[int, int]
    reason: str

    def to_json(self) -> dict:
        return {
            "applicable": self.applicable,
            "responsible": self.responsible,
            "situation": self.situation,
            "priority": self.priority,
            "improper": list(self.improper),
            "dangerous_steps": list(self.dangerous_steps),
            "reason": self.reason,
        }


def not_applicable(reason: str) -> RssVerdict:
    return RssVerdict(False, NOT_APPLICABLE, None, None, (0.0, 0.0), (0, 0), reason)


def import_ad_rss():
    """The ``ad_rss`` module with its logging off; raises ImportError with a reason."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # duplicate boost converters
        import ad_rss
    ad_rss.rss.core.setLogLevel("off")
    return ad_rss


def classify(x_a: np.ndarray, x_b: np.ndarray, config: RssConfig) -> str:
    """Situation type from the heading difference of states ``[4]``."""
    diff = abs(math.degrees(math.remainder(float(x_b[3] - x_a[3]), 2 * math.pi)))
    if diff <= config.same_direction_deg:
        return SAME
    return OPPOSITE if diff >= config.opposite_direction_deg else INTERSECTION


def infer_priority(scene: Scene, crash: Crash, steps: np.ndarray, config: RssConfig) -> str | None:
    """The agent with right of way: the other one stopped in the window and it did not."""
    stopped = [
        bool((np.abs(scene.states[k, steps, 2]) < config.stop_speed).any())
        for k in (crash.agent_a, crash.agent_b)
    ]
    if stopped[0] == stopped[1]:
        return None
    return scene.agent_ids[crash.agent_b if stopped[0] else crash.agent_a]


def rss_verdict(
    scene: Scene,
    crash: Crash,
    window: float = 3.0,
    priority: str | None = "infer",
    config: RssConfig = RssConfig(),
) -> RssVerdict:
    """RSS's verdict on ``crash`` over the ``window`` s before first contact.

    Args:
        priority: ``"infer"`` (see the module docstring), an agent id with right of way at an
            intersection, or None for same priority.
    """
    try:
        ad = import_ad_rss()
    except ImportError as err:
        return not_applicable(f"the ad-rss package is not available ({err})")
    a, b = crash.agent_a, crash.agent_b
    if "vehicle" != scene.agent_types[a] or "vehicle" != scene.agent_types[b]:
        return not_applicable("RSS's structured model is for two vehicles")
    steps = window_steps(scene, crash, window)
    if len(steps) == 0:
        return not_applicable("the two agents were not both observed before first contact")
    if priority == "infer":
        priority = infer_priority(scene, crash, steps, config)
    elif priority is not None and priority not in (scene.agent_ids[a], scene.agent_ids[b]):
        raise ValueError(f"priority {priority!r} is neither agent of the crash")
    judge = _Judge(ad, scene, crash, priority, config)
    improper, demanded, judged, situations = judge.run(steps)
    if judged == 0:
        return not_applicable(f"ad-rss could not evaluate the {situations[-1]} situation")
    return _verdict(scene, crash, priority, situations[-1], improper, demanded, config)


def _verdict(
    scene: Scene,
    crash: Crash,
    priority: str | None,
    situation: str,
    improper: np.ndarray,
    demanded: np.ndarray,
    config: RssConfig,
) -> RssVerdict:
    ids = (scene.agent_ids[crash.agent_a], scene.agent_ids[crash.agent_b])
    failed = [bool(e > config.min_improper) for e in improper]
    where = situation.replace("_", " ") + (
        f" situation ({priority} with right of way)"
        if situation == INTERSECTION and priority
        else " situation (same priority)"
        if situation == INTERSECTION
        else " situation"
    )
    facts = (
        f"In the {where}, RSS demanded a proper response from {ids[0]} at {demanded[0]} and "
        f"from {ids[1]} at {demanded[1]} steps; acceleration beyond its limits: {ids[0]} "
        f"{improper[0]:.2f} m/s, {ids[1]} {improper[1]:.2f} m/s."
    )
    if failed[0] != failed[1]:
        k = int(failed[1])
        responsible = ids[k]
        words = f"{ids[k]} failed its proper response while {ids[1 - k]} complied"
    elif all(failed):
        responsible, words = "both", "both failed their proper responses"
    else:
        responsible, words = "neither", "both complied with their proper responses"
    return RssVerdict(
        True,
        responsible,
        situation,
        priority,
        (float(improper[0]), float(improper[1])),
        (int(demanded[0]), int(demanded[1])),
        f"{facts} RSS: {words}.",
    )


class _Judge:
    """Feeds both views of the pair, step by step, to two stateful ``RssCheck`` instances."""

    def __init__(self, ad, scene: Scene, crash: Crash, priority: str | None, config: RssConfig):
        self.ad, self.scene, self.config = ad, scene, config
        self.agents = (crash.agent_a, crash.agent_b)
        self.priority = priority
        self.checks = (ad.rss.core.RssCheck(), ad.rss.core.RssCheck())
        self.dynamics = _dynamics(ad, config)

    def run(self, steps: np.ndarray) -> tuple[np.ndarray, np.ndarray, int, list[str]]:
        """(E ``[2]``, demanded-response step counts ``[2]``, steps judged, situations)."""
        improper, demanded, judged, situations = np.zeros(2), np.zeros(2, int), 0, []
        for t, dt in zip(steps, hold_durations(self.scene, steps), strict=True):
            x = self.scene.states[list(self.agents), t]
            situation = classify(x[0], x[1], self.config)
            situations.append(situation)
            first, second = (self._respond(k, int(t), situation) for k in (0, 1))
            if first is None or second is None:
                continue
            judged += 1
            for k, (excess, asked) in enumerate((first, second)):
                improper[k] += excess * dt
                demanded[k] += asked
        return improper, demanded, judged, situations

    def _respond(self, k: int, t: int, situation: str) -> tuple[float, bool] | None:
        """(acceleration beyond RSS's restriction, whether a response was demanded) of agent
        ``k`` (0 = a, 1 = b) as the ego at step ``t``; None when ad-rss rejects the model."""
        ad = self.ad
        ego, other = self.agents[k], self.agents[1 - k]
        world = ad.rss.world.WorldModel()
        world.time_index = t + 1
        world.default_ego_vehicle_rss_dynamics = self.dynamics
        world.constellations.append(self._constellation(ego, other, t, situation))
        response = ad.rss.state.ProperResponse()
        if not self.checks[k].calculateProperResponse(world, response):
            return None
        x, other_x = self.scene.states[ego, t], self.scene.states[other, t]
        motion = road_frame_motion(
            x, self.scene.inputs[ego, t], road_heading(x, other_x, situation)
        )
        return _excess(ad, response, motion, self.config)

    def _constellation(self, ego: int, other: int, t: int, situation: str):
        world = self.ad.rss.world
        con = world.Constellation()
        con.ego_vehicle_rss_dynamics = self.dynamics
        con.object_rss_dynamics = self.dynamics
        geometry = _PairGeometry(self.scene, ego, other, t, situation)
        if situation == INTERSECTION:
            ids = self.scene.agent_ids
            kind = (
                world.ConstellationType.IntersectionSamePriority
                if self.priority is None
                else world.ConstellationType.IntersectionEgoHasPriority
                if self.priority == ids[ego]
                else world.ConstellationType.IntersectionObjectHasPriority
            )
            geometry.intersection(self.ad, con, kind)
        else:
            geometry.straight(self.ad, con, situation == OPPOSITE)
        return con


def road_heading(x_ego: np.ndarray, x_other: np.ndarray, situation: str) -> float:
    """Direction of the ego's road: its own heading at an intersection, else the bisector of
    the two cars' directions of travel along the shared road (the data have no lanes)."""
    if situation == INTERSECTION:
        return float(x_ego[3])
    other = float(x_other[3]) + (math.pi if situation == OPPOSITE else 0.0)
    return math.atan2(math.sin(x_ego[3]) + math.sin(other), math.cos(x_ego[3]) + math.cos(other))


def road_frame_motion(
    state: np.ndarray, control: np.ndarray, heading: float
) -> tuple[float, float, float]:
    """(longitudinal acceleration, lateral acceleration, lateral velocity), left > 0, of a
    unicycle (eq. 10) in a road frame of direction ``heading``."""
    v, delta = float(state[2]), float(state[3]) - heading
    a, w = float(control[0]), float(control[1])
    return (
        a * math.cos(delta) - v * w * math.sin(delta),
        a * math.sin(delta) + v * w * math.cos(delta),
        v * math.sin(delta),
    )


_LATERAL_AT_REST = 0.05  # m/s: slower lateral motion counts as lateral velocity 0


def _excess(
    ad, response, motion: tuple[float, float, float], config: RssConfig
) -> tuple[float, bool]:
    """Acceleration beyond the restrictions of one ProperResponse, and whether any applied.

    Lateral: while moving toward the side RSS protects, the lateral acceleration must stay below
    the restriction (braking at ≥ |lat_brake_min|); once not moving toward it, RSS's lateral
    velocity must stay 0, so any acceleration toward it counts.
    """
    none_lon = getattr(ad.rss.state.LongitudinalResponse, "None")
    none_lat = getattr(ad.rss.state.LateralResponse, "None")
    limits = response.acceleration_restrictions
    lon_acc, lat_acc, lat_vel = motion
    tol, excess, asked = config.accel_tolerance, 0.0, False
    if response.longitudinal_response != none_lon:
        asked = True
        excess += max(0.0, lon_acc - limits.longitudinal_range.maximum.mAcceleration - tol)
    for side, sign, lateral in (
        (response.lateral_response_left, 1.0, limits.lateral_left_range),
        (response.lateral_response_right, -1.0, limits.lateral_right_range),
    ):
        if side != none_lat:
            asked = True
            toward = sign * lat_vel > _LATERAL_AT_REST
            bound = lateral.maximum.mAcceleration if toward else 0.0
            excess += max(0.0, sign * lat_acc - bound - tol)
    return excess, asked


def _dynamics(ad, config: RssConfig):
    """ad-rss ``RssDynamics`` from the config (unstructured settings as ad-rss's own tests)."""
    p = ad.physics
    dyn = ad.rss.world.RssDynamics()
    lon, lat = dyn.alpha_lon, dyn.alpha_lat
    lon.accel_max, lon.brake_max = (
        p.Acceleration(config.accel_max),
        p.Acceleration(config.brake_max),
    )
    lon.brake_min = p.Acceleration(config.brake_min)
    lon.brake_min_correct = p.Acceleration(config.brake_min_correct)
    lat.accel_max, lat.brake_min = (
        p.Acceleration(config.lat_accel_max),
        p.Acceleration(config.lat_brake_min),
    )
    dyn.lateral_fluctuation_margin = p.Distance(config.lateral_fluctuation_margin)
    dyn.response_time = p.Duration(config.response_time)
    dyn.max_speed_on_acceleration = p.Speed(100.0)
    settings = dyn.unstructured_settings
    settings.pedestrian_turning_radius = p.Distance(2.0)
    settings.drive_away_max_angle = p.Angle(2.4)
    settings.vehicle_yaw_rate_change = p.AngularAcceleration(0.3)
    settings.vehicle_min_radius = p.Distance(3.5)
    settings.vehicle_trajectory_calculation_step = p.Duration(0.2)
    return dyn


_MARGIN = 1.0  # m of road beyond the boxes


class _PairGeometry:
    """The two boxes of (ego, other) at one step in the ego's road frame (s ahead, l left)."""

    def __init__(self, scene: Scene, ego: int, other: int, t: int, situation: str):
        self.x_e, self.x_o = scene.states[ego, t], scene.states[other, t]
        self.ext_e, self.ext_o = scene.extents[ego], scene.extents[other]
        self.ids = (ego, other)
        self.heading = road_heading(self.x_e, self.x_o, situation)
        c, s = math.cos(self.heading), math.sin(self.heading)
        self.axes = np.array([[c, s], [-s, c]])  # rows: ahead, left

    def box_in_frame(self, state: np.ndarray, extent: np.ndarray) -> np.ndarray:
        """Corners ``[4, 2]`` (s, l) of a box in the ego frame."""
        return (box_corners_np(state, extent) - self.x_e[:2]) @ self.axes.T

    def straight(self, ad, con, opposite: bool) -> None:
        """One straight road segment along the road heading (same or opposite direction);
        velocities are road-frame components, the oncoming car's along its own direction."""
        w = ad.rss.world
        con.constellation_type = (
            w.ConstellationType.OppositeDirection if opposite else w.ConstellationType.SameDirection
        )
        boxes = [self.box_in_frame(self.x_e, self.ext_e), self.box_in_frame(self.x_o, self.ext_o)]
        pts = np.concatenate(boxes)
        s0, s1 = pts[:, 0].min() - _MARGIN, pts[:, 0].max() + _MARGIN
        l0, l1 = pts[:, 1].min() - _MARGIN, pts[:, 1].max() + _MARGIN
        lanes = [(l0, l1, w.LaneDrivingDirection.Positive)]
        if opposite:
            mid = 0.5 * float(boxes[1][:, 1].mean())  # midline between the two centres
            ego_dir, obj_dir = w.LaneDrivingDirection.Positive, w.LaneDrivingDirection.Negative
            lanes = (
                [(l0, mid, ego_dir), (mid, l1, obj_dir)]
                if mid >= 0
                else [(l0, mid, obj_dir), (mid, l1, ego_dir)]
            )
        segment = _road_segment(ad, [(s0, s1, w.RoadSegmentType.Normal)], lanes, first_id=0)
        con.ego_vehicle_road.append(segment[0])
        (lon_e, lat_e), (lon_o, lat_o) = (self.road_velocity(x) for x in (self.x_e, self.x_o))
        con.ego_vehicle = _object(
            ad,
            self.ids[0],
            True,
            self.x_e,
            self.ext_e,
            lon_e,
            lat_e,
            _regions(ad, boxes[0], [(s0, s1)], lanes, 0),
        )
        con.object = _object(
            ad,
            self.ids[1],
            False,
            self.x_o,
            self.ext_o,
            -lon_o if opposite else lon_o,
            lat_o,
            _regions(ad, boxes[1], [(s0, s1)], lanes, 0),
        )

    def road_velocity(self, state: np.ndarray) -> tuple[float, float]:
        """(along, left) velocity components of a car in the road frame."""
        v, delta = float(state[2]), float(state[3]) - self.heading
        return v * math.cos(delta), v * math.sin(delta)

    def intersection(self, ad, con, kind) -> None:
        """Each car on its own straight road; the intersecting area is where their swept paths
        (as wide as the cars) cross."""
        con.constellation_type = kind
        ego_road, ego_regions = self._crossing_road(
            ad, self.x_e, self.ext_e, self.x_o, self.ext_o, first_id=0
        )
        obj_road, obj_regions = self._crossing_road(
            ad, self.x_o, self.ext_o, self.x_e, self.ext_e, first_id=10
        )
        for segment in ego_road:
            con.ego_vehicle_road.append(segment)
        for segment in obj_road:
            con.intersecting_road.append(segment)
        con.ego_vehicle = _object(
            ad, self.ids[0], True, self.x_e, self.ext_e, self.x_e[2], 0.0, ego_regions
        )
        con.object = _object(
            ad, self.ids[1], False, self.x_o, self.ext_o, self.x_o[2], 0.0, obj_regions
        )

    @staticmethod
    def _crossing_road(
        ad,
        x: np.ndarray,
        ext: np.ndarray,
        x_other: np.ndarray,
        ext_other: np.ndarray,
        first_id: int,
    ):
        """Road (before, intersection, after) along ``x``'s heading and the car's regions."""
        w = ad.rss.world
        e = np.array([math.cos(x[3]), math.sin(x[3])])
        n_other = np.array([-math.sin(x_other[3]), math.cos(x_other[3])])
        k, m = float(n_other @ e), abs(float(n_other @ np.array([-e[1], e[0]])))
        d0 = float(n_other @ (x[:2] - x_other[:2]))
        half = 0.5 * ext_other[1] + 0.5 * m * ext[1]
        c_in, c_out = sorted(((-half - d0) / k, (half - d0) / k))
        rear, front = -0.5 * ext[0], 0.5 * ext[0]
        s0, s1 = min(rear, c_in) - _MARGIN, max(front, c_out) + _MARGIN
        rows = [
            (s0, c_in, w.RoadSegmentType.Normal),
            (c_in, c_out, w.RoadSegmentType.Intersection),
            (c_out, s1, w.RoadSegmentType.Normal),
        ]
        width = float(ext[1]) + 2 * _MARGIN
        lanes = [(-0.5 * width, 0.5 * width, w.LaneDrivingDirection.Positive)]
        box = np.array([[front, 0.5 * ext[1]], [rear, -0.5 * ext[1]]])
        return (
            _road_segment(ad, rows, lanes, first_id),
            _regions(ad, box, [(r[0], r[1]) for r in rows], lanes, first_id),
        )


def _road_segment(ad, rows: list[tuple], lanes: list[tuple], first_id: int) -> list:
    """Road segments (one per row (s0, s1, type)), each with ``lanes`` (l0, l1, direction)."""
    w, p = ad.rss.world, ad.physics
    out = []
    for r, (s0, s1, kind) in enumerate(rows):
        segment = w.RoadSegment()
        segment.type = kind
        segment.minimum_length_before_intersecting_area = p.Distance(0.0)
        segment.minimum_length_after_intersecting_area = p.Distance(0.0)
        for c, (l0, l1, direction) in enumerate(lanes):
            lane = w.LaneSegment()
            lane.id = first_id + r * len(lanes) + c
            lane.length.minimum = lane.length.maximum = p.Distance(float(s1 - s0))
            lane.width.minimum = lane.width.maximum = p.Distance(float(l1 - l0))
            lane.driving_direction = direction
            segment.lane_segments.append(lane)
        out.append(segment)
    return out


def _regions(ad, box: np.ndarray, rows: list[tuple], lanes: list[tuple], first_id: int) -> list:
    """Occupied regions of a box (corners ``[K, 2]`` in (s, l)) over the road's lane cells."""
    p = ad.physics
    lo, hi = box.min(0), box.max(0)
    out = []
    for r, (s0, s1) in enumerate(rows):
        for c, (l0, l1, _) in enumerate(lanes):
            a0, a1 = max(lo[0], s0), min(hi[0], s1)
            b0, b1 = max(lo[1], l0), min(hi[1], l1)
            if a1 <= a0 or b1 <= b0:
                continue
            region = ad.rss.world.OccupiedRegion()
            region.segment_id = first_id + r * len(lanes) + c
            region.lon_range.minimum = p.ParametricValue((a0 - s0) / (s1 - s0))
            region.lon_range.maximum = p.ParametricValue((a1 - s0) / (s1 - s0))
            region.lat_range.minimum = p.ParametricValue((b0 - l0) / (l1 - l0))
            region.lat_range.maximum = p.ParametricValue((b1 - l0) / (l1 - l0))
            out.append(region)
    return out


def _object(
    ad,
    object_id: int,
    is_ego: bool,
    state: np.ndarray,
    extent: np.ndarray,
    lon_speed: float,
    lat_speed: float,
    regions: list,
):
    """An ad-rss ``Object``: structured velocity (lon ≥ 0) and its unstructured state."""
    w, p = ad.rss.world, ad.physics
    obj = w.Object()
    obj.object_id = int(object_id)
    obj.object_type = w.ObjectType.EgoVehicle if is_ego else w.ObjectType.OtherVehicle
    lon = max(0.0, float(lon_speed))
    obj.velocity.speed_lon_min = obj.velocity.speed_lon_max = p.Speed(lon)
    obj.velocity.speed_lat_min = obj.velocity.speed_lat_max = p.Speed(float(lat_speed))
    for region in regions:
        obj.occupied_regions.append(region)
    st = obj.state
    st.yaw = p.Angle(float(math.remainder(float(state[3]), 2 * math.pi)))
    st.steering_angle = p.Angle(0.0)
    st.yaw_rate = p.AngularVelocity(0.0)
    st.dimension.length, st.dimension.width = (
        p.Distance(float(extent[0])),
        p.Distance(float(extent[1])),
    )
    st.center_point.x, st.center_point.y = p.Distance(float(state[0])), p.Distance(float(state[1]))
    speed = abs(float(state[2]))
    st.speed_range.minimum = st.speed_range.maximum = p.Speed(speed)
    return obj
