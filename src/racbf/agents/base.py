"""The policy protocol of the closed loop (paper Sec. V-C): observation in, typed output out.

A policy is any callable ``policy(obs: EgoObservation) -> PolicyOutput``; a
:class:`PolicyFactory` builds one per rollout (inside a Ray worker, so factories are picklable
frozen dataclasses). The simulator (:mod:`racbf.sim.rollout`) only calls policies; the nominal
driver (:mod:`racbf.agents.nominal`) and the filtered ego (:mod:`racbf.agents.filtered`) are
policies.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from racbf.data.route import Route
from racbf.data.scene import Scene


@dataclass(frozen=True)
class EgoObservation:
    """What the ego's policy sees at one step.

    Attributes:
        time: s since the rollout's start; step: index of this step.
        dt: control period, s.
        ego_state: ``[4]`` (x, y, v, θ); ego_extent: ``[2]`` (length, width).
        neighbour_ids: N ids of the agents within the neighbour radius, nearest first.
        neighbour_states: ``[N, 4]``; neighbour_extents: ``[N, 2]``.
        desired_input: ``[2]`` u_des (a, ω) of the human-like driver plus 1 m/s².
        route: the ego's planned route.
        scene: the history so far (steps 0..step), the ego as agent ``scene.ego_id``, with the
            map.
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


@dataclass(frozen=True)
class PolicyOutput:
    """A policy's decision at one step.

    Attributes:
        u: ``[2]`` the input to apply (a, ω).
        slack: total slack the safety filter needed (0 for an unfiltered policy).
        gamma: ``[N]`` γ(ego, x) against each neighbour when a learned γ was used, else None.
    """

    u: np.ndarray
    slack: float = 0.0
    gamma: np.ndarray | None = None

    def __post_init__(self) -> None:
        u = np.asarray(self.u, dtype=float)
        if u.shape != (2,) or not np.isfinite(u).all():
            raise ValueError(f"policy returned u = {self.u!r}; expected a finite input [2] (a, ω)")


class Policy(Protocol):
    """``policy(obs) -> PolicyOutput``."""

    def __call__(self, obs: EgoObservation) -> PolicyOutput: ...


PolicyFactory = Callable[[], Policy]
