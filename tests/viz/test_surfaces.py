"""Responsibility surfaces (paper Fig. 3): grids, masks and scoring with any γ."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from PIL import Image

from racbf.atomic import output_dir
from racbf.config import load_config
from racbf.pipelines.surfaces import plot_surfaces
from racbf.viz.surfaces import (
    MAX_GRID_POINTS,
    SURFACE_SCENES,
    SurfaceConfig,
    responsibility_surface,
    surface_figure,
    surface_scene,
)

COARSE = SurfaceConfig(speeds=(0.0, 10.0), half_width=12.0, resolution=2.0)


def relative_gamma(scene, t_idx, i_idx, j_idx):
    """γ_i = x_j − x_i (+ a tenth of y_j − y_i): a closed form of the other car's position."""
    d = scene.states[j_idx, t_idx, :2] - scene.states[i_idx, t_idx, :2]
    return d[:, 0] + 0.1 * d[:, 1], -(d[:, 0] + 0.1 * d[:, 1])


def _box(state, extent):
    from shapely.geometry import Polygon

    c, s = math.cos(state[3]), math.sin(state[3])
    hl, hw = 0.5 * extent[0], 0.5 * extent[1]
    return Polygon(
        [
            (state[0] + c * dx - s * dy, state[1] + s * dx + c * dy)
            for dx, dy in ((hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw))
        ]
    )


@pytest.mark.parametrize("name", SURFACE_SCENES)
def test_grid_points_are_on_the_road_and_clear_of_the_ego(name):
    shapely = pytest.importorskip("shapely")
    scene, xs, ys = surface_scene(name, 5.0, COARSE)
    assert scene.num_steps == len(xs) * len(ys)
    road = shapely.union_all([shapely.Polygon(p) for p in scene.map.drivable_areas])
    ego = _box(scene.states[0, 0], scene.extents[0])
    valid = scene.valid[1]
    assert 5 < valid.sum() < valid.size
    for g in range(scene.num_steps):
        other = _box(scene.states[1, g], scene.extents[1])
        if valid[g]:
            assert road.contains(shapely.Point(scene.states[1, g, :2]))
            assert not other.intersects(ego)
        elif road.contains(shapely.Point(scene.states[1, g, :2])) and name == "two_lane":
            assert other.intersects(ego)  # on this road, only overlap with the ego is masked
    assert np.allclose(scene.states[1, :, 2], 5.0)
    assert np.allclose(scene.states[0, :, 2], 5.0 if name == "two_lane" else 0.0)
    heading = -np.pi / 2 if name == "intersection_crossing" else 0.0
    assert np.allclose(scene.states[1, :, 3], heading)


@pytest.mark.parametrize(
    "half_width, resolution",
    [(25.0, 1.0), (35.0, 0.1), (35.4, 0.1), (1000.0, 1e-4), (1e300, 1e-300)],
)
def test_the_grid_is_bounded_before_it_is_allocated(half_width, resolution):
    """A config is accepted exactly when its grid (np.arange per axis, as surface_scene lays
    it out) has at most MAX_GRID_POINTS points; ±1000 m at 0.1 mm would be 4e14 points."""
    side = np.ceil((2 * half_width + resolution / 2) / resolution)  # np.arange's length
    if side < 1e6:
        side = len(np.arange(-half_width, half_width + resolution / 2, resolution))
    if side**2 > MAX_GRID_POINTS:
        match = f"over {MAX_GRID_POINTS}: raise --resolution or lower --half-width"
        with pytest.raises(ValueError, match=match):
            SurfaceConfig(half_width=half_width, resolution=resolution)
        return
    config = SurfaceConfig(speeds=(5.0,), half_width=half_width, resolution=resolution)
    if side <= 100:  # the layout itself (a grid near the bound takes seconds to mask)
        scene, xs, ys = surface_scene("two_lane", 5.0, config)
        assert len(xs) == len(ys) == side and scene.num_steps == side**2


def test_surface_values_follow_the_grid():
    surface = responsibility_surface("two_lane", 10.0, relative_gamma, COARSE)
    gx, gy = np.meshgrid(surface.xs - surface.ego_state[0], surface.ys - surface.ego_state[1])
    finite = np.isfinite(surface.gamma)
    assert finite.sum() > 10
    assert np.allclose(surface.gamma[finite], (gx + 0.1 * gy)[finite])
    fig = surface_figure([surface, responsibility_surface("two_lane", 0.0, relative_gamma, COARSE)])
    assert len(fig.axes) == 3  # two panels and the colour bar


def test_plot_surfaces_with_a_trained_run_layout(tmp_path):
    from racbf.learn.annotate import SceneGamma
    from racbf.learn.checkpoint import save_state_dict
    from racbf.learn.config import TrainConfig, config_to_yaml
    from racbf.learn.deploy import load_gamma_model
    from racbf.learn.model import GammaNet, ModelConfig

    run = tmp_path / "run"
    run.mkdir()
    config = TrainConfig(model=ModelConfig(encoder="small_cnn"))  # a raster model
    torch.manual_seed(0)
    save_state_dict(GammaNet(config.model, len(config.raster.channels)), run / "model.pt")
    (run / "config.yaml").write_text(config_to_yaml(config))
    gamma_fn = SceneGamma(load_gamma_model(run))
    out = tmp_path / "S"
    with output_dir(out) as staging:
        written = plot_surfaces(gamma_fn, staging, COARSE, progress=False)
    assert sorted(p.name for p in written) == sorted(
        [f"surface_{n}.png" for n in SURFACE_SCENES] + ["surfaces.npz", "config.yaml"]
    )
    assert load_config(SurfaceConfig, out / "config.yaml") == COARSE
    data = np.load(out / "surfaces.npz")
    for name in SURFACE_SCENES:
        grid = data[f"{name}_gamma"]
        assert grid.shape == (2, len(data[f"{name}_ys"]), len(data[f"{name}_xs"]))
        assert np.isfinite(grid).sum() > 5
        with Image.open(out / f"surface_{name}.png") as image:
            assert image.format == "PNG"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["S", "run"]
