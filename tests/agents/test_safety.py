"""racbf.SafetyFilter, the filter as a component: the same inputs as the closed loop's filter
give its input; custom rows join the same QP; shapes and bad input are refused in one line."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
import torch

import racbf
from racbf.agents.base import EgoObservation
from racbf.agents.filtered import FilteredEgo
from racbf.agents.row_sources import AffineRows, ChordRows, PairRows, RoadRowSource, StepContext
from racbf.barrier import pairwise_barrier
from racbf.constraints import InputBounds
from racbf.control.filter import FilterConfig
from racbf.control.filter import SafetyFilter as QPFilter
from racbf.control.road import RoadConfig
from racbf.data.scene import Scene, SceneMap
from racbf.dynamics import step as unicycle_step
from racbf.errors import RacbfError

CAR = np.array([4.5, 1.9])
EGO = np.array([0.0, 0.0, 15.0, 0.0])
# ahead in the lane, beside-ahead in the next lane (nearly parallel: a kink row), oncoming
OTHERS = np.array([[22.0, 0.3, 6.0, 0.02], [8.0, 3.6, 14.0, 1e-3], [60.0, -3.5, 12.0, math.pi]])
SIZES = np.tile(CAR, (3, 1))
ROAD = [np.array([[-50.0, -5.5], [200.0, -5.5], [200.0, 5.5], [-50.0, 5.5]])]


def qp_filter(config, ego, others, u_des, road=None):
    """The closed loop's filter on torch tensors, neighbours as its slots."""
    t = lambda a: torch.as_tensor(np.asarray(a, dtype=np.float64))
    n = len(others)
    return QPFilter(config)(
        t(ego)[None],
        t(CAR)[None],
        t(others)[None],
        t(np.tile(CAR, (n, 1)))[None],
        torch.ones(1, n, dtype=torch.bool),
        t(u_des)[None],
        None,
        road,
    )


def test_the_default_is_the_even_split():
    f = racbf.SafetyFilter()
    assert f.config == FilterConfig() and f.config.mode == "even_split"
    out = f.step(EGO, CAR, OTHERS, SIZES, [2.0, 0.1])
    assert np.array_equal(out.gamma, np.zeros(3))


@pytest.mark.parametrize("mode", ["even_split", "worst_case", "none"])
def test_step_equals_the_closed_loop_filter(mode):
    u_des = np.array([3.0, 0.2])
    out = racbf.SafetyFilter(mode=mode).step(EGO, CAR, OTHERS, SIZES, u_des)
    ref = qp_filter(FilterConfig(mode=mode), EGO, OTHERS, u_des)
    np.testing.assert_allclose(out.u, ref.u[0].numpy(), atol=1e-9)
    np.testing.assert_allclose(out.constraint, ref.constraint[0].numpy(), atol=1e-9)
    slack = 0.0 if mode == "none" else float(ref.slack.sum())
    assert out.slack == pytest.approx(slack, abs=1e-9)
    h = [float(pairwise_barrier(*map(torch.as_tensor, (EGO, o, CAR, CAR)))) for o in OTHERS]
    np.testing.assert_allclose(out.h, h, atol=1e-9)
    assert out.intervened == bool(np.abs(out.u - u_des).max() > 1e-6)
    if mode != "none":
        assert out.intervened and out.u[0] < 0  # the car ahead at 6 m/s makes it brake


def test_overrides_reach_the_filter():
    u_des = np.array([3.0, 0.0])
    out = racbf.SafetyFilter(alpha=2.0, mode="worst_case").step(EGO, CAR, OTHERS, SIZES, u_des)
    ref = qp_filter(FilterConfig(alpha=2.0, mode="worst_case"), EGO, OTHERS, u_des)
    np.testing.assert_allclose(out.u, ref.u[0].numpy(), atol=1e-9)


