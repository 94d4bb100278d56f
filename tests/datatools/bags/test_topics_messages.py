"""Topic auto-detection and its errors; image, pose and GPS decoding."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from datatools.bags.containers import TopicInfo
from datatools.bags.convert import BagOptions, convert_bags
from datatools.bags.errors import BagError, TopicError
from datatools.bags.messages import yaw_from_quaternion
from datatools.bags.topics import choose_topics
from datatools.dataset import Dataset
from tests.datatools.bags.bagfiles import (
    IMAGE_TOPIC,
    Drive,
    Msg,
    bag_path,
    make_drive,
    raw_image_fields,
    sample_jpeg,
    write_bag,
)


def topics(*items: tuple[str, str, int]) -> dict[str, TopicInfo]:
    return {n: TopicInfo(n, t, c) for n, t, c in items}


BASE = (
    ("/cam/compressed", "sensor_msgs/msg/CompressedImage", 10),
    ("/odom", "nav_msgs/msg/Odometry", 50),
    ("/fix", "sensor_msgs/msg/NavSatFix", 5),
    ("/tf", "tf2_msgs/msg/TFMessage", 100),
)


def test_auto_detection_by_type():
    c = choose_topics(topics(*BASE))
    assert (c.image, c.odom, c.gps, c.cmd, c.imu) == ("/cam/compressed", "/odom", "/fix", None, None)


def test_two_candidates_are_an_error_listing_them():
    t = topics(*BASE, ("/cam/image_raw", "sensor_msgs/msg/Image", 10))
    with pytest.raises(TopicError) as err:
        choose_topics(t)
    line = str(err.value)
    assert "2 candidate image topics" in line and "/cam/compressed" in line and "/cam/image_raw" in line
    assert "--image-topic" in line
    assert choose_topics(t, {"image": "/cam/image_raw"}).image == "/cam/image_raw"


def test_ambiguous_optional_topic_is_an_error_unless_chosen_or_switched_off():
    t = topics(*BASE, ("/gps/fix2", "sensor_msgs/msg/NavSatFix", 5))
    with pytest.raises(TopicError, match="2 candidate gps topics"):
        choose_topics(t)
    assert choose_topics(t, {"gps": "none"}).gps is None
    assert choose_topics(t, {"gps": "/gps/fix2"}).gps == "/gps/fix2"


def test_missing_topic_lists_the_topics_and_types_there():
    with pytest.raises(TopicError) as err:
        choose_topics(topics(*BASE), {"odom": "/odometry/filtered"})
    line = str(err.value)
    assert "no topic '/odometry/filtered'" in line and "/tf (tf2_msgs/msg/TFMessage, 100)" in line
    no_odom = topics(BASE[0], BASE[2], BASE[3])
    with pytest.raises(TopicError, match=r"no odom topic \(Odometry\); the bag has: /cam/compressed"):
        choose_topics(no_odom)


def test_wrong_message_type_is_refused():
    with pytest.raises(TopicError, match="/tf is tf2_msgs/msg/TFMessage, not a known image type"):
        choose_topics(topics(*BASE), {"image": "/tf"})


def test_profiles_pick_their_names_and_fall_back_to_auto_detection():
    t = topics(
        ("/cam_left/image_raw/compressed", "sensor_msgs/msg/CompressedImage", 10),
        ("/cam_right/image_raw/compressed", "sensor_msgs/msg/CompressedImage", 10),
        ("/odometry/filtered", "nav_msgs/msg/Odometry", 50),
        ("/jackal_velocity_controller/odom", "nav_msgs/msg/Odometry", 50),
        ("/navsat/fix", "sensor_msgs/msg/NavSatFix", 5),
        ("/cmd_vel", "geometry_msgs/msg/Twist", 10),
    )
    c = choose_topics(t, profile="recon")
    assert (c.image, c.odom, c.gps, c.cmd) == (
        "/cam_left/image_raw/compressed",
        "/odometry/filtered",
        "/navsat/fix",
        "/cmd_vel",
    )
    s = choose_topics(t, {"image": "/cam_right/image_raw/compressed"}, profile="scand")
    assert s.odom == "/jackal_velocity_controller/odom"
    with pytest.raises(TopicError, match="unknown profile"):
        choose_topics(t, profile="nope")


def test_yaw_from_quaternion():
    for yaw in (-3.0, -1.0, 0.0, 0.5, 2.0, 3.1):
        assert yaw_from_quaternion(0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)) == pytest.approx(yaw)


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "rgba8", "bgra8", "mono8"])
def test_raw_images_are_encoded_to_jpeg_with_the_right_colours(tmp_path, encoding):
    drive = make_drive(1.0, image=encoding, image_size=(32, 24))
    src = write_bag(drive, bag_path(tmp_path, "rosbag2-sqlite3"), "rosbag2-sqlite3")
    convert_bags([src], tmp_path / "out", BagOptions(jpeg_quality=100), progress=False)
    ds = Dataset(tmp_path / "out")
    assert ds.image_size == (32, 24)
    got = ds.read_images([0])[0]
    img = cv2.imdecode(np.frombuffer(got, np.uint8), cv2.IMREAD_UNCHANGED)
    truth = raw_image_fields(0, (32, 24), encoding)["bgr"]
    if encoding == "mono8":
        truth = cv2.cvtColor(truth, cv2.COLOR_BGR2GRAY)
    assert img.shape == truth.shape
    # quality 100: within JPEG rounding; a swapped R/B or a wrong row stride would be off by far more
    assert np.abs(img.astype(int) - truth.astype(int)).mean() < 3.0


def test_png_is_reencoded_and_jpeg_passes_through(tmp_path):
    drive = make_drive(1.0, image="png")
    src = write_bag(drive, bag_path(tmp_path, "rosbag1"), "rosbag1")
    convert_bags([src], tmp_path / "png", progress=False)
    jpeg = Dataset(tmp_path / "png").read_images([0])[0]
    assert jpeg[:2] == b"\xff\xd8"
    truth = cv2.imdecode(np.frombuffer(sample_jpeg(0), np.uint8), cv2.IMREAD_COLOR)
    assert np.abs(cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR).astype(int) - truth).mean() < 6


def test_unsupported_raw_encoding_is_one_clear_error(tmp_path):
    drive = make_drive(1.0, image="rgb8", image_size=(8, 6))
    msgs = []
    for m in drive.messages:
        if m.msgtype == "sensor_msgs/msg/Image":
            m = Msg(m.topic, m.msgtype, m.log_ns, {**m.fields, "encoding": "16UC1"})
        msgs.append(m)
    src = write_bag(Drive(msgs), bag_path(tmp_path, "rosbag1"), "rosbag1")
    with pytest.raises(BagError, match="raw image encoding '16UC1' is not supported"):
        convert_bags([src], tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()


def test_jpeg_bytes_are_byte_exact(tmp_path):
    drive = make_drive(1.0)
    src = write_bag(drive, bag_path(tmp_path, "mcap-ros2"), "mcap-ros2")
    convert_bags([src], tmp_path / "out", BagOptions(jpeg_quality=10), progress=False)
    ours = set(Dataset(tmp_path / "out").read_images(range(3)))
    recorded = {m.fields["data"] for m in drive.messages if m.topic == IMAGE_TOPIC}
    assert ours <= recorded
