"""A real robot's bag (robot_localization's Husky test drive, tests/data/robot_localization): the fused world
frame where one rigid fit fails, and the converter's clear refusal of a bag without a camera."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from datatools.bags import messages as m
from datatools.bags.containers import open_recording
from datatools.fusion import rigid_fit_2d
from datatools.geo import latlon_to_en, wrap_angle
from datatools.world_frame import trajectory_world_frame
from revind.cli import main

BAG = Path(__file__).resolve().parents[1] / "data" / "robot_localization" / "test1.bag"
ODOM, FIX = "/husky_velocity_controller/odom", "/fix"


@pytest.fixture(scope="module")
def drive() -> dict[str, np.ndarray]:
    """Frames at 4 Hz over the first 120 s: odometry at the frame, the nearest fix within 0.5 s."""
    odom, fix = [], []
    with open_recording([BAG]) as c:
        assert {t: c.topics[t].count for t in (ODOM, FIX)} == {ODOM: 3952, FIX: 989}
        for topic, _log, raw in c.messages([ODOM, FIX]):
            msg = c.deserialize(topic, raw)
            row = (m.stamp_ns(msg) / 1e9, *(m.odometry_values(msg) if topic == ODOM else m.gps_values(msg)))
            (odom if topic == ODOM else fix).append(row)
        assert c.counts == {ODOM: 3952, FIX: 989}
    odom_a, fix_a = np.array(odom), np.array(fix)
    t = np.arange(odom_a[0, 0], odom_a[0, 0] + 120.0, 0.25)

    def nearest(src: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
        i = np.clip(np.searchsorted(src[:, 0], t), 1, len(src) - 1)
        j = np.where(np.abs(src[i - 1, 0] - t) <= np.abs(src[i, 0] - t), i - 1, i)
        return j, np.abs(src[j, 0] - t) <= tol

    jo, _ = nearest(odom_a, 0.2)
    jg, ok = nearest(fix_a, 0.5)
    return {
        "t": t,
        "x": odom_a[jo, 1],
        "y": odom_a[jo, 2],
        "yaw": odom_a[jo, 3],
        "v": odom_a[jo, 4],
        "lat": np.where(ok, fix_a[jg, 1], np.nan),
        "lon": np.where(ok, fix_a[jg, 2], np.nan),
    }


def test_fused_heading_covers_the_drive_a_rigid_fit_rejects(drive) -> None:
    d = drive
    world = trajectory_world_frame(d["t"], d["lat"], d["lon"], d["x"], d["y"], d["yaw"])
    origin = (float(d["lat"][0]), float(d["lon"][0]))
    e, n = latlon_to_en(d["lat"], d["lon"], origin)
    theta, _, residual = rigid_fit_2d(np.stack([d["x"], d["y"]], 1), np.stack([e, n], 1))
    assert world.summary["spread_m"] > 100 and residual > 2.5  # the old rule: heading NaN on every frame
    assert world.summary["heading_coverage"] == 1.0 and (world.source == "fused").all()
    assert world.summary["fused_residual_m"] < 2.5
    # reference: the GPS track's direction over +-3 s where the robot drove forward at least 3 m
    k = 12
    ref = np.full(len(e), np.nan)
    for i in range(k, len(e) - k):
        de, dn = e[i + k] - e[i - k], n[i + k] - n[i - k]
        if np.hypot(de, dn) >= 3.0 and d["v"][i] > 0.1:
            ref[i] = np.arctan2(dn, de)
    have = np.isfinite(ref)
    assert have.sum() > 300
    fused = np.median(np.degrees(np.abs(wrap_angle(world.heading - ref)))[have])
    rigid = np.median(np.degrees(np.abs(wrap_angle(d["yaw"] + theta - ref)))[have])
    assert fused < 10.0 and fused < rigid


def test_convert_refuses_a_bag_without_a_camera_in_one_line(tmp_path, capsys) -> None:
    assert main(["convert", "bag", str(BAG), "-o", str(tmp_path / "ds")]) != 0
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "no image topic" in err and f"{ODOM} (nav_msgs/msg/Odometry, 3952)" in err
    assert not (tmp_path / "ds").exists()
