"""Semantic rasters against shapely geometry (racbf.data.raster)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from shapely import affinity
from shapely.geometry import LineString, Point, Polygon, box

from racbf.data.raster import CHANNELS, RasterConfig, SceneRasterizer
from racbf.data.scene import Lane, Scene, SceneMap
from racbf.errors import RacbfError

DRIVE = Polygon([(60, 20), (160, 30), (150, 90), (70, 80)])
CROSS = Polygon([(100, 40), (106, 40), (106, 60), (100, 60)])
LANE = np.array([[60.0, 50.0], [120.0, 55.0], [160.0, 70.0]])


def make_scene(poses: np.ndarray, extents: np.ndarray, rotate: float = 0.0) -> Scene:
    """Scene of fixed agents at ``poses [A, 3]`` (x, y, θ) for 2 steps, the whole world
    rotated by ``rotate`` about the origin and shifted by (7, -3)."""
    c, s = np.cos(rotate), np.sin(rotate)
    rot = np.array([[c, -s], [s, c]])

    def move(xy):
        return np.asarray(xy, dtype=float) @ rot.T + [7.0, -3.0]

    a = len(poses)
    states = np.zeros((a, 2, 4))
    states[:, :, :2] = move(poses[:, :2])[:, None]
    states[:, :, 3] = (poses[:, 2] + rotate)[:, None]
    scene_map = SceneMap(
        drivable_areas=[move(DRIVE.exterior.coords)],
        lanes=[Lane(move(LANE))],
        crossings=[move(CROSS.exterior.coords)],
    )
    return Scene(
        "raster",
        0.1,
        np.array([0.0, 0.1]),
        [str(k) for k in range(a)],
        ["vehicle"] * a,
        extents,
        states,
        np.zeros((a, 2, 2)),
        np.ones((a, 2), bool),
        scene_map,
    )


POSES = np.array([[100.0, 50.0, 0.7], [106.0, 54.0, 1.1], [112.0, 62.0, -0.3], [400, 400, 0]])
EXTENTS = np.array([[4.5, 2.0], [5.0, 2.2], [4.0, 1.8], [4.0, 2.0]])


def pixel_centres_world(config: RasterConfig, pose) -> np.ndarray:
    """World coordinates of pixel centres, ``[H, W, 2]``, from the documented image frame."""
    n, res = config.size_px, config.resolution_m_per_px
    col = (np.arange(n) + 0.5 - n * config.agent_offset[0]) * res
    row = (n * config.agent_offset[1] - np.arange(n) - 0.5) * res
    x, y = np.meshgrid(col, row)
    c, s = np.cos(pose[2]), np.sin(pose[2])
    return np.stack([pose[0] + c * x - s * y, pose[1] + s * x + c * y], -1)


def box_polygon(pose, extent) -> Polygon:
    shape = box(-extent[0] / 2, -extent[1] / 2, extent[0] / 2, extent[1] / 2)
    shape = affinity.rotate(shape, pose[2], origin=(0, 0), use_radians=True)
    return affinity.translate(shape, pose[0], pose[1])


def expected_mask(world: np.ndarray, shape: Polygon, margin: float = 1e-6):
    """(inside, unsure) masks of pixel centres; unsure ones lie on the border."""
    pts = [Point(p) for p in world.reshape(-1, 2)]
    inside = np.array([shape.contains(p) for p in pts]).reshape(world.shape[:2])
    near = np.array([shape.exterior.distance(p) < margin for p in pts]).reshape(world.shape[:2])
    return inside, near


def test_boxes_land_on_the_right_pixels():
    config = RasterConfig(size_px=64, resolution_m_per_px=0.5)
    scene = make_scene(POSES, EXTENTS)
    out = SceneRasterizer(scene, config).render([0, 1], [1, 0], [1, 2])
    assert out.shape == (2, len(CHANNELS), 64, 64) and out.dtype == torch.float32
    for q, (i, j, other) in enumerate([(0, 1, 2), (1, 2, 0)]):
        world = pixel_centres_world(config, POSES[i])
        for channel, agent in (("agent_i", i), ("agent_j", j), ("others", other)):
            want, unsure = expected_mask(world, box_polygon(POSES[agent], EXTENTS[agent]))
            got = out[q, CHANNELS.index(channel)].numpy() > 0.5
            assert want.any()
            assert np.array_equal(got[~unsure], want[~unsure]), channel


def test_map_layers_match_the_polygons():
    config = RasterConfig(size_px=64, resolution_m_per_px=1.0)
    scene = make_scene(POSES, EXTENTS)
    out = SceneRasterizer(scene, config).render([0], [0])[0].numpy()
    world = pixel_centres_world(config, POSES[0]).reshape(-1, 2)
    pts = [Point(p) for p in world]
    for name, shape in (("drivable", DRIVE), ("crossings", CROSS)):
        layer = out[CHANNELS.index(name)].reshape(-1)
        depth = np.array(
            [shape.exterior.distance(p) * (1 if shape.contains(p) else -1) for p in pts]
        )
        assert (layer[depth > 1.5] > 0.99).all() and (layer[depth < -1.5] < 0.01).all()
        assert (depth > 1.5).any() and (depth < -1.5).any()
    lines = out[CHANNELS.index("lane_lines")].reshape(-1)
    dist = np.array([LineString(LANE).distance(p) for p in pts])
    assert (lines[dist > 2.0] == 0).all() and (lines[dist < 0.3] > 0.05).all()


def test_raster_is_invariant_to_rotating_the_world():
    config = RasterConfig(size_px=48, resolution_m_per_px=0.75)
    q = ([0, 2, 1], [0, 1, 1], [1, 0, 2])
    base = SceneRasterizer(make_scene(POSES, EXTENTS), config).render(*q)
    turned = SceneRasterizer(make_scene(POSES, EXTENTS, rotate=2.1), config).render(*q)
    agents = [CHANNELS.index(c) for c in ("agent_i", "agent_j", "others")]
    differ = (base[:, agents] != turned[:, agents]).float().mean()
    assert differ < 0.002  # only pixel centres on a box border may flip
    maps = [CHANNELS.index(c) for c in ("drivable", "lane_lines", "crossings")]
    assert (base[:, maps] - turned[:, maps]).abs().mean() < 0.02


def test_without_other_agent_and_channel_choice():
    scene = make_scene(POSES, EXTENTS)
    full = SceneRasterizer(scene).render([0, 0], [0, 0], [1, 1])
    alone = SceneRasterizer(scene).render([0, 0], [0, 0])
    j, others = CHANNELS.index("agent_j"), CHANNELS.index("others")
    assert alone[:, j].sum() == 0 and full[:, j].sum() > 0
    assert torch.equal(alone[:, others], torch.maximum(full[:, j], full[:, others]))
    picked = SceneRasterizer(scene, RasterConfig(channels=("agent_i", "drivable"))).render([0], [0])
    assert torch.equal(picked[0, 0], full[0, CHANNELS.index("agent_i")])
    assert torch.equal(picked[0, 1], full[0, CHANNELS.index("drivable")])
    assert 0.0 <= float(full.min()) and float(full.max()) <= 1.0


def test_batch_equals_single_queries_and_paper_preset():
    scene = make_scene(POSES, EXTENTS)
    raster = SceneRasterizer(scene)
    batch = raster.render([0, 1, 2], [0, 1, 0], [1, 0, 0])
    for k, (i, t, j) in enumerate([(0, 0, 1), (1, 1, 0), (2, 0, 0)]):
        assert torch.equal(batch[k], raster.render([i], [t], [j])[0])
    paper = RasterConfig.paper()
    assert (paper.size_px, paper.resolution_m_per_px) == (224, 0.5)
    assert SceneRasterizer(scene, paper).render([0], [0]).shape == (1, 6, 224, 224)


def test_scene_without_map_and_bad_config():
    scene = make_scene(POSES, EXTENTS)
    bare = Scene(
        scene.scene_id,
        scene.dt,
        scene.timestamps,
        scene.agent_ids,
        scene.agent_types,
        scene.extents,
        scene.states,
        scene.inputs,
        scene.valid,
        None,
    )
    out = SceneRasterizer(bare).render([0], [0])
    assert out[:, :3].sum() == 0 and out[:, 3].sum() > 0
    with pytest.raises(ValueError, match="unknown raster channels"):
        RasterConfig(channels=("drivable", "sky"))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_matches_cpu():
    scene = make_scene(POSES, EXTENTS)
    q = ([0, 2, 1], [0, 1, 1], [1, 0, 2])
    cpu = SceneRasterizer(scene).render(*q)
    gpu = SceneRasterizer(scene, device="cuda").render(*q)
    assert gpu.device.type == "cuda"
    assert (gpu.cpu() - cpu).abs().max() < 1e-4


def far_map_scene(scale: float) -> Scene:
    """Agent 0 of :data:`POSES` on a map whose drivable strip, crossing and slanted lane line
    reach out to ``scale`` metres (not shifted or rotated)."""
    drive = np.array([[60.0, 20.0], [scale, 20.0], [scale, 90.0], [60.0, 90.0]])
    cross = np.array([[95.0, -scale], [101.0, -scale], [101.0, scale], [95.0, scale]])
    line = np.array([[60.0, 40.0], [scale, 40.0 + 0.2 * (scale - 60.0)]])
    scene = make_scene(POSES[:1], EXTENTS[:1])
    states = scene.states.copy()
    states[0, :, :2], states[0, :, 3] = POSES[0, :2], POSES[0, 2]
    return Scene(
        scene.scene_id,
        scene.dt,
        scene.timestamps,
        scene.agent_ids,
        scene.agent_types,
        scene.extents,
        states,
        scene.inputs,
        scene.valid,
        SceneMap([drive], [Lane(line)], [cross]),
    )


@pytest.mark.parametrize("scale", [1e7, 1e12, 1e14])
def test_far_away_map_coordinates_do_not_wrap_around(scale):
    """An int32 cast of 1e12 m in pixels wraps around: the layers must still match shapely."""
    config = RasterConfig(size_px=64, resolution_m_per_px=1.0)
    out = SceneRasterizer(far_map_scene(scale), config).render([0], [0])[0].numpy()
    world = pixel_centres_world(config, POSES[0]).reshape(-1, 2)
    x, y = world[:, 0], world[:, 1]
    drive_depth = np.minimum.reduce([x - 60.0, y - 20.0, 90.0 - y])  # the far edge is off-image
    cross_depth = np.minimum(x - 95.0, 101.0 - x)
    drivable = out[CHANNELS.index("drivable")].reshape(-1)
    crossing = out[CHANNELS.index("crossings")].reshape(-1)
    assert (drivable[drive_depth > 1.5] > 0.99).all() and (
        drivable[drive_depth < -1.5] < 0.01
    ).all()
    assert (crossing[cross_depth > 1.5] > 0.99).all() and (
        crossing[cross_depth < -1.5] < 0.01
    ).all()
    assert (drive_depth > 1.5).any() and (drive_depth < -1.5).any() and (cross_depth > 1.5).any()
    line_dist = np.abs(0.2 * (x - 60.0) - (y - 40.0)) / np.hypot(0.2, 1.0)  # x > 60 here
    lines = out[CHANNELS.index("lane_lines")].reshape(-1)
    assert (lines[line_dist > 2.0] == 0).all() and (lines[line_dist < 0.3] > 0.05).all()
    assert (line_dist < 0.3).any()


def test_non_finite_and_absurd_map_coordinates_are_refused():
    scene = far_map_scene(200.0)
    scene.map.drivable_areas[0][1, 0] = np.nan
    with pytest.raises(
        RacbfError, match="scene 'raster': map polygon or polyline has non-finite coordinates"
    ):
        SceneRasterizer(scene, RasterConfig(size_px=16))
    with pytest.raises(RacbfError, match="map coordinates lie 2e\\+300 px from the scene's agents"):
        SceneRasterizer(far_map_scene(1e300), RasterConfig(size_px=16))


def test_a_cached_map_bitmap_gives_the_same_rasters():
    """A closed loop reuses the map bitmap drawn for an earlier step (drawn with a margin):
    rasters of the grown scene must match a rasterizer that draws its own."""
    config = RasterConfig(size_px=64, resolution_m_per_px=0.5)
    near = make_scene(POSES[:3], EXTENTS[:3])
    first = SceneRasterizer(near, config, map_margin_m=40.0)
    assert first.map_bitmap is not None
    own = SceneRasterizer(near, config).map_bitmap
    assert own is not None and first.map_bitmap.image.shape[1] > own.image.shape[1]
    moved = near.states.copy()
    moved[:, 1, :2] += [12.0, 9.0]  # the agents drive on: the scene's bounds grow
    grown = Scene(**{**near.__dict__, "states": moved})
    reused = SceneRasterizer(grown, config, map_bitmap=first.map_bitmap)
    assert reused.map_bitmap is first.map_bitmap  # covered, so not drawn again
    fresh = SceneRasterizer(grown, config)
    agents, steps = np.array([0, 1, 2, 0, 2]), np.array([0, 0, 1, 1, 1])
    a, b = reused.render(agents, steps), fresh.render(agents, steps)
    # the two bitmaps' pixel grids are offset by a fraction of a (supersampled) pixel, so
    # anti-aliased edge pixels may differ a little; a misplaced map would differ by ~1
    assert float((a - b).abs().max()) < 0.1
    assert float((a - b).abs().mean()) < 1e-3
    # beyond the cached area the bitmap is drawn anew
    far = moved.copy()
    far[:, 1, :2] += 200.0
    away = SceneRasterizer(
        Scene(**{**near.__dict__, "states": far}), config, map_bitmap=first.map_bitmap
    )
    assert away.map_bitmap is not first.map_bitmap
