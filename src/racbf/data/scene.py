"""The common scene every data source translates into (trajdata-style adapter contract).

Nothing downstream of :func:`racbf.data.load_scenes` knows which dataset a scene came from.
Arrays are numpy; the math modules convert to torch where they need gradients.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

AGENT_TYPES = ("vehicle", "pedestrian", "cyclist", "other")


@dataclass(frozen=True)
class Lane:
    """One lane segment: ``centerline [P, 2]``; boundaries ``[Q, 2]`` when known (else None)."""

    centerline: np.ndarray
    left_boundary: np.ndarray | None = None
    right_boundary: np.ndarray | None = None
    lane_id: str = ""


@dataclass(frozen=True)
class SceneMap:
    """Static map in the scene frame.

    Attributes:
        drivable_areas: polygons, each ``[P, 2]`` (x, y), the union is the drivable area.
        lanes: lane segments.
        crossings: pedestrian-crossing polygons, each ``[P, 2]``.
    """

    drivable_areas: list[np.ndarray] = field(default_factory=list)
    lanes: list[Lane] = field(default_factory=list)
    crossings: list[np.ndarray] = field(default_factory=list)


@dataclass(frozen=True)
class Scene:
    """A recorded or simulated scene of A agents over T time steps.

    Attributes:
        scene_id: unique name of the scene.
        dt: time step, s.
        timestamps: ``[T]`` seconds since the first timestamp of the recording (for a window
            cut from a longer recording, of that recording: :mod:`racbf.data.windows`).
        agent_ids: ``A`` ids (the dataset's own track / obstacle ids, as strings).
        agent_types: ``A`` entries of :data:`AGENT_TYPES`.
        extents: ``[A, 2]`` (length, width), m.
        states: ``[A, T, 4]`` fitted (x, y, v, θ) in one fixed scene frame (eq. 10 state).
        inputs: ``[A, T, 2]`` fitted (a, ω) (eq. 10 input).
        valid: ``[A, T]`` bool, True where the agent is observed.
        map: the static map, or None when the source has none.
        ego_id: the id (in ``agent_ids``) of the scene's ego: the recording car (AV2, nuScenes,
            ScenarioNet's ``sdc_id``), the documented pick for sources without one (CommonRoad),
            the controlled car in simulation.
        dataset: the dataset the scene was recorded in, where a source reads several (e.g.
            ``"scenarionet/waymo"``, ``"commonroad/NGSIM"``); ``""``: the source's own name
            says it (``racbf data prepare`` then labels the scene with the source).
    """

    scene_id: str
    dt: float
    timestamps: np.ndarray
    agent_ids: list[str]
    agent_types: list[str]
    extents: np.ndarray
    states: np.ndarray
    inputs: np.ndarray
    valid: np.ndarray
    map: SceneMap | None = None
    ego_id: str = "ego"
    dataset: str = ""

    @property
    def num_agents(self) -> int:
        return len(self.agent_ids)

    @property
    def num_steps(self) -> int:
        return int(self.timestamps.shape[0])

    def __post_init__(self) -> None:
        a, t = len(self.agent_ids), int(self.timestamps.shape[0])
        expected = {
            "extents": (a, 2),
            "states": (a, t, 4),
            "inputs": (a, t, 2),
            "valid": (a, t),
        }
        for name, shape in expected.items():
            got = tuple(getattr(self, name).shape)
            if got != shape:
                raise ValueError(f"scene {self.scene_id}: {name} has shape {got}, expected {shape}")
        if len(self.agent_types) != a:
            raise ValueError(
                f"scene {self.scene_id}: {len(self.agent_types)} agent_types for {a} agents"
            )
        bad = sorted(set(self.agent_types) - set(AGENT_TYPES))
        if bad:
            raise ValueError(f"scene {self.scene_id}: unknown agent types {bad}")
