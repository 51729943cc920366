"""Recording agents step by step into a :class:`~racbf.data.scene.Scene` (simulation, rollouts).

Recorded scenes carry exact inputs where the recorder was given them and forward differences of
v and θ elsewhere (for highway-env's Euler steps these are its drivers' exact inputs).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from racbf.data.scene import Scene, SceneMap


@dataclass(frozen=True)
class AgentStates:
    """Agents present at one instant: ``ids``/``types`` (N), ``extents [N, 2]``,
    ``states [N, 4]``."""

    ids: tuple[str, ...]
    types: tuple[str, ...]
    extents: np.ndarray
    states: np.ndarray


def finite_difference_inputs(states: np.ndarray, valid: np.ndarray, dt: float) -> np.ndarray:
    """(a, ω) ``[A, T, 2]`` as forward differences of v and θ (held at a track's last step).

    For highway-env (Euler steps at the recording rate) these are its drivers' exact inputs.
    Args: ``states [A, T, ≥4]`` (x, y m, v m/s, θ rad), ``valid [A, T]`` bool, ``dt`` s.
    """
    out = np.zeros(states.shape[:2] + (2,))
    _differences(
        np.ascontiguousarray(states, dtype=np.float64),
        np.ascontiguousarray(valid, dtype=np.bool_),
        float(dt),
        out,
    )
    return out


# no fast-math: each difference, its wrap ((Δθ + π) mod 2π − π, Python's and numpy's float
# modulo) and the division rounded as the numpy expressions round them
@numba.njit(cache=True)
def _differences(states, valid, dt, out):
    """Fill ``out [A, T, 2]`` (zeros) with :func:`finite_difference_inputs`."""
    steps = states.shape[1]
    for a in range(states.shape[0]):
        for k in range(steps - 1):
            if valid[a, k] and valid[a, k + 1]:
                out[a, k, 0] = (states[a, k + 1, 2] - states[a, k, 2]) / dt
                turn = states[a, k + 1, 3] - states[a, k, 3]
                out[a, k, 1] = ((turn + np.pi) % (2.0 * np.pi) - np.pi) / dt
        # step k + 1 is a track's last: it keeps step k's difference
        for k in range(steps - 2, -1, -1):
            last = k + 1 == steps - 1 or not (valid[a, k + 1] and valid[a, k + 2])
            if valid[a, k] and valid[a, k + 1] and last:
                out[a, k + 1, 0] = out[a, k, 0]
                out[a, k + 1, 1] = out[a, k, 1]


class SceneRecorder:
    """Accumulates agents' states step by step into :class:`Scene` snapshots.

    The finite-difference inputs of the steps recorded so far are kept between snapshots (a
    step's input depends only on its neighbouring steps), so a snapshot after each step costs
    the new steps' differences, not the whole history's.
    """

    def __init__(
        self,
        scene_id: str,
        dt: float,
        num_steps: int,
        scene_map: SceneMap | None,
        ego_id: str = "ego",
    ):
        self.scene_id, self.dt, self.map, self.ego_id = scene_id, dt, scene_map, ego_id
        self.index: dict[str, int] = {}
        self.types: list[str] = []
        self.extents: list[np.ndarray] = []
        self.states = np.zeros((8, num_steps, 4))
        self.valid = np.zeros((8, num_steps), dtype=bool)
        self._inputs = np.zeros((8, num_steps, 2))  # finite differences of steps < self._final
        self._final = 0
        self._extents: np.ndarray | None = None  # self.extents as an array
        self._rows: dict[int, tuple[tuple[str, ...], np.ndarray]] = {}  # id(ids) -> (ids, rows)

    def record(self, step: int, agents: AgentStates) -> None:
        rows = self._rows_of(agents)
        self.states[rows, step] = agents.states
        self.valid[rows, step] = True
        self._final = min(self._final, max(step - 1, 0))  # steps step - 1 .. step + 1 change

    def _rows_of(self, agents: AgentStates) -> np.ndarray:
        """The agents' rows ``[N]`` (new agents added), kept for the last few ids tuples."""
        kept = self._rows.get(id(agents.ids))
        if kept is not None and kept[0] is agents.ids:
            return kept[1]
        index = self.index
        rows = [index.get(agent_id, -1) for agent_id in agents.ids]
        for k, agent_id in enumerate(agents.ids):
            if rows[k] == -1:
                rows[k] = index.get(agent_id, -1)  # an id given twice is added once
                if rows[k] == -1:
                    rows[k] = self._add(agent_id, agents.types[k], agents.extents[k])
        out = np.array(rows, dtype=np.int64)
        if len(self._rows) >= 4:
            self._rows.clear()
        self._rows[id(agents.ids)] = (agents.ids, out)
        return out

    def _add(self, agent_id: str, agent_type: str, extent: np.ndarray) -> int:
        row = len(self.index)
        if row == self.states.shape[0]:
            self.states = np.concatenate([self.states, np.zeros_like(self.states)])
            self.valid = np.concatenate([self.valid, np.zeros_like(self.valid)])
            self._inputs = np.concatenate([self._inputs, np.zeros_like(self._inputs)])
        self.index[agent_id] = row
        self.types.append(agent_type)
        self.extents.append(np.array(extent, dtype=float))
        return row

    def _snapshot(self, a: int, t: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Copies of the first a agents' states ``[a, t, 4]`` and valid flags ``[a, t]`` over
        steps 0..t-1, and their :func:`finite_difference_inputs` ``[a, t, 2]``: the kept
        steps, and those from ``_final`` on by differences over their neighbours."""
        lo = min(self._final, t - 1)
        out = _snapshot(self.states, self.valid, self._inputs, a, t, lo, float(self.dt))
        self._final = max(self._final, t - 1)
        return out

    def _extents_array(self, a: int) -> np.ndarray:
        """The first a agents' extents ``[a, 2]`` (a copy)."""
        if self._extents is None or len(self._extents) != len(self.extents):
            self._extents = np.array(self.extents).reshape(-1, 2)
        return self._extents[:a].copy()

    def scene(self, upto: int, exact_inputs: dict[str, np.ndarray] | None = None) -> Scene:
        """Steps 0..upto; inputs by finite differences except ``exact_inputs[id] [≤upto+1, 2]``."""
        a, t = len(self.index), upto + 1
        states, valid, inputs = self._snapshot(a, t)
        for agent_id, u in (exact_inputs or {}).items():
            n = min(len(u), t)
            inputs[self.index[agent_id], :n] = u[:n]
        return Scene(
            scene_id=self.scene_id,
            dt=self.dt,
            timestamps=np.arange(t) * self.dt,
            agent_ids=list(self.index),
            agent_types=list(self.types),
            extents=self._extents_array(a),
            states=states,
            inputs=inputs,
            valid=valid,
            map=self.map,
            ego_id=self.ego_id,
        )


@numba.njit(cache=True)
def _snapshot(states, valid, inputs, a, t, lo, dt):
    """:meth:`SceneRecorder._snapshot` in one pass: the copies, and the differences of steps
    ``lo`` on taken over the window from ``lo - 1`` (as :func:`finite_difference_inputs` of
    that window), written into the kept ``inputs`` up to step t - 2 (the last step's differs
    once t grows)."""
    start = max(lo - 1, 0)
    window = np.zeros((a, t - start, 2))
    _differences(
        np.ascontiguousarray(states[:a, start:t]),
        np.ascontiguousarray(valid[:a, start:t]),
        dt,
        window,
    )
    states_out = np.empty((a, t, 4))
    valid_out = np.empty((a, t), np.bool_)
    out = np.empty((a, t, 2))
    for i in range(a):
        for k in range(t):
            for c in range(4):
                states_out[i, k, c] = states[i, k, c]
            valid_out[i, k] = valid[i, k]
        for k in range(lo):
            out[i, k, 0], out[i, k, 1] = inputs[i, k, 0], inputs[i, k, 1]
        for k in range(lo, t):
            out[i, k, 0], out[i, k, 1] = window[i, k - start, 0], window[i, k - start, 1]
            if k < t - 1:
                inputs[i, k, 0], inputs[i, k, 1] = out[i, k, 0], out[i, k, 1]
    return states_out, valid_out, out
