"""World-frame headings: rigid odometry->GPS fit, compass fallback, NaN when nothing holds; geodesy."""

from __future__ import annotations

import numpy as np
import pytest

from datatools.geo import en_to_latlon, latlon_to_en, wrap_angle
from datatools.world_frame import derive_heading, rigid_fit_2d

ORIGIN = (37.915, -122.334)


def _track(n: int, rotation: float, gps_noise: float, seed: int = 0, step: float = 0.3):
    rng = np.random.default_rng(seed)
    yaw = np.cumsum(rng.normal(0, 0.08, n))
    x = np.cumsum(step * np.cos(yaw))
    y = np.cumsum(step * np.sin(yaw))
    c, s = np.cos(rotation), np.sin(rotation)
    east = c * x - s * y + 12.0 + rng.normal(0, gps_noise, n)
    north = s * x + c * y - 4.0 + rng.normal(0, gps_noise, n)
    lat, lon = en_to_latlon(east, north, ORIGIN)
    return lat, lon, x, y, yaw


def test_geo_roundtrip_and_scale() -> None:
    lat, lon = en_to_latlon(np.array([100.0, -250.0]), np.array([50.0, 400.0]), ORIGIN)
    e, n = latlon_to_en(lat, lon, ORIGIN)
    np.testing.assert_allclose(e, [100.0, -250.0], atol=1e-6)
    np.testing.assert_allclose(n, [50.0, 400.0], atol=1e-6)
    # one degree of latitude is ~111 km at 38 N
    _, n1 = latlon_to_en(ORIGIN[0] + 1.0, ORIGIN[1], ORIGIN)
    assert 110_900 < float(n1) < 111_100


def test_rigid_fit_recovers_rotation() -> None:
    rng = np.random.default_rng(1)
    src = rng.normal(size=(50, 2)) * 10
    th = 1.1
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    dst = src @ rot.T + [3.0, -2.0]
    theta, t, res = rigid_fit_2d(src, dst)
    assert theta == pytest.approx(th, abs=1e-9) and res == pytest.approx(0, abs=1e-9)
    np.testing.assert_allclose(t, [3.0, -2.0], atol=1e-9)


@pytest.mark.parametrize("rotation", [-2.5, 0.0, 0.7, 3.0])
def test_heading_from_gps_fit(rotation: float) -> None:
    lat, lon, x, y, yaw = _track(200, rotation, gps_noise=1.0)
    fit = derive_heading(lat, lon, x, y, yaw)
    assert fit.source == "gps_fit"
    err = np.abs(wrap_angle(fit.heading - (yaw + rotation)))
    assert err.max() < np.radians(3)
    assert 0.5 < fit.residual_m < 2.0


def test_compass_used_only_where_fit_is_impossible_and_compass_agrees() -> None:
    lat, lon, x, y, yaw = _track(20, 0.7, gps_noise=0.0, step=0.05)  # 1 m of travel: no fit
    rng = np.random.default_rng(3)
    compass = wrap_angle(yaw + 0.7 + rng.normal(0, 0.05, len(yaw)))
    fit = derive_heading(lat, lon, x, y, yaw, compass)
    assert fit.source == "compass"
    assert np.abs(wrap_angle(fit.heading - (yaw + 0.7))).max() < np.radians(10)
    noisy = rng.uniform(-np.pi, np.pi, len(yaw))  # a compass that does not follow the robot
    fit = derive_heading(lat, lon, x, y, yaw, noisy)
    assert fit.source == "none" and np.isnan(fit.heading).all()


def test_no_gps_no_compass_is_nan() -> None:
    _, _, x, y, yaw = _track(30, 0.0, 0.0)
    nan = np.full(30, np.nan)
    fit = derive_heading(nan, nan, x, y, yaw, None)
    assert fit.source == "none" and np.isnan(fit.heading).all()


def test_good_fit_wins_over_a_disagreeing_compass() -> None:
    lat, lon, x, y, yaw = _track(200, -1.0, gps_noise=0.5)
    wrong_compass = wrap_angle(yaw + 2.0)
    fit = derive_heading(lat, lon, x, y, yaw, wrong_compass)
    assert fit.source == "gps_fit"
    assert np.abs(wrap_angle(fit.heading - (yaw - 1.0))).max() < np.radians(3)