def test_a_slow_ego_gets_the_brake_floor():
    """At 0.3 m/s and dt = 0.1 s the hardest braking is −3 m/s² (it stops, it does not reverse),
    like the closed-loop ego's box."""
    ego = np.array([0.0, 0.0, 0.3, 0.0])
    wall = np.array([[5.2, 0.0, 0.0, 0.0]])  # a stopped car just ahead
    out = racbf.SafetyFilter().step(ego, CAR, wall, CAR[None], [-9.0, 0.0])
    assert out.u[0] == pytest.approx(-3.0)
    floored = FilterConfig(bounds=InputBounds(accel=(-3.0, 9.0)))
    np.testing.assert_allclose(out.u, qp_filter(floored, ego, wall, [-9.0, 0.0]).u[0], atol=1e-9)
    half = racbf.SafetyFilter(dt=0.05).step(ego, CAR, wall, CAR[None], [-9.0, 0.0])
    assert half.u[0] == pytest.approx(-6.0)


def test_brake_floors_of_many_egos_are_each_ones_brake_floor():
    from racbf.dynamics import brake_floor, brake_floors

    speeds = np.array([-2.0, 0.0, 0.3, 12.5, 1e-9])
    floors = brake_floors(speeds, 0.1)
    assert floors.tolist() == [brake_floor(v, 0.1) for v in speeds]
    np.testing.assert_allclose(floors, [0.0, 0.0, -3.0, -125.0, -1e-8])
    # a batch with slow and fast egos: each slow ego gets its own floor
    egos = np.array([[0.0, 0.0, 0.3, 0.0], [0.0, 10.0, 12.0, 0.0]])
    walls = np.array([[[5.2, 0.0, 0.0, 0.0]], [[5.2, 10.0, 0.0, 0.0]]])
    out = racbf.SafetyFilter().step_many(
        egos, np.stack([CAR, CAR]), walls, np.stack([CAR[None], CAR[None]]), [[-9.0, 0.0]] * 2
    )
    assert out.u[0, 0] == pytest.approx(-3.0)
    assert out.u[1, 0] == pytest.approx(-9.0)


def test_road_and_chord_rows_equal_the_filtered_ego():
    """The closed-loop ego of a scene with a map and a turning neighbour (its chord row) and
    the component on the same states give the same input."""
    steps, dt, rate = 6, 0.1, -0.4  # the neighbour turns right, toward the ego's lane
    t = np.arange(steps) * dt
    ego = np.stack([15.0 * t, np.full(steps, -1.5), np.full(steps, 15.0), np.zeros(steps)], -1)
    turning = np.stack(
        [25.0 + 8.0 * t, np.full(steps, 2.0), np.full(steps, 8.0), 0.3 + rate * t], -1
    )
    scene = Scene(
        "loop",
        dt,
        t,
        ["ego", "car"],
        ["vehicle", "vehicle"],
        np.tile(CAR, (2, 1)),
        np.stack([ego, turning]),
        np.zeros((2, steps, 2)),
        np.ones((2, steps), bool),
        SceneMap(drivable_areas=ROAD),
    )
    k = steps - 1
    u_des = np.array([2.0, 0.3])
    config = FilterConfig(road=RoadConfig(follow_route=False))
    obs = EgoObservation(
        k * dt, k, dt, ego[k], CAR, ("car",), turning[k : k + 1], CAR[None], u_des, None, scene
    )  # type: ignore[arg-type]
    expected = FilteredEgo(config)(obs)
    f = racbf.SafetyFilter(config=config)
    road = racbf.Road.from_scene(scene)
    out = f.step(
        ego[k], CAR, turning[k : k + 1], CAR[None], u_des, others_yaw_rate=[rate], road=road
    )
    np.testing.assert_allclose(out.u, expected.u, atol=1e-9)
    assert out.slack == pytest.approx(expected.slack, abs=1e-9)
    # the chord row changed the answer (it is not the tangent's row alone)
    alone = f.step(ego[k], CAR, turning[k : k + 1], CAR[None], u_des, road=road)
    assert np.abs(alone.u - out.u).max() > 1e-3


