"""Closed-loop rollouts of the ego under a policy (paper Sec. V-C).

Every step (10 Hz) the rollout observes the traffic, computes the human-like desired input
u_des (:mod:`racbf.agents.nominal`), calls ``policy(obs) -> PolicyOutput`` with an
:class:`~racbf.agents.base.EgoObservation`, moves the ego with the unicycle model
(:func:`racbf.dynamics.step`, eq. 10) and then lets the traffic react and move.
:func:`run_scenarios` runs many rollouts, serially or on Ray, with identical results for a
fixed seed; :func:`run_grid` runs them for several policies in one queue.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from racbf.agents.base import EgoObservation, Policy, PolicyFactory, PolicyOutput
from racbf.agents.nominal import NominalConfig, nominal_input
from racbf.agents.timing import StageTimer
from racbf.config import validate_finite
from racbf.data.parallel import ray_map
from racbf.data.recording import AgentStates, SceneRecorder
from racbf.data.scene import Scene
from racbf.dynamics import StepOne
from racbf.geometry import box_signed_distance
from racbf.sim import overlap_kernel
from racbf.sim.agents import EGO_ID
from racbf.sim.metrics import drivable_area, off_road_flags
from racbf.sim.neighbour_kernel import nearest_within
from racbf.sim.scenarios import ScenarioSpec, World, build_world


@dataclass(frozen=True)
class RolloutConfig:
    """Rollout settings.

    Attributes:
        neighbour_radius: agents within this distance of the ego are given to the controller, m.
        stop_on_collision: end the rollout at the ego's first collision (default: keep going).
        duration_s, dt: horizon and step of logged scenes (a spec carries its own).
        log_speed_limit: the ego's speed limit on a logged scene (None: its top logged speed).
    """

    neighbour_radius: float = 60.0
    stop_on_collision: bool = False
    duration_s: float = 10.0
    dt: float = 0.1
    log_speed_limit: float | None = None

    def __post_init__(self) -> None:
        validate_finite(self)


@dataclass(frozen=True)
class RolloutResult:
    """One rollout of T control steps (T + 1 recorded states).

    Attributes:
        scenario_id, kind: the scenario's names.
        dt: step, s; times: ``[T+1]`` s.
        ego_states: ``[T+1, 4]``; ego_extent: ``[2]``.
        ego_inputs: ``[T, 2]`` applied u; desired_inputs: ``[T, 2]`` u_des.
        neighbour_ids, neighbour_states ``[N_t, 4]``, neighbour_extents ``[N_t, 2]``: per step,
            what the controller was given (T entries).
        collided: the ego's box overlapped another box; collision_time (s) and collision_with
            (agent id) of the first overlap, else None.
        starts_in_collision: the ego's box overlaps another box already at t = 0 (a logged
            ego placed over another car's box: the same for every policy, so such a scenario
            is left out of the collision rates, :mod:`racbf.sim.metrics`).
        off_road: ``[T+1]`` the ego's box not inside the drivable area (all False without map).
        has_map: whether off_road could be judged.
        slack: ``[T]`` the policy's reported slack (0 for an unfiltered policy).
        intervention: ``[T]`` ‖u − u_des‖.
        outputs: the policy's outputs (T entries).
        scene: the recorded scene of the whole rollout, the ego as agent ``"ego"``.
    """

    scenario_id: str
    kind: str
    dt: float
    times: np.ndarray
    ego_states: np.ndarray
    ego_extent: np.ndarray
    ego_inputs: np.ndarray
    desired_inputs: np.ndarray
    neighbour_ids: tuple[tuple[str, ...], ...]
    neighbour_states: tuple[np.ndarray, ...]
    neighbour_extents: tuple[np.ndarray, ...]
    collided: bool
    collision_time: float | None
    collision_with: str | None
    off_road: np.ndarray
    has_map: bool
    slack: np.ndarray
    intervention: np.ndarray
    outputs: tuple[PolicyOutput, ...]
    scene: Scene
    starts_in_collision: bool = False


def _neighbours(ego: np.ndarray, agents: AgentStates, radius: float) -> np.ndarray:
    """The agents within ``radius`` of the ego, nearest first (:mod:`racbf.sim.neighbour_kernel`)."""
    return nearest_within(agents.states, ego, radius)


def first_overlap(
    ego: np.ndarray, extent: np.ndarray, states: np.ndarray, extents: np.ndarray
) -> int | None:
    """Index of the first box in ``states [N, 4]`` overlapping the ego's box, else None: by the
    separating-axis test (:func:`racbf.sim.overlap_kernel.first_overlap`) where every box is
    apart or overlapping by more than its margin, else by the exact test
    (:func:`racbf.geometry.box_signed_distance` < 0)."""
    if len(states) == 0:
        return None
    decided = overlap_kernel.first_overlap(ego, extent, states, extents)
    if decided != overlap_kernel.UNDECIDED:
        return None if decided < 0 else decided
    reach = 0.5 * (np.hypot(*extent) + np.hypot(extents[:, 0], extents[:, 1]))
    close = np.flatnonzero(np.linalg.norm(states[:, :2] - ego[:2], axis=1) < reach)
    if len(close) == 0:
        return None
    t = torch.as_tensor
    sd = box_signed_distance(
        t(ego[:2])[None],
        t(ego[3:4]),
        t(extent)[None],
        t(states[close, :2]),
        t(states[close, 3]),
        t(extents[close]),
    )
    hit = np.flatnonzero(sd.numpy() < 0.0)
    return int(close[hit[0]]) if len(hit) else None


_EGO_IDS, _EGO_TYPES = (EGO_ID,), ("vehicle",)  # the ego's ids and types in the recording


@dataclass
class _Log:
    """Per-step records of a rollout in progress."""

    ego: list[np.ndarray] = field(default_factory=list)
    inputs: list[np.ndarray] = field(default_factory=list)
    desired: list[np.ndarray] = field(default_factory=list)
    ids: list[tuple[str, ...]] = field(default_factory=list)
    states: list[np.ndarray] = field(default_factory=list)
    extents: list[np.ndarray] = field(default_factory=list)
    slack: list[float] = field(default_factory=list)
    outputs: list[PolicyOutput] = field(default_factory=list)
    collision: tuple[float, str] | None = None


def _observe(
    world: World,
    recorder: SceneRecorder,
    log: _Log,
    k: int,
    ego: np.ndarray,
    config: RolloutConfig,
    timer: StageTimer | None = None,
) -> tuple[AgentStates, np.ndarray]:
    """Record step k, check for a collision; returns the agents and the neighbour indices."""
    agents = world.traffic.agents()
    if timer is not None:
        timer.lap("simulator")
    recorder.record(k, AgentStates(_EGO_IDS, _EGO_TYPES, world.ego_extent[None], ego[None]))
    recorder.record(k, agents)
    if timer is not None:
        timer.lap("recording")
    near = _neighbours(ego, agents, config.neighbour_radius)
    if timer is not None:
        timer.lap("neighbours")
    if log.collision is None:  # only the first collision is kept
        hit = first_overlap(ego, world.ego_extent, agents.states[near], agents.extents[near])
        if hit is not None:
            log.collision = (k * world.dt, agents.ids[near[hit]])
    if timer is not None:
        timer.lap("metrics")
    return agents, near


def rollout(
    scenario: ScenarioSpec | Scene,
    policy: Policy,
    *,
    seed: int = 0,
    others: str = "idm",
    ego_id: str = "ego",
    config: RolloutConfig = RolloutConfig(),
    nominal: NominalConfig | None = None,
    timer: StageTimer | None = None,
) -> RolloutResult:
    """Roll the ego out in a simulated (:class:`ScenarioSpec`) or logged (:class:`Scene`) scenario.

    Args:
        scenario: a highway-env scenario spec, or a logged scene whose agent ``ego_id`` is the
            ego (it starts from its logged state; ``others`` = ``"replay"`` or ``"idm"``).
        policy: ``policy(obs: EgoObservation) -> PolicyOutput``.
        seed: seeds torch's RNG for the policy during the rollout (restored after); the
            traffic's randomness is the spec's seed.
        timer: adds each stage's time of every step to it (:mod:`racbf.agents.timing`; the
            world's set-up is not timed).
    """
    world = build_world(
        scenario,
        others=others,
        ego_id=ego_id,
        duration_s=config.duration_s,
        dt=config.dt,
        speed_limit=config.log_speed_limit,
    )
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return _run(world, policy, config, nominal or NominalConfig(), timer)


def _run(
    world: World,
    policy: Policy,
    config: RolloutConfig,
    nominal: NominalConfig,
    timer: StageTimer | None = None,
) -> RolloutResult:
    recorder = SceneRecorder(world.scenario_id, world.dt, world.num_steps + 1, world.map, EGO_ID)
    log, ego = _Log(), world.ego_state.copy()
    ego_inputs = np.zeros((world.num_steps, 2))  # log.inputs as an array
    unicycle_step = StepOne()
    if timer is not None:
        timer.start()
    for k in range(world.num_steps):
        agents, near = _observe(world, recorder, log, k, ego, config, timer)
        log.ego.append(ego)
        if config.stop_on_collision and log.collision is not None:
            break
        n_states, n_extents = agents.states[near], agents.extents[near]
        u_des = nominal_input(
            ego, world.ego_extent, n_states, n_extents, world.route, world.dt, nominal
        )
        if timer is not None:
            timer.lap("nominal")
        history = recorder.scene(k, {EGO_ID: ego_inputs[:k]})
        obs = EgoObservation(
            k * world.dt,
            k,
            world.dt,
            ego.copy(),
            world.ego_extent.copy(),
            tuple(agents.ids[i] for i in near),
            n_states,
            n_extents,
            u_des,
            world.route,
            history,
        )
        if timer is not None:
            timer.lap("recording")
        out = policy(obs)
        if timer is not None:
            timer.lap("policy, other")
        if not isinstance(out, PolicyOutput):
            raise TypeError(f"policy returned {type(out).__name__}, expected PolicyOutput")
        u = np.asarray(out.u, dtype=float)
        log.inputs.append(u)
        ego_inputs[k] = u
        log.desired.append(u_des)
        log.ids.append(obs.neighbour_ids)
        log.states.append(n_states)
        log.extents.append(n_extents)
        log.slack.append(float(out.slack))
        log.outputs.append(out)
        if timer is not None:
            timer.lap("recording")
        ego = unicycle_step(ego, u, world.dt)
        if timer is not None:
            timer.lap("ego step")
        world.traffic.step(ego)
        if timer is not None:
            timer.lap("simulator")
            timer.steps += 1
    else:
        _observe(world, recorder, log, world.num_steps, ego, config, timer)
        log.ego.append(ego)
    result = _result(world, recorder, log)
    if timer is not None:
        timer.lap("metrics")
    return result


def _result(world: World, recorder: SceneRecorder, log: _Log) -> RolloutResult:
    t = len(log.ego)
    inputs = np.array(log.inputs).reshape(-1, 2)
    ego_inputs = np.vstack([inputs, inputs[-1:]]) if len(inputs) else np.zeros((1, 2))
    scene = recorder.scene(t - 1, {EGO_ID: ego_inputs[:t]})
    ego_states = np.array(log.ego)
    area = drivable_area(world.map)
    off_road = (
        off_road_flags(ego_states, world.ego_extent, area)
        if area is not None
        else np.zeros(t, dtype=bool)
    )
    desired = np.array(log.desired).reshape(-1, 2)
    hit = log.collision
    return RolloutResult(
        scenario_id=world.scenario_id,
        kind=world.kind,
        dt=world.dt,
        times=np.arange(t) * world.dt,
        ego_states=ego_states,
        ego_extent=world.ego_extent,
        ego_inputs=inputs,
        desired_inputs=desired,
        neighbour_ids=tuple(log.ids),
        neighbour_states=tuple(log.states),
        neighbour_extents=tuple(log.extents),
        collided=hit is not None,
        collision_time=None if hit is None else hit[0],
        collision_with=None if hit is None else hit[1],
        off_road=off_road,
        has_map=area is not None,
        slack=np.array(log.slack),
        intervention=np.linalg.norm(inputs - desired, axis=1),
        outputs=tuple(log.outputs),
        scene=scene,
        starts_in_collision=hit is not None and hit[0] == 0.0,
    )


@dataclass(frozen=True)
class _Job:
    scenario: ScenarioSpec | Scene
    factory: PolicyFactory
    seed: int
    others: str
    ego_id: str
    config: RolloutConfig
    nominal: NominalConfig | None


def _run_job(job: _Job) -> RolloutResult:
    return rollout(
        job.scenario,
        job.factory(),
        seed=job.seed,
        others=job.others,
        ego_id=job.ego_id,
        config=job.config,
        nominal=job.nominal,
    )


def _run_job_in_worker(job: _Job) -> RolloutResult:
    torch.set_num_threads(1)  # one rollout per CPU
    return _run_job(job)


def run_scenarios(
    scenarios: Sequence[ScenarioSpec | Scene], policy_factory: PolicyFactory, **options: Any
) -> list[RolloutResult]:
    """Roll out every scenario under one policy, in order: :func:`run_grid` with one factory
    (``options``: its keyword arguments)."""
    return run_grid(scenarios, {"": policy_factory}, **options)[""]


def run_grid(
    scenarios: Sequence[ScenarioSpec | Scene],
    factories: Mapping[str, PolicyFactory],
    *,
    workers: int = 1,
    ray_address: str | None = None,
    seed: int = 0,
    others: str = "idm",
    ego_id: str = "ego",
    config: RolloutConfig = RolloutConfig(),
    nominal: NominalConfig | None = None,
    progress: bool = True,
) -> dict[str, list[RolloutResult]]:
    """Roll out every scenario under every named policy: ``{name: [result per scenario, in
    order]}``; serially, or on Ray when ``workers > 1`` or ``ray_address``, all rollouts in one
    queue (no worker waits for the last rollout of one policy before the next policy starts).

    Each ``factory()`` builds a fresh policy for each rollout, inside the worker, so it must be
    picklable (e.g. a frozen dataclass with ``__call__``); results do not depend on the number
    of workers or on the other factories. Ray: an existing cluster at ``ray_address``, else a
    local one with ``workers`` CPUs (started once per process and kept for later calls).
    """
    jobs = [
        _Job(s, factory, seed, others, ego_id, config, nominal)
        for factory in factories.values()
        for s in scenarios
    ]
    with _Progress(progress, len(jobs)) as advance:
        if workers <= 1 and ray_address is None:
            threads = torch.get_num_threads()
            torch.set_num_threads(1)  # as in a Ray worker: results independent of the workers
            try:
                results = []
                for job in jobs:
                    results.append(_run_job(job))
                    advance()
            finally:
                torch.set_num_threads(threads)
        else:
            results = _run_on_ray(jobs, max(workers, 1), ray_address, advance)
    count = len(scenarios)
    return {name: results[k * count : (k + 1) * count] for k, name in enumerate(factories)}


def _run_on_ray(
    jobs: list[_Job], workers: int, address: str | None, advance: Callable[[], None]
) -> list[RolloutResult]:
    """The rollouts on Ray (:func:`racbf.data.parallel.ray_map`), in job order."""
    return ray_map(_run_job_in_worker, jobs, workers, address, on_result=lambda _k, _r: advance())


class _Progress:
    """A rich progress bar over rollouts (or nothing)."""

    def __init__(self, enabled: bool, total: int):
        self.enabled, self.total = enabled, total

    def __enter__(self) -> Callable[[], None]:
        if not self.enabled:
            return lambda: None
        from rich.progress import Progress

        self.bar = Progress(transient=True)
        self.bar.start()
        task = self.bar.add_task("rollouts", total=self.total)
        return lambda: self.bar.advance(task)

    def __exit__(self, *exc: object) -> None:
        if self.enabled:
            self.bar.stop()
