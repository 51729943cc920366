"""Closed-loop rollouts of the ego under an external controller (paper Sec. V-C).

Every step (10 Hz) the rollout observes the traffic, computes the human-like desired input
u_des (:mod:`racbf.control.nominal`), calls ``controller(obs) -> u`` or ``(u, info)`` with an
:class:`EgoObservation`, moves the ego with our unicycle model (:func:`racbf.dynamics.step`,
eq. 10) and then lets the traffic react and move. :func:`run_scenarios` runs many rollouts,
serially or on Ray, with identical results for a fixed seed.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from racbf.control.nominal import NominalConfig, Route, nominal_input
from racbf.data.scene import Scene, SceneMap
from racbf.dynamics import step as unicycle_step
from racbf.geometry import box_signed_distance
from racbf.sim.agents import EGO_ID, AgentStates
from racbf.sim.metrics import drivable_area, off_road_flags
from racbf.sim.scenarios import ScenarioSpec, World, build_world


@dataclass(frozen=True)
class EgoObservation:
    """What the ego's controller sees at one step.

    Attributes:
        time: s since the rollout's start; step: index of this step.
        dt: control period, s.
        ego_state: ``[4]`` (x, y, v, θ); ego_extent: ``[2]`` (length, width).
        neighbour_ids: N ids of the agents within the neighbour radius, nearest first.
        neighbour_states: ``[N, 4]``; neighbour_extents: ``[N, 2]``.
        desired_input: ``[2]`` u_des (a, ω) of the human-like driver plus 1 m/s².
        route: the ego's planned route.
        scene: the history so far (steps 0..step), the ego as agent ``"ego"``, with the map.
    """

    time: float
    step: int
    dt: float
    ego_state: np.ndarray
    ego_extent: np.ndarray
    neighbour_ids: tuple[str, ...]
    neighbour_states: np.ndarray
    neighbour_extents: np.ndarray
    desired_input: np.ndarray
    route: Route
    scene: Scene


Controller = Callable[[EgoObservation], Any]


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
        off_road: ``[T+1]`` the ego's box not inside the drivable area (all False without map).
        has_map: whether off_road could be judged.
        slack: ``[T]`` the controller's reported ``info["slack"]`` (summed; 0 if none).
        intervention: ``[T]`` ‖u − u_des‖.
        infos: the controller's info dicts (T entries, empty when it returned no info).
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
    infos: tuple[dict, ...]
    scene: Scene


def finite_difference_inputs(states: np.ndarray, valid: np.ndarray, dt: float) -> np.ndarray:
    """(a, ω) ``[A, T, 2]`` as forward differences of v and θ (held at a track's last step).

    For highway-env (Euler steps at the recording rate) these are its drivers' exact inputs.
    """
    out = np.zeros(states.shape[:2] + (2,))
    if states.shape[1] < 2:
        return out
    both = valid[:, :-1] & valid[:, 1:]
    dv = np.diff(states[..., 2], axis=1) / dt
    dth = np.angle(np.exp(1j * np.diff(states[..., 3], axis=1))) / dt
    out[:, :-1] = np.where(both[..., None], np.stack([dv, dth], -1), 0.0)
    last = valid[:, 1:] & ~np.concatenate([both[:, 1:], np.zeros_like(both[:, :1])], 1)
    hold = last & valid[:, :-1]
    out[:, 1:][hold] = out[:, :-1][hold]
    return out


class SceneRecorder:
    """Accumulates agents' states step by step into :class:`Scene` snapshots."""

    def __init__(self, scene_id: str, dt: float, num_steps: int, scene_map: SceneMap | None):
        self.scene_id, self.dt, self.map = scene_id, dt, scene_map
        self.index: dict[str, int] = {}
        self.types: list[str] = []
        self.extents: list[np.ndarray] = []
        self.states = np.zeros((8, num_steps, 4))
        self.valid = np.zeros((8, num_steps), dtype=bool)

    def record(self, step: int, agents: AgentStates) -> None:
        for k, agent_id in enumerate(agents.ids):
            row = self.index.get(agent_id)
            if row is None:
                row = self._add(agent_id, agents.types[k], agents.extents[k])
            self.states[row, step] = agents.states[k]
            self.valid[row, step] = True

    def _add(self, agent_id: str, agent_type: str, extent: np.ndarray) -> int:
        row = len(self.index)
        if row == self.states.shape[0]:
            self.states = np.concatenate([self.states, np.zeros_like(self.states)])
            self.valid = np.concatenate([self.valid, np.zeros_like(self.valid)])
        self.index[agent_id] = row
        self.types.append(agent_type)
        self.extents.append(np.asarray(extent, dtype=float))
        return row

    def scene(self, upto: int, exact_inputs: dict[str, np.ndarray] | None = None) -> Scene:
        """Steps 0..upto; inputs by finite differences except ``exact_inputs[id] [≤upto+1, 2]``."""
        a, t = len(self.index), upto + 1
        states, valid = self.states[:a, :t].copy(), self.valid[:a, :t].copy()
        inputs = finite_difference_inputs(states, valid, self.dt)
        for agent_id, u in (exact_inputs or {}).items():
            n = min(len(u), t)
            inputs[self.index[agent_id], :n] = u[:n]
        return Scene(scene_id=self.scene_id, dt=self.dt, timestamps=np.arange(t) * self.dt,
                     agent_ids=list(self.index), agent_types=list(self.types),
                     extents=np.array(self.extents).reshape(a, 2), states=states,
                     inputs=inputs, valid=valid, map=self.map)


def _split_output(out: Any) -> tuple[np.ndarray, dict]:
    if isinstance(out, tuple) and len(out) == 2 and isinstance(out[1], dict):
        u, info = out
    else:
        u, info = out, {}
    u = np.asarray(u.detach().cpu() if isinstance(u, torch.Tensor) else u, dtype=float)
    if u.shape != (2,) or not np.isfinite(u).all():
        raise ValueError(f"controller returned {u!r}; expected a finite input [2] (a, ω)")
    return u, dict(info)


def _slack(info: dict) -> float:
    value = info.get("slack", 0.0)
    value = value.detach().cpu().numpy() if isinstance(value, torch.Tensor) else value
    return float(np.sum(value))


def _neighbours(ego: np.ndarray, agents: AgentStates, radius: float) -> np.ndarray:
    d = np.linalg.norm(agents.states[:, :2] - ego[:2], axis=1)
    near = np.flatnonzero(d <= radius)
    return near[np.argsort(d[near], kind="stable")]


def first_overlap(ego: np.ndarray, extent: np.ndarray, states: np.ndarray,
                  extents: np.ndarray) -> int | None:
    """Index of the first box in ``states [N, 4]`` overlapping the ego's box, else None."""
    if len(states) == 0:
        return None
    reach = 0.5 * (np.hypot(*extent) + np.hypot(extents[:, 0], extents[:, 1]))
    close = np.flatnonzero(np.linalg.norm(states[:, :2] - ego[:2], axis=1) < reach)
    if len(close) == 0:
        return None
    t = torch.as_tensor
    sd = box_signed_distance(t(ego[:2])[None], t(ego[3:4]), t(extent)[None],
                             t(states[close, :2]), t(states[close, 3]), t(extents[close]))
    hit = np.flatnonzero(sd.numpy() < 0.0)
    return int(close[hit[0]]) if len(hit) else None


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
    infos: list[dict] = field(default_factory=list)
    collision: tuple[float, str] | None = None


def _observe(world: World, recorder: SceneRecorder, log: _Log, k: int, ego: np.ndarray,
             config: RolloutConfig) -> tuple[AgentStates, np.ndarray]:
    """Record step k, check for a collision; returns the agents and the neighbour indices."""
    agents = world.traffic.agents()
    recorder.record(k, AgentStates((EGO_ID,), ("vehicle",), world.ego_extent[None], ego[None]))
    recorder.record(k, agents)
    near = _neighbours(ego, agents, config.neighbour_radius)
    hit = first_overlap(ego, world.ego_extent, agents.states[near], agents.extents[near])
    if hit is not None and log.collision is None:
        log.collision = (k * world.dt, agents.ids[near[hit]])
    return agents, near


def rollout(scenario: ScenarioSpec | Scene, controller: Controller, *, seed: int = 0,
            others: str = "idm", ego_id: str = "ego", config: RolloutConfig = RolloutConfig(),
            nominal: NominalConfig | None = None) -> RolloutResult:
    """Roll the ego out in a simulated (:class:`ScenarioSpec`) or logged (:class:`Scene`) scenario.

    Args:
        scenario: a highway-env scenario spec, or a logged scene whose agent ``ego_id`` is the
            ego (it starts from its logged state; ``others`` = ``"replay"`` or ``"idm"``).
        controller: ``controller(obs: EgoObservation) -> u [2]`` or ``(u, info)``.
        seed: seeds torch's RNG for the controller during the rollout (restored after); the
            traffic's randomness is the spec's seed.
    """
    world = build_world(scenario, others=others, ego_id=ego_id, duration_s=config.duration_s,
                        dt=config.dt, speed_limit=config.log_speed_limit)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return _run(world, controller, config, nominal or NominalConfig())


def _run(world: World, controller: Controller, config: RolloutConfig,
         nominal: NominalConfig) -> RolloutResult:
    recorder = SceneRecorder(world.scenario_id, world.dt, world.num_steps + 1, world.map)
    log, ego = _Log(), world.ego_state.copy()
    for k in range(world.num_steps):
        agents, near = _observe(world, recorder, log, k, ego, config)
        log.ego.append(ego)
        if config.stop_on_collision and log.collision is not None:
            break
        n_states, n_extents = agents.states[near], agents.extents[near]
        u_des = nominal_input(ego, world.ego_extent, n_states, n_extents, world.route,
                              world.dt, nominal)
        history = recorder.scene(k, {EGO_ID: np.array(log.inputs).reshape(-1, 2)})
        obs = EgoObservation(k * world.dt, k, world.dt, ego.copy(), world.ego_extent.copy(),
                             tuple(agents.ids[i] for i in near), n_states, n_extents, u_des,
                             world.route, history)
        u, info = _split_output(controller(obs))
        log.inputs.append(u)
        log.desired.append(u_des)
        log.ids.append(obs.neighbour_ids)
        log.states.append(n_states)
        log.extents.append(n_extents)
        log.slack.append(_slack(info))
        log.infos.append(info)
        ego = unicycle_step(torch.as_tensor(ego), torch.as_tensor(u), world.dt).numpy()
        world.traffic.step(ego)
    else:
        _observe(world, recorder, log, world.num_steps, ego, config)
        log.ego.append(ego)
    return _result(world, recorder, log)


def _result(world: World, recorder: SceneRecorder, log: _Log) -> RolloutResult:
    t = len(log.ego)
    inputs = np.array(log.inputs).reshape(-1, 2)
    ego_inputs = np.vstack([inputs, inputs[-1:]]) if len(inputs) else np.zeros((1, 2))
    scene = recorder.scene(t - 1, {EGO_ID: ego_inputs[:t]})
    ego_states = np.array(log.ego)
    area = drivable_area(world.map)
    off_road = off_road_flags(ego_states, world.ego_extent, area) if area is not None else \
        np.zeros(t, dtype=bool)
    desired = np.array(log.desired).reshape(-1, 2)
    hit = log.collision
    return RolloutResult(
        scenario_id=world.scenario_id, kind=world.kind, dt=world.dt,
        times=np.arange(t) * world.dt, ego_states=ego_states, ego_extent=world.ego_extent,
        ego_inputs=inputs, desired_inputs=desired, neighbour_ids=tuple(log.ids),
        neighbour_states=tuple(log.states), neighbour_extents=tuple(log.extents),
        collided=hit is not None, collision_time=None if hit is None else hit[0],
        collision_with=None if hit is None else hit[1], off_road=off_road,
        has_map=area is not None, slack=np.array(log.slack),
        intervention=np.linalg.norm(inputs - desired, axis=1), infos=tuple(log.infos),
        scene=scene)


@dataclass(frozen=True)
class _Job:
    scenario: ScenarioSpec | Scene
    factory: Callable[[], Controller]
    seed: int
    others: str
    ego_id: str
    config: RolloutConfig
    nominal: NominalConfig | None


def _run_job(job: _Job) -> RolloutResult:
    return rollout(job.scenario, job.factory(), seed=job.seed, others=job.others,
                   ego_id=job.ego_id, config=job.config, nominal=job.nominal)


def _run_job_in_worker(job: _Job) -> RolloutResult:
    torch.set_num_threads(1)  # one rollout per CPU
    return _run_job(job)


def run_scenarios(scenarios: Sequence[ScenarioSpec | Scene],
                  controller_factory: Callable[[], Controller], *, workers: int = 1,
                  ray_address: str | None = None, seed: int = 0, others: str = "idm",
                  ego_id: str = "ego", config: RolloutConfig = RolloutConfig(),
                  nominal: NominalConfig | None = None,
                  progress: bool = True) -> list[RolloutResult]:
    """Roll out every scenario, in order; on Ray when ``workers > 1`` or ``ray_address``.

    ``controller_factory()`` builds a fresh controller for each rollout, inside the worker, so
    it must be picklable (e.g. a frozen dataclass with ``__call__``); results do not depend on
    the number of workers. Ray: an existing cluster at ``ray_address``, else a local one with
    ``workers`` CPUs (started once per process and kept for later calls).
    """
    jobs = [_Job(s, controller_factory, seed, others, ego_id, config, nominal) for s in scenarios]
    with _Progress(progress, len(jobs)) as advance:
        if workers <= 1 and ray_address is None:
            results = []
            for job in jobs:
                results.append(_run_job(job))
                advance()
            return results
        return _run_on_ray(jobs, max(workers, 1), ray_address, advance)


def _run_on_ray(jobs: list[_Job], workers: int, address: str | None,
                advance: Callable[[], None]) -> list[RolloutResult]:
    import ray

    if not ray.is_initialized():
        if address is None:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False,
                     logging_level="ERROR")
        else:
            ray.init(address=address, log_to_driver=False, logging_level="ERROR")
    task = ray.remote(num_cpus=1)(_run_job_in_worker)
    results: list[RolloutResult | None] = [None] * len(jobs)
    pending: dict[Any, int] = {}
    queue = list(enumerate(jobs))
    while queue or pending:
        while queue and len(pending) < workers:
            i, job = queue.pop(0)
            pending[task.remote(job)] = i
        done, _ = ray.wait(list(pending), num_returns=1)
        for ref in done:
            results[pending.pop(ref)] = ray.get(ref)
            advance()
    return results  # type: ignore[return-value]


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