def test_road_from_polygons_gives_the_road_rows():
    """An ego at 20 m/s heading 0.3 rad toward the edge 2 m away is turned back by the road
    rows alone (no neighbour)."""
    f = racbf.SafetyFilter()
    ego = np.array([0.0, 3.0, 20.0, 0.3])
    road = racbf.Road.from_polygons(ROAD)
    none = np.zeros((0, 4)), np.zeros((0, 2))
    free = f.step(ego, CAR, *none, [0.0, 0.0])
    assert not free.intervened
    held = f.step(ego, CAR, *none, [0.0, 0.0], road=road)
    assert held.intervened and held.u[1] < -0.1  # steers right, away from the edge at y = 5.5
    rows = road.rows(ego[None], CAR[None], f.config.barrier.horizon, f.config.road)
    value = (rows.lg[0] @ held.u + rows.offset[0])[rows.mask[0]]
    assert value.min() >= -1e-9  # every road row holds at u


class Wall:
    """A wall across the lane at x = ``x_wall``: h = d − v|v|/(2b) − τv, d the distance of the
    ego's front to the wall less ``margin``. Braking at b stops the car before the wall; the
    reaction term τv keeps ∂h/∂v ≠ 0 at rest, so the row still bounds a there (without it a
    car at rest may accelerate freely for one step). ḣ = −v cos θ − (|v|/b + τ) a, the row
    ḣ + α h ≥ 0."""

    def __init__(self, x_wall, brake=6.0, margin=0.5, alpha=1.0, reaction=0.1):
        self.x_wall, self.brake, self.margin = x_wall, brake, margin
        self.alpha, self.reaction = alpha, reaction

    def __call__(self, context: StepContext) -> AffineRows:
        x, v, theta = (context.ego_state[:, k] for k in (0, 2, 3))
        d = self.x_wall - x - 0.5 * context.ego_extent[:, 0] - self.margin
        h = d - v * np.abs(v) / (2 * self.brake) - self.reaction * v
        dh_dv = -(np.abs(v) / self.brake + self.reaction)
        lg = np.stack([dh_dv, np.zeros_like(v)], -1)[:, None]
        offset = (-v * np.cos(theta) + self.alpha * h)[:, None]
        return AffineRows(lg, offset, np.ones(offset.shape, bool))


def test_a_custom_row_source_stops_the_ego_before_a_wall():
    """Full throttle at 20 m/s toward a wall 40 m ahead, 10 Hz, unicycle steps: the filter
    with the wall's rows stops the car before it; without them it hits the wall."""
    front = 0.5 * CAR[0]
    for sources, stops in (([PairRows(), Wall(40.0)], True), ([PairRows()], False)):
        f = racbf.SafetyFilter(row_sources=sources)
        x = torch.tensor([0.0, 0.0, 20.0, 0.0], dtype=torch.float64)
        gaps = []
        for _ in range(150):
            out = f.step(x.numpy(), CAR, np.zeros((0, 4)), np.zeros((0, 2)), [9.0, 0.0])
            x = unicycle_step(x, torch.as_tensor(out.u), 0.1)
            gaps.append(40.0 - float(x[0]) - front)
        if stops:
            # it stops (asymptotically) at the wall's margin of 0.5 m, never past it
            assert min(gaps) > 0.0 and gaps[-1] < 1.0 and abs(float(x[2])) < 1e-3
        else:
            assert min(gaps) < 0.0


