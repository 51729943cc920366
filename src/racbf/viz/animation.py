"""Animated GIFs of closed-loop rollouts: map, every agent's box, the ego highlighted."""

from __future__ import annotations

import io

import numpy as np

from racbf.data.scene import Scene
from racbf.geometry import box_corners_np
from racbf.viz.drawing import ANIMATION_STYLE, draw_map

EGO_COLOR, OTHER_COLOR, CRASH_COLOR = "#f2b01e", "#3b6fb6", "#d62728"


def rollout_gif(
    scene: Scene,
    *,
    title: str = "",
    ego_id: str = "ego",
    collision_time: float | None = None,
    view_m: float = 60.0,
    fps: int = 10,
) -> bytes:
    """A looping GIF following the ego through ``scene``, one frame per step (the ego red from
    ``collision_time`` on): its bytes."""
    frames = _frames(scene, title, ego_id, collision_time, view_m)
    return _encode_gif(frames, fps)


def _frames(
    scene: Scene, title: str, ego_id: str, collision_time: float | None, view_m: float
) -> list[np.ndarray]:
    """``[T]`` RGB frames ``[H, W, 3]`` uint8 drawn with matplotlib's Agg canvas."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    ego = scene.agent_ids.index(ego_id)
    fig, ax = plt.subplots(figsize=(4.2, 4.2), dpi=72)
    draw_map(ax, scene.map, ANIMATION_STYLE)
    patches = []
    for a in range(scene.num_agents):
        color = EGO_COLOR if a == ego else OTHER_COLOR
        patch = Polygon(np.zeros((4, 2)), closed=True, facecolor=color, edgecolor="k", lw=0.5)
        ax.add_patch(patch)
        patches.append(patch)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    (trail,) = ax.plot([], [], color=EGO_COLOR, lw=1.5)
    label = ax.set_title(title, fontsize=8)
    frames = []
    for t in range(scene.num_steps):
        for a, patch in enumerate(patches):
            visible = bool(scene.valid[a, t])
            patch.set_visible(visible)
            if visible:
                patch.set_xy(box_corners_np(scene.states[a, t], scene.extents[a]))
        crashed = collision_time is not None and scene.timestamps[t] >= collision_time - 1e-9
        patches[ego].set_facecolor(CRASH_COLOR if crashed else EGO_COLOR)
        trail.set_data(scene.states[ego, : t + 1, 0], scene.states[ego, : t + 1, 1])
        cx, cy = scene.states[ego, t, :2]
        ax.set_xlim(cx - view_m / 2, cx + view_m / 2)
        ax.set_ylim(cy - view_m / 2, cy + view_m / 2)
        label.set_text(
            f"{title}  t = {scene.timestamps[t]:.1f} s" + ("  collision" if crashed else "")
        )
        fig.canvas.draw()
        # the Agg canvas (matplotlib.use above) has buffer_rgba; FigureCanvasBase's stub lacks it
        frames.append(np.asarray(fig.canvas.buffer_rgba())[..., :3].copy())  # type: ignore[attr-defined]
    plt.close(fig)
    return frames


def _encode_gif(frames: list[np.ndarray], fps: int) -> bytes:
    """GIF bytes of ``frames`` on one shared palette of at most 255 colours, taken from every
    10th frame and the last (where a crash shows), mapped without dithering: the few flat colours
    of these drawings come through, and it is several times faster than a palette per frame."""
    from PIL import Image

    sample = np.concatenate([*frames[::10], frames[-1]], axis=0)
    palette = Image.fromarray(sample).quantize(
        colors=255, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE
    )
    images = [
        Image.fromarray(f).quantize(palette=palette, dither=Image.Dither.NONE) for f in frames
    ]
    buffer = io.BytesIO()
    images[0].save(
        buffer,
        format="GIF",
        save_all=True,
        append_images=images[1:],
        duration=round(1000 / fps),
        loop=0,
    )
    return buffer.getvalue()
