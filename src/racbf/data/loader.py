"""The source registry: ``load_scenes(source, path, **options)`` (trajdata-style adapters).

Each source is a function ``(path, **options) -> list[Scene]`` named by ``"module:function"``,
imported only when used so that a missing optional dependency (av2, shapely,
commonroad-io, highway-env) only matters for its own source. The recorded-data adapters live in
``racbf.data.sources``; other packages (the simulator's ``sim`` source, third-party datasets)
register theirs under the entry-point group ``racbf.sources`` (``name = "module:function"``)
or at run time with :func:`register_source`, so this layer never imports them.

Recordings: a source may also name a function ``(path) -> list[str | Path]`` listing the
recordings of ``path`` (:data:`RECORDINGS`: a file or log each, in load order), such that
loading each one alone gives, one after another, the scenes of loading ``path``;
:func:`recordings` gives ``[path]`` for a source without one. ``racbf data prepare``
prepares recordings in parallel and resumes by recording. A recording of a folder that cannot
be read is skipped with one line naming it and counted (:mod:`racbf.data.skipped`), by every
source and every command that goes through a folder recording by recording
(:func:`skips_bad_recordings`).
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable
from importlib import import_module
from pathlib import Path
from typing import Any

from racbf.data.scene import Scene
from racbf.data.windows import STRIDE_S, WINDOW_S, cut_windows
from racbf.errors import RacbfError

SOURCES: dict[str, str] = {
    "av2": "racbf.data.sources.av2:load_av2_scenes",
    "nuscenes": "racbf.data.sources.nuscenes:load_nuscenes_scenes",
    "csv": "racbf.data.sources.csv:load_csv_scenes",
    "scenarionet": "racbf.data.sources.scenarionet:load_scenarionet_scenes",
    "commonroad": "racbf.data.sources.commonroad:load_commonroad_scenes",
}
RECORDINGS: dict[str, str] = {
    "av2": "racbf.data.sources.av2:list_av2_recordings",
    "scenarionet": "racbf.data.sources.scenarionet:list_scenarionet_recordings",
    "commonroad": "racbf.data.sources.commonroad:list_commonroad_recordings",
    "csv": "racbf.data.sources.csv:csv_files",
}
ENTRY_POINT_GROUP = "racbf.sources"


def register_source(name: str, target: str, recordings: str | None = None) -> None:
    """Register ``target`` (``"module:function"``) as source ``name``, with its recording
    lister ``recordings`` (``"module:function"``, see the module docstring) if it has one
    (registering a name again replaces both)."""
    for what in (target, recordings):
        if what is not None and ":" not in what:
            raise ValueError(f"source target {what!r} is not 'module:function'")
    SOURCES[name] = target
    RECORDINGS.pop(name, None)
    if recordings is not None:
        RECORDINGS[name] = recordings


def _discover() -> None:
    from importlib.metadata import entry_points

    for entry in entry_points(group=ENTRY_POINT_GROUP):
        SOURCES.setdefault(entry.name, entry.value)


_discover()


def load_scenes(
    source: str,
    path: str | None = None,
    *,
    window_s: float = WINDOW_S,
    stride_s: float = STRIDE_S,
    **options: Any,
) -> list[Scene]:
    """Load every scene of ``path`` with the adapter ``source`` (one of :data:`SOURCES`), then
    cut recordings longer than ``window_s`` into windows every ``stride_s``
    (:mod:`racbf.data.windows`; ``window_s=0`` keeps them whole).

    Raises:
        RacbfError: unknown source or option, or bad input (the message names the file).
    """
    func, window_s, stride_s = _checked(source, path, window_s, stride_s, options)
    return [w for scene in func(path, **options) for w in cut_windows(scene, window_s, stride_s)]


def check_options(
    source: str,
    path: str | None = None,
    *,
    window_s: float = WINDOW_S,
    stride_s: float = STRIDE_S,
    **options: Any,
) -> None:
    """Raise the RacbfError :func:`load_scenes` would raise for an unknown source or option
    or a bad window, without loading anything."""
    _checked(source, path, window_s, stride_s, options)


def recordings(source: str, path: str | None) -> list[str | None]:
    """The recordings of ``path`` (see the module docstring); ``[path]`` for a source that
    does not list them."""
    _known(source)
    if source not in RECORDINGS:
        return [path]
    return [str(item) for item in _function(source, RECORDINGS[source])(path)]


def skips_bad_recordings(source: str, path: str | None) -> bool:
    """Whether a bad recording of ``path`` is skipped (:mod:`racbf.data.skipped`) instead of
    failing the run: ``path`` is a folder and ``source`` lists its recordings."""
    return source in RECORDINGS and path is not None and Path(path).is_dir()


def _checked(
    source: str, path: str | None, window_s: object, stride_s: object, options: dict
) -> tuple[Callable[..., list[Scene]], float, float]:
    """The adapter of ``source``, checked to accept ``options``, and the window in s."""
    func = _function(source, _known(source))
    try:
        inspect.signature(func).bind(path, **options)
    except TypeError as err:
        known = [p for p in inspect.signature(func).parameters if p != "path"]
        raise RacbfError(f"data source {source!r}: {err} (options: {', '.join(known)})") from err
    window, stride = _window_option(window_s, "window_s"), _window_option(stride_s, "stride_s")
    if not stride > 0:
        raise RacbfError(f"option stride_s must be > 0, got {stride}")
    return func, window, stride


def _known(source: str) -> str:
    """The ``"module:function"`` of ``source``; RacbfError for an unknown one."""
    if source not in SOURCES:
        raise RacbfError(f"unknown data source {source!r}; known sources: {', '.join(SOURCES)}")
    return SOURCES[source]


def _function(source: str, target: str) -> Callable[..., Any]:
    """The function ``"module:function"`` of ``source``, imported now."""
    module_name, func_name = target.split(":")
    try:
        module = import_module(module_name)
    except ModuleNotFoundError as err:
        if err.name and module_name.startswith(err.name):
            raise RacbfError(f"data source {source!r} is not available in this build") from err
        raise RacbfError(f"data source {source!r} needs the package {err.name!r}") from err
    return getattr(module, func_name)


def _window_option(value: object, name: str) -> float:
    if (
        isinstance(value, bool)
        or not isinstance(value, int | float)
        or not math.isfinite(value)
        or value < 0
    ):
        raise RacbfError(f"option {name} must be a number ≥ 0 (seconds), got {value!r}")
    return float(value)
