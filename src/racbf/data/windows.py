"""Cutting long recordings into windows: each a :class:`~racbf.data.scene.Scene` of its own.

A recording longer than ``window_s`` becomes the windows starting at 0, ``stride_s``,
2·``stride_s``, … that fit in it, plus one window ending at the recording's end when the last
of those stops short of it (so every step is in some window). A window's ``scene_id`` is
``<recording id>@<start seconds>`` (e.g. ``scene-0061@5``, ``…@9.9``); its timestamps keep the
recording's clock (seconds since the recording's first timestamp), so any output joins back to
the raw file. A recording no longer than ``window_s`` stays whole, with no ``@``.

Defaults (``racbf.data.load_scenes(..., window_s=10, stride_s=5)``): 10 s windows every 5 s,
the closed-loop horizon of Table 1; ``window_s=0`` keeps every recording whole. Windows of
one recording overlap, so splits for validation go by :func:`recording_id`, never by window.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from racbf.data.scene import Scene

WINDOW_S = 10.0
STRIDE_S = 5.0


def recording_id(scene_id: str) -> str:
    """The recording a scene (or window ``<id>@<start>``) was cut from."""
    return scene_id.rsplit("@", 1)[0] if "@" in scene_id else scene_id


def window_starts(num_steps: int, dt: float, window_s: float, stride_s: float) -> list[int]:
    """First step of each window of a recording of ``num_steps`` steps (module docstring)."""
    length = round(window_s / dt) + 1  # steps per window, both ends included
    if window_s <= 0 or num_steps <= length:
        return [0]
    stride = max(1, round(stride_s / dt))
    starts = list(range(0, num_steps - length + 1, stride))
    if starts[-1] + length < num_steps:
        starts.append(num_steps - length)
    return starts


def cut_windows(
    scene: Scene, window_s: float = WINDOW_S, stride_s: float = STRIDE_S
) -> list[Scene]:
    """``scene`` cut into windows (or ``[scene]`` when it is short); agents never valid in a
    window are dropped from it."""
    if window_s < 0 or not stride_s > 0 or not np.isfinite([window_s, stride_s]).all():
        raise ValueError(f"window_s must be ≥ 0 and stride_s > 0 (got {window_s}, {stride_s})")
    starts = window_starts(scene.num_steps, scene.dt, window_s, stride_s)
    if len(starts) == 1:
        return [scene]
    length = round(window_s / scene.dt) + 1
    return [_window(scene, s, s + length) for s in starts]


def _window(scene: Scene, a: int, b: int) -> Scene:
    keep = scene.valid[:, a:b].any(axis=1)
    start = float(scene.timestamps[a])
    return replace(
        scene,
        scene_id=f"{recording_id(scene.scene_id)}@{start:g}",
        timestamps=scene.timestamps[a:b].copy(),
        agent_ids=[i for i, k in zip(scene.agent_ids, np.asarray(keep), strict=True) if k],
        agent_types=[t for t, k in zip(scene.agent_types, np.asarray(keep), strict=True) if k],
        extents=scene.extents[keep],
        states=scene.states[keep, a:b],
        inputs=scene.inputs[keep, a:b],
        valid=scene.valid[keep, a:b],
    )