def test_step_many_equals_step_per_ego_with_padding():
    f = racbf.SafetyFilter(mode="worst_case")
    egos = np.array([EGO, [5.0, 3.5, 10.0, 0.05], [0.0, 0.0, 0.4, 0.0]])
    u_des = np.array([[3.0, 0.2], [1.0, -0.1], [-9.0, 0.0]])
    others = np.full((3, 3, 4), np.nan)  # padding slots hold anything
    sizes = np.full((3, 3, 2), np.nan)
    mask = np.zeros((3, 3), bool)
    counts = (3, 1, 0)
    for b, n in enumerate(counts):
        others[b, :n], sizes[b, :n], mask[b, :n] = OTHERS[:n], SIZES[:n], True
    road = racbf.Road.from_polygons(ROAD)
    many = f.step_many(egos, np.tile(CAR, (3, 1)), others, sizes, u_des, mask=mask, road=road)
    assert many.u.shape == (3, 2) and many.h.shape == many.constraint.shape == (3, 3)
    assert many.slack.shape == many.intervened.shape == (3,)
    for b, n in enumerate(counts):
        one = f.step(egos[b], CAR, OTHERS[:n], SIZES[:n], u_des[b], road=road)
        np.testing.assert_allclose(many.u[b], one.u, atol=1e-9)
        np.testing.assert_allclose(many.constraint[b, :n], one.constraint, atol=1e-9)
        assert np.isinf(many.constraint[b, n:]).all() and np.isinf(many.h[b, n:]).all()
        assert many.slack[b] == pytest.approx(one.slack, abs=1e-9)


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="unknown filter settings"):
        racbf.SafetyFilter(alhpa=1.0)
    with pytest.raises(ValueError, match="needs a γ model"):
        racbf.SafetyFilter(mode="learned")
    with pytest.raises(ValueError, match="dt must be"):
        racbf.SafetyFilter(dt=0.0)
    bad = lambda context: AffineRows(np.zeros((1, 1, 2)), np.zeros((1, 2)), np.ones((1, 1)))
    with pytest.raises(ValueError, match="row source .* must return"):
        racbf.SafetyFilter(row_sources=[bad]).step(EGO, CAR, OTHERS, SIZES, [0.0, 0.0])


def test_the_built_in_sources_are_row_sources():
    for source in (PairRows(), RoadRowSource(), ChordRows(), Wall(10.0)):
        assert isinstance(source, racbf.RowSource)


@pytest.fixture(scope="module")
def export_folder(tmp_path_factory):
    """A run folder with a seeded random state-only γ (lane features on) and its export."""
    from racbf.learn.config import TrainConfig
    from racbf.pipelines.export import export_model
    from tests.learn.test_export import seeded_run

    root = tmp_path_factory.mktemp("gamma")
    run = seeded_run(root / "run", TrainConfig())
    export_model(run, root / "export")
    return run, root / "export"


def no_lane_features(ego: np.ndarray, other: np.ndarray, scale: float = 10.0) -> np.ndarray:
    """The 16 feature columns of the pair (ego, other) with no lane known, written out: the
    paper's relative state, then 'found' 0, lane heading = own heading, offsets 0."""
    c, s = math.cos(ego[3]), math.sin(ego[3])
    gap = other[:2] - ego[:2]
    along, across = (c * gap[0] + s * gap[1]) / scale, (-s * gap[0] + c * gap[1]) / scale
    dtheta = other[3] - ego[3]
    state = [ego[2] / scale, along, across, other[2] / scale, math.sin(dtheta), math.cos(dtheta)]
    lanes = [0.0, 0.0, 1.0, 0.0, along, across, 0.0, 0.0, math.sin(dtheta), math.cos(dtheta)]
    return np.array(state + lanes)


