"""Pose sources (Odometry, PoseStamped, PoseWithCovarianceStamped, /tf, none) and camera-image refusals."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from datatools.bags.convert import convert_bags
from datatools.bags.errors import BagError, TopicError
from datatools.dataset import Dataset
from revind.cli import main
from tests.datatools.bags.bagfiles import (
    IMAGE_TOPIC,
    ODOM_TOPIC,
    Drive,
    Msg,
    bag_path,
    make_drive,
    sample_jpeg,
    with_pose_source,
    write_bag,
)

POSE_COLUMNS = ["x", "y", "yaw", "heading", "east", "north", "timestamp"]


@pytest.fixture(scope="module")
def drive() -> Drive:
    return make_drive(30.0, image_hz=2.0, odom_hz=20.0, gps_hz=2.0, speed=1.0, turn=0.05)


@pytest.fixture(scope="module")
def reference(drive, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("odom")
    src = write_bag(drive, bag_path(tmp, "rosbag1"), "rosbag1")
    convert_bags([src], tmp / "ds", progress=False)
    return Dataset(tmp / "ds").read_columns(POSE_COLUMNS).to_pandas()


@pytest.mark.parametrize(
    ("kind", "container"), [("pose", "rosbag1"), ("pose_cov", "rosbag2-mcap"), ("tf", "mcap-ros2")]
)
def test_every_pose_source_gives_the_odometry_poses(drive, reference, tmp_path, kind, container):
    src = write_bag(with_pose_source(drive, kind), bag_path(tmp_path, container), container)
    report = convert_bags([src], tmp_path / "ds", progress=False)
    assert (
        report.bags[0].pose_type
        == {
            "pose": "geometry_msgs/msg/PoseStamped",
            "pose_cov": "geometry_msgs/msg/PoseWithCovarianceStamped",
            "tf": "tf2_msgs/msg/TFMessage",
        }[kind]
    )
    ds = Dataset(tmp_path / "ds")
    got = ds.read_columns(POSE_COLUMNS + ["odom_linear_velocity"]).to_pandas()
    assert len(got) == len(reference)
    for col in POSE_COLUMNS:
        np.testing.assert_allclose(got[col], reference[col], atol=1e-6, err_msg=col)
    assert got.odom_linear_velocity.isna().all()  # no twist in these messages
    assert np.isfinite(got.heading).mean() == 1.0


def test_tf_needs_the_named_pair_and_lists_the_pairs_it_has(drive, tmp_path, capsys):
    src = write_bag(with_pose_source(drive, "tf", "world", "robot"), bag_path(tmp_path, "rosbag1"), "rosbag1")
    out = tmp_path / "ds"
    assert main(["convert", "bag", str(src), "-o", str(out)]) != 0
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--pose-frames" in err
    assert "/tf has no transform odom -> base_link; it has " in err
    assert "world -> robot (601)" in err and "base_link -> camera (601)" in err
    assert not out.exists()
    assert main(["convert", "bag", str(src), "-o", str(out), "--pose-frames", "world,robot"]) == 0
    assert Dataset(out).num_frames > 50


def test_preference_odometry_over_amcl(drive, tmp_path):
    amcl = with_pose_source(drive, "pose_cov").messages
    both = Drive(drive.messages + [m for m in amcl if m.topic == "/amcl_pose"]).sorted()
    src = write_bag(both, bag_path(tmp_path, "rosbag1"), "rosbag1")
    report = convert_bags([src], tmp_path / "ds", progress=False)
    assert report.bags[0].topics["odom"] == ODOM_TOPIC


def test_images_without_poses_convert_with_nan_poses(drive, tmp_path, capsys):
    bare = Drive([m for m in drive.messages if m.topic == IMAGE_TOPIC])
    src = write_bag(bare, bag_path(tmp_path, "rosbag1"), "rosbag1")
    out = tmp_path / "ds"
    assert main(["convert", "bag", str(src), "-o", str(out)]) != 0
    assert "--odom-topic none" in capsys.readouterr().err
    assert main(["convert", "bag", str(src), "-o", str(out), "--odom-topic", "none"]) == 0
    ds = Dataset(out)
    t = ds.read_columns(["x", "y", "yaw", "heading", "east"]).to_pandas()
    assert len(t) == bare.count(IMAGE_TOPIC) and t.isna().all().all()
    assert ds.check() == []
    assert main(["convert", "bag", str(src), "-o", str(tmp_path / "d2"), "--odom-topic", "none", "--spacing", "1"]) != 0
    assert "needs a pose source" in capsys.readouterr().err


def _image_msgs(drive: Drive, topic: str, msgtype: str, fields) -> list[Msg]:
    stamps = [m for m in drive.messages if m.topic == IMAGE_TOPIC]
    return [Msg(topic, msgtype, m.log_ns, {"header": m.fields["header"], **fields(i)}) for i, m in enumerate(stamps)]


def _png16(i: int) -> bytes:
    depth = (np.arange(48 * 64, dtype=np.uint16).reshape(48, 64) * 3 + i).astype(np.uint16)
    ok, buf = cv2.imencode(".png", depth)
    assert ok
    return buf.tobytes()


def _raw16(i: int) -> dict:
    data = np.full((6, 8), 1000 + i, np.uint16).tobytes()
    return {"encoding": "16UC1", "width": 8, "height": 6, "step": 16, "data": data}


DEPTH_TOPICS = {
    "png16": ("/depth/compressed", "sensor_msgs/msg/CompressedImage", lambda i: {"format": "png", "data": _png16(i)}),
    "raw16": ("/depth/image_raw", "sensor_msgs/msg/Image", _raw16),
    "qoi": ("/cam/qoi", "sensor_msgs/msg/CompressedImage", lambda i: {"format": "qoi", "data": b"qoif" + bytes(20)}),
}


@pytest.mark.parametrize(
    ("kind", "needle"),
    [
        ("png16", "CompressedImage is a depth or 16-bit image (png 16-bit, format 'png'), not a camera image"),
        ("raw16", "raw image encoding '16UC1' is a depth or 16-bit image, not a camera image"),
        ("qoi", "CompressedImage format 'qoi' is neither JPEG nor PNG"),
    ],
)
def test_depth_16_bit_and_unknown_images_are_refused_naming_the_encoding(drive, tmp_path, capsys, kind, needle):
    topic, msgtype, fields = DEPTH_TOPICS[kind]
    msgs = [m for m in drive.messages if m.topic != IMAGE_TOPIC] + _image_msgs(drive, topic, msgtype, fields)
    src = write_bag(Drive(msgs).sorted(), bag_path(tmp_path, "rosbag1"), "rosbag1")
    out = tmp_path / "ds"
    assert main(["convert", "bag", str(src), "-o", str(out), "--image-topic", topic]) != 0
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err, err
    assert not out.exists()


def test_auto_detection_leaves_depth_out_and_shows_encodings(drive, tmp_path):
    depth = []
    for kind in ("png16", "raw16"):
        topic, msgtype, fields = DEPTH_TOPICS[kind]
        depth += _image_msgs(drive, topic, msgtype, fields)
    src = write_bag(Drive(drive.messages + depth).sorted(), bag_path(tmp_path, "rosbag1"), "rosbag1")
    report = convert_bags([src], tmp_path / "ds", progress=False)
    assert report.bags[0].topics["image"] == IMAGE_TOPIC
    # a second colour camera: the ambiguity lists each candidate with its encoding, depth still left out
    second = _image_msgs(
        drive,
        "/cam2/compressed",
        "sensor_msgs/msg/CompressedImage",
        lambda i: {"format": "jpeg", "data": sample_jpeg(i)},
    )
    src2 = write_bag(Drive(drive.messages + depth + second).sorted(), bag_path(tmp_path / "b", "rosbag1"), "rosbag1")
    with pytest.raises(TopicError) as err:
        convert_bags([src2], tmp_path / "ds2", progress=False)
    line = str(err.value)
    assert "2 candidate image topics" in line and "CompressedImage jpeg" in line and "/depth" not in line.split("(")[1]
    # only depth: none left, and the error says which were left out and why
    only_depth = [m for m in drive.messages if m.topic != IMAGE_TOPIC] + depth
    src3 = write_bag(Drive(only_depth).sorted(), bag_path(tmp_path / "c", "rosbag1"), "rosbag1")
    with pytest.raises(BagError, match=r"left out: /depth/compressed png 16-bit, /depth/image_raw 16UC1"):
        convert_bags([src3], tmp_path / "ds3", progress=False)
