"""Compiling the numba kernels ahead of their first use, in a background process.

numba compiles :mod:`racbf.barrier_kernel`, :mod:`racbf.control.fast_qp` and
:mod:`racbf.control.road_kernel` on their first call and keeps the machine code in its on-disk
cache (``cache=True``, written atomically). On a fresh copy of the code that first call costs
about 40 s of one CPU (measured on the 2-core machine: barrier kernel 9 + 2 s, QP 14 s, road
rows 16 s), paid by the first process that needs each kernel and again by
every Ray worker that starts before the cache is written. ``racbf demo`` and ``racbf evaluate``
run inside :func:`background_warmup`: this module, run as a script, calls every kernel once on a
tiny input while the command does its first, single-threaded work (simulating or loading scenes),
so the processes that follow load the kernels from the cache. Nothing waits for it and nothing
depends on it: a process that calls a kernel before the cache holds it compiles it itself, with
identical results. With a warm cache the script only loads the kernels (a few seconds of one CPU).
"""

from __future__ import annotations

import contextlib
import subprocess
import sys
from collections.abc import Iterator

import numpy as np


def warm_kernels() -> None:
    """Call each compiled kernel once with the argument types the library passes them (float64
    arrays, Python ints and floats): the barrier kernel's serial and threaded loops, the
    filter's row groups, the QP, the route kernels of the nominal driver and the log replay,
    the road-boundary rows, the yaw rates of the chord neighbours, the recorder's inputs and the
    control filter's values per neighbour slot."""
    from racbf.agents import route_kernel
    from racbf.agents.nominal import NominalConfig, idm_accelerations
    from racbf.agents.prediction import median_turns, with_chord_neighbours
    from racbf.barrier import BarrierConfig
    from racbf.barrier_kernel import PARALLEL_MIN_PAIRS, barrier_terms_packed
    from racbf.control import fast_qp
    from racbf.control.filter import FilterConfig
    from racbf.control.road import RoadConfig, road_rows, segment_joints
    from racbf.control.rows import AffineRows, row_groups, row_table, slot_values, stacked_rows
    from racbf.data.recording import AgentStates, SceneRecorder, finite_difference_inputs
    from racbf.sim import overlap_kernel, path_kernel

    config, nominal = BarrierConfig(), NominalConfig(extra_accel=0.0)
    for pairs in (1, PARALLEL_MIN_PAIRS):  # below the threshold serial, at it threaded
        xi = np.tile([0.0, 0.0, 0.0, 10.0], (pairs, 1))
        xj = np.tile([20.0, 0.0, 0.0, 5.0], (pairs, 1))
        extent = np.tile([4.5, 1.9], (pairs, 1))
        barrier_terms_packed(
            xi,
            xj,
            extent,
            extent,
            config.num_samples - 1,
            config.dt,
            config.d_min,
            config.softmin_kappa,
            config.saturation,
        )
    # the filter's row groups (their input check and the kink rows' fix-up): one pair at a kink
    ego, other, box = (
        np.array([[0.0, 0.0, 10.0, 0.0]]),
        np.array([[[20.0, 1.0, 5.0, 0.0]]]),
        extent[:1],
    )
    row_groups(ego, box, other, box[:, None], np.ones((1, 1), bool), FilterConfig(), None)
    table = row_table(ego, box, other, box[:, None], np.ones((1, 1), bool), FilterConfig(), None)
    road_part = AffineRows(np.zeros((1, 1, 2)), np.zeros((1, 1)), np.ones((1, 1), bool), None, 2.0)
    stacked_rows(table, (1, 1), [road_part])
    a = np.array([[[1.0, 0.5], [-0.2, 1.0]]])
    fast_qp.solve_batch(
        np.zeros((1, 2)),
        a,
        np.array([[-1.0, 0.5]]),
        np.ones((1, 2), bool),
        np.array([-9.0, -0.5]),
        np.array([3.0, 0.5]),
        1.0e3,
    )
    # a square road (its corners convex) around one ego, along one arc and two candidates
    square = np.array([[-50.0, -6.0], [50.0, -6.0], [50.0, 6.0], [-50.0, 6.0]])
    segments = np.stack((square, np.roll(square, -1, 0)), 1)
    ego, box = np.array([[0.0, -3.0, 10.0, 0.0]]), np.array([[4.5, 1.9]])
    for curvature in (None, np.array([[0.0, 0.01]])):
        road_rows(ego, box, segments, 2.0, 3.0, RoadConfig(), curvature, segment_joints(segments))
    points = np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 5.0]])
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    offsets = np.array([0, 3], dtype=np.int64)
    route_kernel.project_points(points, arc, np.zeros((1, 2)))
    route_kernel.path_poses(points, arc, offsets, np.zeros(1))
    others = np.array([[12.0, 0.5, 5.0, 0.0], [3.0, 0.0, 5.0, 0.0]])
    boxes, box_offsets = path_kernel.chunk_boxes(points, offsets)
    row, agent, s, lateral, _, _ = path_kernel.project_near(
        points,
        arc,
        offsets,
        boxes,
        box_offsets,
        np.zeros(1, dtype=np.int64),
        np.zeros((1, 2)),
        others,
        90.0,
    )
    path_kernel.project_leaders(
        points,
        arc,
        offsets,
        boxes,
        box_offsets,
        np.zeros(1, dtype=np.int64),
        np.zeros((1, 2)),
        others,
        90.0,
        np.zeros(1),
        np.ones(1),
        np.ones(2),
        80.0,
    )
    extent = np.array([4.5, 1.9])
    overlap_kernel.first_overlap(np.zeros(4), extent, others, np.tile(extent, (2, 1)))
    ones = np.ones(len(row))
    route_kernel.nearest_leaders(
        1,
        row,
        agent,
        s,
        lateral,
        ones,
        ones,
        np.zeros(1),
        np.ones((1, 2)),
        others,
        np.ones((2, 2)),
        80.0,
        0.3,
    )
    route_kernel.point_at(points, arc, 5.0)
    route_kernel.preview_minimum(arc, arc.copy(), 0.0, 10.0, 6.0)
    idm_accelerations(np.ones(1), np.ones(1), np.ones(1, bool), np.ones(1), np.ones(1), nominal)
    # the yaw rates of the chord neighbours: one agent over four steps
    headings = np.zeros((1, 4, 4))
    median_turns(headings, np.ones((1, 4), bool), np.zeros(1, np.int64), 0, 3, np.zeros(1))
    with_chord_neighbours(np.zeros((1, 4)), np.ones((1, 2)), np.ones(1), 1.0, 0.05)
    # the recorder's inputs and the control filter's values per neighbour slot
    finite_difference_inputs(headings, np.ones((1, 4), bool), 0.1)
    recorder = SceneRecorder("warm-up", 0.1, 3, None)
    recorder.record(0, AgentStates(("a",), ("vehicle",), np.ones((1, 2)), np.zeros((1, 4))))
    recorder.scene(0)
    slot_values(
        np.zeros((1, 1, 1, 2)),
        np.zeros((1, 1, 1)),
        np.ones((1, 1, 1), bool),
        np.ones((1, 1), bool),
        np.zeros((1, 2)),
        np.zeros((1, 2)),
    )
    _warm_closed_loop(points, others)
    _warm_component()


