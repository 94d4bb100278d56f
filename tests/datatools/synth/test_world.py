"""World generator, texture colours, camera geometry: the properties later measurements rely on."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from scipy import ndimage

from datatools.synth.camera import Camera, Exposure
from datatools.synth.texture import DETAIL_AMPLITUDE, SHADE_V_MAX, SUN_V_MIN
from datatools.synth.world import GRASS, PARKING, PAVEMENT, World, WorldConfig


@pytest.fixture(scope="module")
def world() -> World:
    return World.generate(11, 160.0)


def test_same_seed_same_world_other_seed_other_but_similar() -> None:
    a, b, c = World.generate(5, 200.0), World.generate(5, 200.0), World.generate(6, 200.0)
    assert np.array_equal(a.terrain, b.terrain) and np.array_equal(a.solid_height, b.solid_height)
    assert a.sun_azimuth == b.sun_azimuth
    assert not np.array_equal(a.terrain, c.terrain)
    for cls in (GRASS, PAVEMENT, PARKING):
        assert abs((a.terrain == cls).mean() - (c.terrain == cls).mean()) < 0.15
    for w in (a, c):
        assert 0.25 < (w.terrain == GRASS).mean() < 0.75
        assert (w.terrain == PARKING).mean() > 0.03
        assert 0.02 < (w.solid_height > 0).mean() < 0.3
        assert 0.5 < w.sunny.mean() < 0.95


def test_colours_meet_the_paper_thresholds_before_jitter(world: World) -> None:
    tex = world.texture()
    hsv = cv2.cvtColor(tex.bgr, cv2.COLOR_BGR2HSV).astype(int)
    ground = world.solid_height <= 0
    lit, shade = ground & world.sunny, ground & ~world.sunny
    # every sunlit drivable surface V >= 120 and every shaded one <= 80 (+1 for HSV round-trip)
    assert hsv[..., 2][lit].min() >= SUN_V_MIN - 1
    assert hsv[..., 2][shade].max() <= SHADE_V_MAX + 1
    healthy = ground & (world.terrain == GRASS) & ~tex.worn & ~tex.leaves
    h, s = hsv[..., 0][healthy], hsv[..., 1][healthy]
    assert h.min() >= 35 and h.max() <= 80 and s.min() >= 80
    # worn patches exist (labels must have something to get wrong) but are a minority of the lawn
    worn = (tex.worn & (world.terrain == GRASS)).sum() / (world.terrain == GRASS).sum()
    assert 0.03 < worn < 0.25
    park = lit & (world.terrain == PARKING)
    assert np.median(hsv[..., 2][park]) >= 160 and np.median(hsv[..., 1][park]) < 30  # light concrete


def test_obstacles_are_at_least_0_6_m_wide(world: World) -> None:
    # the map edge is a wall (the camera and the robot treat it so): pieces cut by it join it
    solid = np.pad(world.solid_height > 0, 1, constant_values=True)
    labels, n = ndimage.label(solid)
    inner = ndimage.distance_transform_edt(solid)  # cells to the nearest free cell
    widest_disc = ndimage.maximum(inner, labels, index=np.arange(1, n + 1))
    width_m = (2 * np.asarray(widest_disc) - 1) * world.m_per_cell
    assert n > 50 and width_m.min() >= 0.6


def test_thin_obstacles_cover_3_px_at_5_m_in_a_64_px_image(world: World) -> None:
    # Stand 5 m from the smallest obstacles (trunks, shrubs), face them, and count the columns they fill.
    solid = world.solid_height > 0
    labels, n = ndimage.label(solid)
    sizes = np.asarray(ndimage.sum(solid, labels, index=np.arange(1, n + 1)))
    cam = Camera((64, 48))
    widths = []
    for comp in np.argsort(sizes)[:12] + 1:
        rr, cc = np.nonzero(labels == comp)
        if rr.min() == 0 or cc.min() == 0 or rr.max() == world.shape[0] - 1 or cc.max() == world.shape[1] - 1:
            continue
        centre = world.cell_to_world(np.array([rr.mean(), cc.mean()]))
        radius = 0.5 * (max(np.ptp(rr), np.ptp(cc)) + 1) * world.m_per_cell
        for angle in np.linspace(0, 2 * math.pi, 8, endpoint=False):
            pose = np.array([centre[0] - 5 * math.cos(angle), centre[1] - 5 * math.sin(angle), angle])
            d_s = cam.march(world, pose, cam._col_dir, cam._march)[0]
            centre_col = d_s[28:36]
            if not (np.isfinite(centre_col).any() and abs(np.min(centre_col) - (5 - radius)) < 0.4):
                continue  # something else is in front
            widths.append(int(np.sum(np.abs(d_s - (5 - radius)) < radius + 0.4)))
            break
    assert len(widths) >= 3
    assert min(widths) >= 3, widths


def test_ground_detail_is_finer_than_a_cell(world: World) -> None:
    free = np.argwhere((world.terrain == GRASS) & (world.obstacle_distance() > 15))
    rc = free[len(free) // 2]
    xy = world.cell_to_world(rc)
    cam = Camera((640, 480))
    pose = np.array([xy[0], xy[1], 0.3])
    img = cam.render(world, pose, Exposure())
    lum = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32)
    bottom = lum[400:, 200:440]
    high_pass = bottom - cv2.GaussianBlur(bottom, (0, 0), 6)
    # the same view without the detail pattern: only the bilinear cell texture is left
    flat = cam._k_detail.copy()
    cam._k_detail[:] = 0
    img0 = cam.render(world, pose, Exposure())
    cam._k_detail[:] = flat
    lum0 = cv2.cvtColor(img0, cv2.COLOR_BGR2GRAY).astype(np.float32)[400:, 200:440]
    high0 = lum0 - cv2.GaussianBlur(lum0, (0, 0), 6)
    px_per_cell = cam.f * world.m_per_cell / cam.ground_distance[479, 320]
    assert px_per_cell > 60  # a 0.25 m cell spans ~100 px at the bottom of a 640x480 frame
    assert high_pass.std() > 3 * max(high0.std(), 0.3)
    assert DETAIL_AMPLITUDE > 0


def test_shadows_fall_away_from_the_sun(world: World) -> None:
    tall = world.solid_height >= 4.0  # buildings
    dx, dy = world.sun_direction
    k = int(round(1.5 / world.m_per_cell))
    away = np.roll(tall, (-int(round(k * dy)), -int(round(k * dx))), axis=(0, 1)) & ~(world.solid_height > 0)
    toward = np.roll(tall, (int(round(k * dy)), int(round(k * dx))), axis=(0, 1)) & ~(world.solid_height > 0)
    assert (~world.sunny[away]).mean() > 0.9
    assert world.sunny[toward].mean() > 0.6


def test_camera_geometry_and_jpeg(world: World) -> None:
    cam = Camera((160, 120))
    assert 0.5 < cam.horizon_row / 120 < 0.6
    xy = world.cell_to_world(np.argwhere(world.obstacle_distance() > 5)[0])
    jpg = cam.render_jpeg(world, np.array([xy[0], xy[1], 1.0]), Exposure.random(np.random.default_rng(0)))
    im = cv2.imdecode(np.frombuffer(jpg, np.uint8), cv2.IMREAD_COLOR)
    assert im.shape == (120, 160, 3)
    sky = im[: int(cam.horizon_row) - 20].reshape(-1, 3).mean(0)
    assert sky[0] > sky[2]  # blue above
    fp = cam.footprint(world, np.array([xy[0], xy[1], 1.0]))
    assert 0.99 <= fp.grass + fp.pavement + fp.parking + (1 - fp.visible) <= 1.01
    near, far = cam._fp_dist.min(), cam._fp_dist.max()
    assert 0.5 < near < 1.2 and 2.0 < far < 4.0  # "a few metres ahead"


def test_detail_wrap_and_obstacle_lookup_are_the_plain_ones(world: World) -> None:
    """The renderer's fast remainder and one-lookup obstacle raster give exactly what np.mod and the masks do
    (images stay bit for bit what the recordings were rendered with)."""
    from datatools.synth.camera import _mod_texels
    from datatools.synth.texture import DETAIL_TEXELS
    from datatools.synth.world import CROWN_CODE, SOLID_CODE

    rng = np.random.default_rng(3)
    a = np.r_[rng.uniform(-3e4, 3e4, 50_000), rng.normal(0, 1e-6, 1000), -1e-30, -0.0, 0.0, -512.0, 511.99997]
    a = a.astype(np.float32)
    fast, plain = _mod_texels(a), np.mod(a, DETAIL_TEXELS)
    assert (
        fast.dtype == np.float32 and np.array_equal(fast, plain) and np.array_equal(np.signbit(fast), np.signbit(plain))
    )
    codes = world.obstacle_codes()
    assert np.array_equal((codes & SOLID_CODE) > 0, world.solid_mask())
    assert np.array_equal((codes & CROWN_CODE) > 0, world.crown_mask())
    assert world.solid_mask().any() and world.crown_mask().any()


def test_gps_round_trip(world: World) -> None:
    xy = np.array([[0.0, 0.0], [123.4, 56.7]])
    ll = world.world_to_latlon(xy)
    assert np.allclose(ll[0], world.gps_origin)
    assert np.allclose(world.latlon_to_world(ll), xy, atol=1e-6)
    assert np.array_equal(world.world_to_cell(world.cell_to_world(np.array([[3, 7]]))), [[3, 7]])


@pytest.mark.parametrize("preset", ["bench", "demo"])
def test_avenues_and_a_low_sun_shade_the_roads(preset: str) -> None:
    from dataclasses import replace

    from datatools.synth.presets import PRESETS

    base = WorldConfig(size_m=200.0)
    shady = replace(PRESETS[preset].world, size_m=200.0)
    fractions = {}
    for name, cfg in (("base", base), ("shady", shady)):
        w = World.generate(7, config=cfg)
        free = ~w.blocked(0.3)
        fractions[name] = {c: float(w.sunny[free & (w.terrain == c)].mean()) for c in (GRASS, PAVEMENT, PARKING)}
    assert fractions["base"][PAVEMENT] > 0.75  # the default office park is mostly sunlit
    assert fractions["shady"][PAVEMENT] < fractions["base"][PAVEMENT] - 0.15
    assert fractions["shady"][PARKING] > fractions["shady"][PAVEMENT] + 0.15  # open lots stay the sunny way
