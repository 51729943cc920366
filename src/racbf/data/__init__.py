"""Data layer: recorded or simulated traffic -> :class:`Scene` (fitted states and inputs),
interaction pairs and semantic rasters (paper Sec. V-B).

``load_scenes(source, path, **options)`` picks a source adapter (``av2``, ``nuscenes``, ``csv``,
``sim``); nothing downstream knows which dataset a scene came from.
"""

from racbf.data.loader import SOURCES, load_scenes
from racbf.data.pairs import pairs
from racbf.data.prepared import load_prepared, save_prepared
from racbf.data.scene import AGENT_TYPES, Lane, Scene, SceneMap

__all__ = [
    "AGENT_TYPES",
    "SOURCES",
    "Lane",
    "Scene",
    "SceneMap",
    "load_prepared",
    "load_scenes",
    "pairs",
    "save_prepared",
]