def test_load_gives_the_learned_gamma_of_an_export(export_folder):
    run, export = export_folder
    f = racbf.SafetyFilter.load(export)
    assert f.config.mode == "learned"
    u_des = np.array([2.0, 0.1])
    out = f.step(EGO, CAR, OTHERS, SIZES, u_des)
    model = racbf.load_gamma_model(export)
    f_i = np.stack([no_lane_features(EGO, o) for o in OTHERS])
    f_j = np.stack([no_lane_features(o, EGO) for o in OTHERS])
    expected, _ = model(f_i, f_j)
    np.testing.assert_allclose(out.gamma, expected, atol=1e-6)
    assert np.abs(out.gamma).max() > 1e-2  # a real γ, not the even split
    t = lambda a: torch.as_tensor(np.asarray(a, dtype=np.float64))
    ref = QPFilter(f.config)(
        t(EGO)[None],
        t(CAR)[None],
        t(OTHERS)[None],
        t(SIZES)[None],
        torch.ones(1, 3, dtype=torch.bool),
        t(u_des)[None],
        t(out.gamma)[None],
    )
    np.testing.assert_allclose(out.u, ref.u[0].numpy(), atol=1e-9)
    # the training run gives the same γ (torch), up to float32 rounding
    from_run = racbf.SafetyFilter.load(run).step(EGO, CAR, OTHERS, SIZES, u_des)
    np.testing.assert_allclose(from_run.gamma, out.gamma, atol=1e-4)
    # overrides still apply; the mode stays learned
    assert racbf.SafetyFilter.load(export, alpha=1.0).config.alpha == 1.0


def test_load_takes_the_filter_settings_the_model_was_exported_with(export_folder, tmp_path):
    from racbf.config import config_from_mapping
    from racbf.learn.config import load_train_config
    from racbf.pipelines.export import ExportConfig, export_model

    run, export = export_folder
    train = load_train_config(run / "config.yaml")
    manifest = json.loads((export / "model.json").read_text())
    written = config_from_mapping(FilterConfig, manifest["filter"], "model.json")
    f = racbf.SafetyFilter.load(export)
    assert f.config == written
    assert (f.config.alpha, f.config.barrier) == (train.loss.alpha, train.barrier)
    assert f.config.cost == "acceleration"  # the export's default, not FilterConfig()'s
    # a run folder gives the settings its default export writes
    assert racbf.SafetyFilter.load(run).config == written
    # an export made with other settings hands them on, overrides on top
    other = ExportConfig(filter=FilterConfig(cost="input", slack_penalty=50.0, kink_margin=0.1))
    export_model(run, tmp_path / "other", other)
    g = racbf.SafetyFilter.load(tmp_path / "other", keep_braking=False)
    assert (g.config.cost, g.config.slack_penalty, g.config.kink_margin) == ("input", 50.0, 0.1)
    assert g.config.keep_braking is False and g.config.mode == "learned"
    assert g.config.alpha == train.loss.alpha


def test_load_refuses_a_folder_that_is_no_model(tmp_path):
    with pytest.raises(RacbfError, match="neither an export"):
        racbf.SafetyFilter.load(tmp_path)


def test_import_racbf_imports_no_torch_for_the_filter_names():
    script = (
        "import sys, racbf\n"
        "assert {'SafetyFilter', 'FilterStep', 'Road', 'RowSource'} <= set(racbf.__all__)\n"
        "assert 'torch' not in sys.modules\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=120, check=False
    )
    assert done.returncode == 0, done.stderr


def test_pair_values_are_numpys_scatter():
    """h and the even share of a row table's first rows, against the numpy expressions."""
    from racbf.agents.step_kernel import pair_values

    rng = np.random.default_rng(3)
    b = np.array([0, 0, 1, 2, 2, 2, 1], dtype=np.int64)
    n = np.array([0, 3, 1, 0, 2, 3, 2], dtype=np.int64)
    packed = rng.normal(size=(9, 10)) * 7.0
    alpha = 2.7
    h, share = pair_values(b, n, packed, 7, alpha, (3, 4))
    want_h, want_share = np.full((3, 4), np.inf), np.full((3, 4), np.inf)
    want_h[b, n] = packed[:7, 0]
    want_share[b, n] = 0.5 * (alpha * packed[:7, 0] + packed[:7, 9])
    np.testing.assert_array_equal(h, want_h)
    np.testing.assert_array_equal(share, want_share)
