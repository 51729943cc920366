"""The rollout GIF: one frame per step, the view on the ego, the crash shown from its time on."""

from __future__ import annotations

import io

import numpy as np
import pytest

pytest.importorskip("matplotlib")
from PIL import Image

from racbf.data.scene import Scene
from racbf.viz.animation import CRASH_COLOR, EGO_COLOR, OTHER_COLOR, rollout_gif

STEPS, DT = 12, 0.1


def _scene() -> Scene:
    """The ego at 10 m/s along x; a second car 8 m ahead at 4 m/s, seen from step 3 on."""
    t = np.arange(STEPS) * DT
    states = np.zeros((2, STEPS, 4))
    states[0, :, 0], states[0, :, 2] = 10.0 * t, 10.0
    states[1, :, 0], states[1, :, 2] = 8.0 + 4.0 * t, 4.0
    valid = np.ones((2, STEPS), bool)
    valid[1, :3] = False
    return Scene(
        scene_id="two-cars",
        dt=DT,
        timestamps=t,
        agent_ids=["ego", "lead"],
        agent_types=["vehicle", "vehicle"],
        extents=np.array([[4.5, 1.9], [4.5, 1.9]]),
        states=states,
        inputs=np.zeros((2, STEPS, 2)),
        valid=valid,
    )


def _rgb(hex_color: str) -> np.ndarray:
    return np.array([int(hex_color[k : k + 2], 16) for k in (1, 3, 5)])


def _has(frame: np.ndarray, hex_color: str, tol: int = 12) -> np.ndarray:
    """``[H, W]`` mask of the pixels within ``tol`` of the colour in every channel."""
    return (np.abs(frame.astype(int) - _rgb(hex_color)) <= tol).all(-1)


def _decode(gif: bytes) -> tuple[list[np.ndarray], list[int], int]:
    image = Image.open(io.BytesIO(gif))
    frames, durations = [], []
    for k in range(image.n_frames):
        image.seek(k)
        frames.append(np.asarray(image.convert("RGB")))
        durations.append(image.info["duration"])
    return frames, durations, image.info.get("loop", -1)


def test_one_frame_per_step_looping_at_fps() -> None:
    frames, durations, loop = _decode(rollout_gif(_scene(), fps=10))
    assert len(frames) == STEPS
    assert durations == [100] * STEPS
    assert loop == 0


def test_the_view_follows_the_ego_and_the_crash_shows_from_its_time() -> None:
    crash_at = 0.75  # between steps 7 and 8
    frames, _, _ = _decode(rollout_gif(_scene(), collision_time=crash_at))
    height, width, _ = frames[0].shape
    for k, frame in enumerate(frames):
        ego_pixels = _has(frame, CRASH_COLOR if k * DT >= crash_at else EGO_COLOR)
        assert ego_pixels.any(), k
        # the ego box stays at the centre of every frame while it drives 1.1 m
        rows, cols = np.nonzero(ego_pixels)
        assert abs(cols.mean() - width / 2) < 0.1 * width, k
        assert abs(rows.mean() - height / 2) < 0.1 * height, k
        assert _has(frame, CRASH_COLOR).any() == (k * DT >= crash_at), k
        # the lead car is drawn only where it is observed
        assert _has(frame, OTHER_COLOR).any() == (k >= 3), k
