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

``path`` is None or a YAML file of options (the keyword names below); its values override the
keywords.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from racbf.data.fitting import FitConfig
from racbf.data.recording import SceneRecorder
from racbf.data.scene import Scene
from racbf.data.sources import fit_config, scene_from_tracks
from racbf.errors import RacbfError
from racbf.sim.scenarios import KINDS, ScenarioSpec, human_world, make_scenario_set

OPTIONS = ("kinds", "num_scenes", "duration_s", "seed", "density", "fit")


def load_sim_scenes(
    path: str | Path | None = None,
    *,
    kinds: tuple[str, ...] = KINDS,
    num_scenes: int = 8,
    duration_s: float = 10.0,
    seed: int = 0,
    density: float = 1.0,
    fit: FitConfig | dict | None = None,
) -> list[Scene]:
    """``num_scenes`` demonstrations cycling ``kinds``, each ``duration_s`` long at 10 Hz.

    Args:
        path: None, or a YAML mapping with any of :data:`OPTIONS` (overriding the keywords).
        kinds: scenario kinds (:data:`racbf.sim.scenarios.KINDS`).
        seed: the set's seed (scene seeds are drawn from it).
        density: multiplies the number of drivers.
        fit: Bézier fit settings (:class:`~racbf.data.fitting.FitConfig` or its fields).

    Raises:
        RacbfError: unreadable file, unknown option or bad value (the message names the file).
    """
    options: dict[str, Any] = {  # values of several types, checked below
        "kinds": kinds,
        "num_scenes": num_scenes,
        "duration_s": duration_s,
        "seed": seed,
        "density": density,
        "fit": fit,
    }
    where = "sim options"
    if path is not None:
        options.update(read_options(path))
        where = str(path)
    specs = make_scenario_set(
        _count(options["num_scenes"], where),
        _integer(options["seed"], "seed", where),
        kinds=_kinds(options["kinds"], where),
        duration_s=_positive(options["duration_s"], "duration_s", where),
        density=_positive(options["density"], "density", where),
        purpose="demonstration",
    )
    config = fit_config(options["fit"])
    return [demonstration(spec, config) for spec in specs]


def read_options(path: str | Path) -> dict:
    """The option mapping of a YAML file; a RacbfError names the file and the problem."""
    try:
        data = yaml.safe_load(Path(path).read_text())
    except OSError as err:
        raise RacbfError(f"{path}: cannot read ({err.strerror or err})") from err
    except (yaml.YAMLError, UnicodeDecodeError) as err:
        raise RacbfError(f"{path}: not a YAML file ({str(err).splitlines()[0]})") from err
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise RacbfError(f"{path}: expected a mapping of options, got {type(data).__name__}")
    unknown = [str(k) for k in data if k not in OPTIONS]
    if unknown:
        raise RacbfError(
            f"{path}: unknown option(s) {', '.join(unknown)} (known: {', '.join(OPTIONS)})"
        )
    return data


def _kinds(value: object, where: str) -> tuple[str, ...]:
    items = (value,) if isinstance(value, str) else value
    if not isinstance(items, list | tuple) or not items:
        raise RacbfError(f"{where}: option 'kinds': expected a list of {', '.join(KINDS)}")
    bad = [str(k) for k in items if k not in KINDS]
    if bad:
        raise RacbfError(
            f"{where}: option 'kinds': unknown kind(s) {', '.join(bad)} (known: {', '.join(KINDS)})"
        )
    return tuple(items)


def _integer(value: object, name: str, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise RacbfError(f"{where}: option {name!r}: expected an integer, got {value!r}")
    return value


def _count(value: object, where: str) -> int:
    n = _integer(value, "num_scenes", where)
    if n < 1:
        raise RacbfError(f"{where}: option 'num_scenes': must be at least 1, got {n}")
    return n


def _positive(value: object, name: str, where: str) -> float:
    if (
        isinstance(value, bool)
        or not isinstance(value, int | float)
        or not value > 0
        or value == float("inf")
    ):
        raise RacbfError(f"{where}: option {name!r}: expected a positive number, got {value!r}")
    return float(value)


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