def _warm_closed_loop(points: np.ndarray, others: np.ndarray) -> None:
    """The closed loop's own passes: the backup arcs along a route, the neighbour search, the
    road rows' padding and violation, the threaded QP of a large batch and the log replay's
    step over its drivers."""
    from racbf.agents.nominal import NominalConfig, idm_parameters
    from racbf.control import fast_qp
    from racbf.control.filter_kernel import masked, total_violation
    from racbf.control.road import RoadConfig, backup_arcs
    from racbf.data.route import Route
    from racbf.sim import replay_kernel
    from racbf.sim.neighbour_kernel import nearest_within

    ego = np.array([[1.0, 0.5, 10.0, 0.0]])
    backup_arcs(Route(points, np.full(len(points), 10.0)), ego, 1.0, RoadConfig())
    nearest_within(others, ego[0], 30.0)
    lg, offset, used = np.zeros((1, 3, 2)), np.zeros((1, 3)), np.ones((1, 3), bool)
    total_violation(masked(lg, used), masked(offset, used), used, np.zeros((1, 2)))
    batch = 2 * fast_qp.CHUNK
    fast_qp.solve_batch(
        np.zeros((batch, 2)),
        np.ones((batch, 1, 2)),
        np.ones((batch, 1)),
        np.ones((batch, 1), bool),
        np.array([-9.0, -0.5]),
        np.array([3.0, 0.5]),
        1.0e3,
    )
    drivers, flags = np.zeros((2, 4)), np.zeros(2, bool)
    moving = replay_kernel.moving_drivers(flags.copy(), flags.copy(), np.zeros(2), 0.1)
    v = replay_kernel.moving_inputs(
        moving, drivers, np.zeros(2), np.ones((2, 2)), np.zeros(2), np.ones(2), 0.3
    )[4]
    acc, state = np.zeros(len(moving)), (np.zeros(2), np.zeros(2), flags.copy(), np.ones(2))
    replay_kernel.advance(moving, acc, v, *state, 0.1, 0.01, -8.0)
    pair = np.zeros(1, np.int64)
    replay_kernel.drive(
        (pair, pair, np.zeros(1), np.zeros(1), np.zeros(1), np.ones(1)),
        (np.zeros(len(moving)), np.ones((len(moving), 2)), drivers, np.ones((2, 2)), 80.0, 0.3),
        idm_parameters(NominalConfig(extra_accel=0.0)),
        moving,
        v,
        np.ones(len(moving)),
        *state,
        0.1,
        0.01,
        -8.0,
    )
    replay_kernel.present_agents(
        np.zeros((3, 4)), np.ones(3, bool), np.arange(2), flags, flags, drivers, 0
    )
    replay_kernel.log_agents(
        np.zeros((3, 2, 4)),
        np.ones((3, 2), bool),
        0,
        0.5,
        False,
        np.arange(2),
        flags,
        flags,
        drivers,
        0,
    )


