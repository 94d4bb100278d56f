"""The world frame of converted bags: fused heading and position, and the report of its coverage."""

from __future__ import annotations

import json

import numpy as np

from datatools.bags.convert import BagOptions, convert_bags
from datatools.bags.sync import SyncConfig
from datatools.dataset import Dataset
from datatools.geo import latlon_to_en, wrap_angle
from revind.cli import main
from tests.datatools.bags.bagfiles import bag_path, make_drive, write_bag

ROTATION = 0.7  # make_drive's odometry frame -> ENU


def test_long_drive_gets_a_fused_heading_on_every_frame(tmp_path, capsys):
    drive = make_drive(40.0, image_hz=4.0, odom_hz=20.0, gps_hz=2.0, cmd_hz=0.0, speed=1.0, turn=0.08)
    src = write_bag(drive, bag_path(tmp_path, "rosbag2-mcap"), "rosbag2-mcap")
    out = tmp_path / "ds"
    assert main(["convert", "bag", str(src), "-o", str(out), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["world_frame"]["heading_coverage"] == 1.0 and report["world_frame"]["missing"] == []
    ds = Dataset(out)
    t = ds.read_columns(["yaw", "heading", "heading_source", "lat", "lon", "east", "north"]).to_pandas()
    err = np.abs(wrap_angle(t.heading.to_numpy() - (t.yaw.to_numpy() + ROTATION)))
    assert np.degrees(err).max() < 1.0
    assert set(t.heading_source) == {"fused"}
    # noise-free fixes: the fused east/north lie on them
    e, n = latlon_to_en(t.lat.to_numpy(), t.lon.to_numpy(), ds.origin)
    assert np.nanmax(np.hypot(t.east.to_numpy() - e, t.north.to_numpy() - n)) < 0.3


def test_short_drive_reports_why_the_heading_is_missing(tmp_path, capsys):
    src = write_bag(make_drive(3.0), bag_path(tmp_path, "rosbag1"), "rosbag1")
    out = tmp_path / "ds"
    assert main(["convert", "bag", str(src), "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "heading      0.0% of frames" in text
    assert "drive_s0000: 0% with heading; GPS spread 1.1 m (under 5 m)" in text
    assert main(["info", str(out)]) == 0
    info_text = capsys.readouterr().out
    assert "GPS spread 1.1 m (under 5 m)" in info_text and "{" not in info_text
    assert "all NaN" not in info_text  # this drive has commands
    # east/north still follow the fixes where no heading could be found
    ds = Dataset(out)
    t = ds.read_columns(["lat", "lon", "east", "north"]).to_pandas()
    e, n = latlon_to_en(t.lat.to_numpy(), t.lon.to_numpy(), ds.origin)
    np.testing.assert_allclose(t.east.to_numpy(), e, atol=1e-6)


def test_bag_without_gps_has_nan_world_frame(tmp_path):
    drive = make_drive(3.0)
    drive.messages = [m for m in drive.messages if "NavSatFix" not in m.msgtype]
    src = write_bag(drive, bag_path(tmp_path, "rosbag1"), "rosbag1")
    convert_bags([src], tmp_path / "ds", BagOptions(sync=SyncConfig()), progress=False)
    ds = Dataset(tmp_path / "ds")
    t = ds.read_columns(["heading", "east", "north"]).to_pandas()
    assert t.isna().all().all()
    assert ds.meta.world_frame["trajectories"][0]["reason"] == "no GPS fix"


def test_info_flags_all_nan_columns(tmp_path, capsys):
    drive = make_drive(3.0, cmd_hz=0.0)
    src = write_bag(drive, bag_path(tmp_path, "rosbag1"), "rosbag1")
    out = tmp_path / "ds"
    assert main(["convert", "bag", str(src), "-o", str(out)]) == 0
    capsys.readouterr()
    assert main(["info", str(out)]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("all NaN"))
    assert "linear_velocity, angular_velocity" in line and "no command topic was converted" in line
    assert "imu" not in line  # list columns are not scanned
