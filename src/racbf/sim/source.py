"""``sim`` source (registered under that name through the ``racbf.sources`` entry point, so
the data layer never imports the simulator): simulated demonstrations from highway-env, the embedded default (no download).

Scenes of the four kinds of :mod:`racbf.sim.scenarios` (intersection, merge, roundabout,
highway), every vehicle — the recorded one, ``"ego"``, included — driven by highway-env's
IDM/MOBIL drivers under its right-of-way rules, recorded at 10 Hz (one simulation step per
sample), seeded. The states and inputs are fitted from the recorded positions and headings like
every other source (:func:`racbf.data.sources.scene_from_tracks`); the map comes from the road
network (lane polygons as drivable areas, centerlines and boundaries as lanes, no crossings).
Demonstration seeds are odd and evaluation seeds (:func:`~racbf.sim.scenarios.make_scenario_set`)
even, so training never sees an evaluation scene.

Options are the fields of :class:`SimSourceConfig`, as keywords (``-o num_scenes=24``) or a YAML
file given as ``path`` whose values override the keywords.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from racbf.config import config_from_mapping, read_yaml, replace_from_mapping, validate_finite
from racbf.data.fitting import FitConfig
from racbf.data.recording import SceneRecorder
from racbf.data.scene import Scene
from racbf.data.sources import fit_config, scene_from_tracks
from racbf.sim.scenarios import KINDS, ScenarioSpec, human_world, make_scenario_set


@dataclass(frozen=True)
class SimSourceConfig:
    """The ``sim`` source's options (``-o KEY=VALUE``, or a YAML file as ``--path``).

    Attributes:
        kinds: scenario kinds cycled (:data:`racbf.sim.scenarios.KINDS`).
        num_scenes: demonstrations recorded.
        duration_s: length of each, s (10 Hz).
        seed: the set's seed (scene seeds are drawn from it; demonstration seeds are odd).
        density: multiplies the number of drivers.
    """

    kinds: tuple[str, ...] = KINDS
    num_scenes: int = 8
    duration_s: float = 10.0
    seed: int = 0
    density: float = 1.0

    def __post_init__(self) -> None:
        validate_finite(self)
        bad = [k for k in self.kinds if k not in KINDS]
        if not self.kinds or bad:
            raise ValueError(
                f"kinds: unknown kind(s) {', '.join(bad) or '(none given)'} "
                f"(known: {', '.join(KINDS)})"
            )
        if self.num_scenes < 1:
            raise ValueError(f"num_scenes must be at least 1, got {self.num_scenes}")
        if not (self.duration_s > 0 and self.density > 0):
            raise ValueError("duration_s and density must be positive")


def load_sim_scenes(
    path: str | Path | None = None, *, fit: FitConfig | dict | None = None, **options: Any
) -> list[Scene]:
    """Simulated demonstrations (:class:`SimSourceConfig`: ``num_scenes`` scenes cycling
    ``kinds``, each ``duration_s`` long at 10 Hz).

    Args:
        path: None, or a YAML mapping of :class:`SimSourceConfig` keys (overriding
            ``options``).
        fit: Bézier fit settings (:class:`~racbf.data.fitting.FitConfig` or its fields).
        options: :class:`SimSourceConfig` keys.

    Raises:
        RacbfError: unreadable file, unknown option or bad value (the message names the file).
    """
    config = config_from_mapping(SimSourceConfig, options, "sim options")
    if path is not None:
        data = read_yaml(path)
        config = replace_from_mapping(config, {} if data is None else data, str(path))
    specs = make_scenario_set(
        config.num_scenes,
        config.seed,
        kinds=config.kinds,
        duration_s=config.duration_s,
        density=config.density,
        purpose="demonstration",
    )
    fitting = fit_config(fit)
    return [demonstration(spec, fitting) for spec in specs]


def recording(spec: ScenarioSpec) -> Scene:
    """The raw recording of a demonstration: highway-env's own (x, y, speed, heading) of every
    vehicle at every step, inputs by finite differences (its exact inputs at 10 Hz)."""
    traffic, scene_map = human_world(spec)
    steps = spec.num_steps
    recorder = SceneRecorder(spec.scenario_id, spec.dt, steps + 1, scene_map)
    for k in range(steps + 1):
        recorder.record(k, traffic.agents())
        if k < steps:
            traffic.step()
    return recorder.scene(steps)


def demonstration(spec: ScenarioSpec, fit: FitConfig | None = None) -> Scene:
    """One demonstration scene: :func:`recording` with states and inputs fitted."""
    raw = recording(spec)
    return scene_from_tracks(
        raw.scene_id,
        raw.dt,
        raw.states[..., :2],
        raw.states[..., 3],
        raw.valid,
        raw.agent_ids,
        raw.agent_types,
        raw.extents,
        raw.map,
        fit,
    )
