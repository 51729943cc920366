"""``racbf plot surface``: responsibility surfaces γ(ego) over the other car's position (Fig. 3).

Outputs of :func:`plot_surfaces`: ``surface_<scene>.png`` per scene, ``surfaces.npz`` (the γ
grids) and ``config.yaml`` (the :class:`~racbf.viz.surfaces.SurfaceConfig`).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from racbf import atomic
from racbf.config import config_to_yaml
from racbf.forensics.verdict import GammaFn, VerdictConfig
from racbf.viz.forensics_figure import save_figure
from racbf.viz.surfaces import (
    SURFACE_SCENES,
    SurfaceConfig,
    responsibility_surface,
    surface_figure,
)


def plot_surfaces(
    gamma_fn: GammaFn,
    out_dir: Path,
    config: SurfaceConfig | None = None,
    scenes: Sequence[str] | None = None,
    progress: bool = True,
    with_config: bool = True,
    verdict: VerdictConfig | None = None,
) -> list[Path]:
    """Write the surfaces of ``gamma_fn`` into the existing folder ``out_dir``; returns the
    written paths. ``verdict``: the model's α, barrier and γ bound (the second value of
    :func:`racbf.pipelines.forensics.load_gamma`), for the γ in force."""
    from rich.progress import Progress

    config = config or SurfaceConfig()
    names = list(scenes or SURFACE_SCENES)
    arrays: dict[str, np.ndarray] = {}
    written = []
    with Progress(transient=True, disable=not progress) as bar:
        task = bar.add_task("surfaces", total=len(names) * len(config.speeds))
        for name in names:
            panels = []
            for speed in config.speeds:
                panels.append(responsibility_surface(name, speed, gamma_fn, config, verdict))
                bar.advance(task)
            written.append(out_dir / f"surface_{name}.png")
            save_figure(surface_figure(panels), written[-1])
            arrays[f"{name}_gamma"] = np.stack([p.gamma for p in panels])
            arrays[f"{name}_xs"], arrays[f"{name}_ys"] = panels[0].xs, panels[0].ys
    arrays["speeds"] = np.asarray(config.speeds, dtype=float)
    with atomic.output_file(out_dir / "surfaces.npz") as tmp, open(tmp, "wb") as handle:
        np.savez(handle, **arrays)  # type: ignore[arg-type]  # numpy 2.4's stubs: allow_pickle
    written.append(out_dir / "surfaces.npz")
    if with_config:
        atomic.write_text(out_dir / "config.yaml", config_to_yaml(config))
        written.append(out_dir / "config.yaml")
    return sorted(written)