def _warm_component() -> None:
    """One step of :class:`racbf.SafetyFilter` with a neighbour and a road (its input checks,
    its rows' checks and the scatter of h)."""
    from racbf.agents.road import Road
    from racbf.agents.safety import SafetyFilter

    road = Road.from_polygons([np.array([[-50.0, -6.0], [50.0, -6.0], [50.0, 6.0], [-50.0, 6.0]])])
    car = np.array([4.5, 1.9])
    SafetyFilter().step(
        np.array([0.0, 0.0, 10.0, 0.0]),
        car,
        np.array([[15.0, 0.5, 5.0, 0.0]]),
        car[None],
        np.zeros(2),
        others_yaw_rate=np.zeros(1),
        road=road,
    )


@contextlib.contextmanager
def background_warmup() -> Iterator[subprocess.Popen | None]:
    """Run :func:`warm_kernels` in a child process (``python -m racbf.pipelines.warmup``, output
    discarded) while the body runs; the child is stopped if it is still running at the end.
    Yields the child, or None where it could not be started (the body runs all the same)."""
    try:
        child = subprocess.Popen(
            [sys.executable, "-m", "racbf.pipelines.warmup"],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
    except OSError:
        child = None
    try:
        yield child
    finally:
        if child is not None and child.poll() is None:
            child.kill()
            child.wait()


if __name__ == "__main__":
    warm_kernels()
