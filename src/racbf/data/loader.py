"""The source registry: ``load_scenes(source, path, **options)`` (trajdata-style adapters).

Each source is a function ``(path, **options) -> list[Scene]`` in ``racbf.data.sources``,
imported only when used so that a missing optional dependency (av2, nuscenes-devkit,
highway-env) only matters for its own source.
"""

from __future__ import annotations

import inspect
from importlib import import_module

from racbf.data.scene import Scene
from racbf.errors import RacbfError

SOURCES: dict[str, str] = {
    "av2": "racbf.data.sources.av2:load_av2_scenes",
    "nuscenes": "racbf.data.sources.nuscenes:load_nuscenes_scenes",
    "csv": "racbf.data.sources.csv:load_csv_scenes",
    "sim": "racbf.data.sources.sim:load_sim_scenes",
}


def load_scenes(source: str, path: str | None = None, **options) -> list[Scene]:
    """Load every scene of ``path`` with the adapter ``source`` (one of :data:`SOURCES`).

    Raises:
        RacbfError: unknown source or option, or bad input (the message names the file).
    """
    if source not in SOURCES:
        raise RacbfError(f"unknown data source {source!r}; known sources: {', '.join(SOURCES)}")
    module_name, func_name = SOURCES[source].split(":")
    try:
        module = import_module(module_name)
    except ModuleNotFoundError as err:
        if err.name and module_name.startswith(err.name):
            raise RacbfError(f"data source {source!r} is not available in this build") from err
        raise RacbfError(f"data source {source!r} needs the package {err.name!r}") from err
    func = getattr(module, func_name)
    try:
        inspect.signature(func).bind(path, **options)
    except TypeError as err:
        known = [p for p in inspect.signature(func).parameters if p != "path"]
        raise RacbfError(f"data source {source!r}: {err} (options: {', '.join(known)})") from err
    return func(path, **options)
