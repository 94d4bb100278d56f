"""ROS messages (rosbags message objects, ROS1 and ROS2 alike) -> numbers and JPEG bytes.

Images stay lazy (:class:`ImagePayload`) until a frame is selected, so raw ``sensor_msgs/Image`` frames that
the rate or spacing rule skips are never encoded.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Any

import numpy as np

from datatools import images
from datatools.bags.errors import BagError

COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
RAW_IMAGE = "sensor_msgs/msg/Image"
NAVSATFIX = "sensor_msgs/msg/NavSatFix"
ODOMETRY = "nav_msgs/msg/Odometry"
TWIST = "geometry_msgs/msg/Twist"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
IMU = "sensor_msgs/msg/Imu"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
POSE_WITH_COVARIANCE = "geometry_msgs/msg/PoseWithCovarianceStamped"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
POSE_TYPES = (ODOMETRY, POSE_WITH_COVARIANCE, POSE_STAMPED, TF_MESSAGE)
"""Pose sources in the order auto-detection prefers them."""
NO_POSE = (math.nan,) * 5

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
# encoding -> (channels, name of the OpenCV conversion to BGR or None)
RAW_ENCODINGS: dict[str, tuple[int, str | None]] = {
    "bgr8": (3, None),
    "8UC3": (3, None),
    "rgb8": (3, "COLOR_RGB2BGR"),
    "bgra8": (4, "COLOR_BGRA2BGR"),
    "rgba8": (4, "COLOR_RGBA2BGR"),
    "mono8": (1, None),
    "8UC1": (1, None),
}


DEPTH_ENCODINGS = ("16uc1", "16sc1", "32fc1", "32sc1", "64fc1", "mono16", "bgr16", "rgb16", "bgra16", "rgba16")


def is_depth_encoding(encoding: str) -> bool:
    """Depth or 16-bit (and float) encodings: not camera images for this dataset."""
    e = encoding.lower()
    return e in DEPTH_ENCODINGS or "depth" in e or "16-bit" in e or "16uc" in e or "32fc" in e


def _png_bit_depth(data: bytes) -> int | None:
    return data[24] if len(data) > 25 and data.startswith(PNG_MAGIC) and data[12:16] == b"IHDR" else None


def image_encoding(msg: Any, msgtype: str) -> str:
    """A short name of one image message's encoding: 'jpeg', 'png', 'png 16-bit', a raw encoding, or the format."""
    if msgtype == RAW_IMAGE:
        return str(msg.encoding)
    data = bytes(msg.data[:32])
    fmt = str(getattr(msg, "format", ""))
    if "compresseddepth" in fmt.lower().replace(" ", ""):
        return f"compressedDepth ({fmt})"
    if images.is_jpeg(data):
        return "jpeg"
    depth = _png_bit_depth(data)
    if depth is not None:
        return "png 16-bit" if depth == 16 else "png"
    return f"format {fmt!r}"


def stamp_ns(msg: Any) -> int | None:
    """Header stamp in integer nanoseconds, or None when the message has no header."""
    header = getattr(msg, "header", None)
    if header is None:
        return None
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


@dataclass(frozen=True)
class ImagePayload:
    """One image as recorded; :meth:`jpeg` gives the bytes that go into the dataset."""

    kind: str
    """'jpeg' (passes through byte-exact), 'png' (re-encoded) or 'raw' (sensor_msgs/Image)."""
    data: bytes | memoryview | np.ndarray
    encoding: str = ""
    width: int = 0
    height: int = 0
    step: int = 0

    @property
    def nbytes(self) -> int:
        return int(self.data.nbytes) if not isinstance(self.data, bytes) else len(self.data)

    def jpeg(self, quality: int) -> bytes | memoryview:
        """The JPEG (a view into the recorded message for JPEG CompressedImage: no copy until packed)."""
        if self.kind == "jpeg":
            return self.data  # type: ignore[return-value]
        import cv2  # on first use: JPEG passing through does not need it

        if self.kind == "png":
            img = cv2.imdecode(np.frombuffer(self.data, np.uint8), cv2.IMREAD_COLOR)
            if img is None:
                raise BagError("a PNG CompressedImage does not decode", field="image", hint="the bag is corrupt")
            return images.encode_jpeg(images.as_bgr8(img), quality)
        return images.encode_jpeg(raw_to_bgr(self), quality)


def raw_to_bgr(p: ImagePayload) -> np.ndarray:
    """A ``sensor_msgs/Image`` payload as an OpenCV image (BGR, or 2-D for mono)."""
    channels, conversion = RAW_ENCODINGS[p.encoding]
    row_bytes = p.width * channels
    buf = np.asarray(p.data, dtype=np.uint8)
    if p.step < row_bytes or buf.size < p.step * p.height:
        raise BagError(
            f"raw image of {buf.size} bytes is too small for {p.width}x{p.height} {p.encoding} (step {p.step})",
            field="image",
            hint="the bag is corrupt",
        )
    rows = buf[: p.step * p.height].reshape(p.height, p.step)[:, :row_bytes]
    img: np.ndarray = rows.reshape(p.height, p.width, channels) if channels > 1 else rows
    if conversion is not None:
        import cv2

        img = cv2.cvtColor(img, getattr(cv2, conversion))
    return np.ascontiguousarray(img)


def image_payload(msg: Any, msgtype: str) -> ImagePayload:
    if msgtype == COMPRESSED_IMAGE:
        data = bytes(msg.data)
        if images.is_jpeg(data):
            return ImagePayload("jpeg", data)
        encoding = image_encoding(msg, msgtype)
        if is_depth_encoding(encoding):
            raise BagError(
                f"CompressedImage is a depth or 16-bit image ({encoding}, format {msg.format!r}), not a camera image",
                field="image",
                hint="choose the colour camera with --image-topic",
            )
        if data.startswith(PNG_MAGIC):
            return ImagePayload("png", data)
        raise BagError(
            f"CompressedImage format {msg.format!r} is neither JPEG nor PNG",
            field="image",
            hint="choose another --image-topic",
        )
    if msgtype == RAW_IMAGE:
        if is_depth_encoding(msg.encoding):
            raise BagError(
                f"raw image encoding {msg.encoding!r} is a depth or 16-bit image, not a camera image",
                field="image",
                hint="choose the colour camera with --image-topic",
            )
        if msg.encoding not in RAW_ENCODINGS:
            raise BagError(
                f"raw image encoding {msg.encoding!r} is not supported (rgb8, bgr8, rgba8, bgra8, mono8)",
                field="image",
                hint="choose another --image-topic",
            )
        return ImagePayload(
            "raw", np.array(msg.data, dtype=np.uint8), msg.encoding, int(msg.width), int(msg.height), int(msg.step)
        )
    raise BagError(f"{msgtype} is not an image type", field="image")


def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Rotation about z (radians) of a unit quaternion."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


ODOM_FIELDS = ("x", "y", "yaw", "linear_velocity", "angular_velocity")
GPS_FIELDS = ("lat", "lon", "altitude", "fixed")
CMD_FIELDS = ("linear", "angular")
IMU_FIELDS = ("gyro_x", "gyro_y", "gyro_z", "acc_x", "acc_y", "acc_z")


def odometry_values(msg: Any) -> tuple[float, ...]:
    p = msg.pose.pose.position
    q = msg.pose.pose.orientation
    t = msg.twist.twist
    return (float(p.x), float(p.y), yaw_from_quaternion(q.x, q.y, q.z, q.w), float(t.linear.x), float(t.angular.z))


def _pose_tuple(position: Any, orientation: Any) -> tuple[float, ...]:
    q = orientation
    return (float(position.x), float(position.y), yaw_from_quaternion(q.x, q.y, q.z, q.w), math.nan, math.nan)


def pose_values(msg: Any, msgtype: str) -> tuple[float, ...]:
    """ODOM_FIELDS of an Odometry, PoseWithCovarianceStamped or PoseStamped (no twist: NaN velocities)."""
    if msgtype == ODOMETRY:
        return odometry_values(msg)
    if msgtype == POSE_WITH_COVARIANCE:
        return _pose_tuple(msg.pose.pose.position, msg.pose.pose.orientation)
    if msgtype == POSE_STAMPED:
        return _pose_tuple(msg.pose.position, msg.pose.orientation)
    raise BagError(f"{msgtype} is not a pose type", field="odom")


class TfPose:
    """The pose of ``child`` in ``parent`` from tf2_msgs/TFMessage messages; remembers the pairs it saw."""

    def __init__(self, parent: str, child: str) -> None:
        self.parent = parent.strip("/")
        self.child = child.strip("/")
        self.matched = 0
        self.pairs: dict[tuple[str, str], int] = {}

    def __call__(self, msg: Any) -> tuple[int | None, tuple[float, ...] | None]:
        for tr in msg.transforms:
            pair = (str(tr.header.frame_id).strip("/"), str(tr.child_frame_id).strip("/"))
            if pair == (self.parent, self.child):
                self.matched += 1
                return stamp_ns(tr), _pose_tuple(tr.transform.translation, tr.transform.rotation)
            if len(self.pairs) < 64 or pair in self.pairs:
                self.pairs[pair] = self.pairs.get(pair, 0) + 1
        return None, None

    def seen(self, limit: int = 8) -> str:
        pairs = sorted(self.pairs.items(), key=lambda kv: -kv[1])[:limit]
        return ", ".join(f"{a} -> {b} ({n})" for (a, b), n in pairs) or "no transforms"


def gps_values(msg: Any) -> tuple[float, ...]:
    """NavSatFix: status < 0 (no fix) gives NaN latitude and longitude."""
    fixed = int(msg.status.status) >= 0
    lat = float(msg.latitude) if fixed else math.nan
    lon = float(msg.longitude) if fixed else math.nan
    return (lat, lon, float(msg.altitude) if fixed else math.nan, 1.0 if fixed else 0.0)


def cmd_values(msg: Any, msgtype: str) -> tuple[float, ...]:
    twist = msg.twist if msgtype == TWIST_STAMPED else msg
    return (float(twist.linear.x), float(twist.angular.z))


def imu_values(msg: Any) -> tuple[float, ...]:
    g = msg.angular_velocity
    a = msg.linear_acceleration
    return (float(g.x), float(g.y), float(g.z), float(a.x), float(a.y), float(a.z))


# ------------------------------------------------------------------------------- hot-path parsers
#
# Odometry (50-100 Hz) and CompressedImage dominate a bag. Their layouts are fixed, so the few fields the
# converter needs are read with struct at computed offsets instead of building message objects. Each parser
# returns None for anything it does not recognise (big-endian CDR, a length that does not add up), and the
# caller then deserialises with rosbags. Tests check both against rosbags on ROS1 and CDR messages.

_U32 = struct.Struct("<I")
_STAMP1 = struct.Struct("<II")  # ROS1 time: uint32 sec, uint32 nsec (after uint32 seq)
_STAMP2 = struct.Struct("<iI")  # ROS2 time: int32 sec, uint32 nanosec
_POSE = struct.Struct("<7d")
_D = struct.Struct("<d")
_CDR_LE = (b"\x00\x01", b"\x00\x03")
_COVARIANCE = 36 * 8


def _ros1_string_end(raw: bytes, pos: int) -> int:
    return pos + 4 + _U32.unpack_from(raw, pos)[0]


def _cdr_string_end(raw: bytes, pos: int) -> int:
    """End of a CDR string at ``pos`` (offsets relative to the payload after the 4-byte header)."""
    pos = (pos + 3) & ~3
    return pos + 4 + _U32.unpack_from(raw, 4 + pos)[0]


def fast_odometry(raw: bytes, ros1: bool) -> tuple[int, tuple[float, ...]] | None:
    """(header stamp ns, ODOM_FIELDS values) of a serialised nav_msgs/Odometry, or None."""
    try:
        if ros1:
            sec, nsec = _STAMP1.unpack_from(raw, 4)
            pos = _ros1_string_end(raw, _ros1_string_end(raw, 12))
            base, end_slack = 0, 0
        else:
            if raw[:2] not in _CDR_LE:
                return None
            sec, nsec = _STAMP2.unpack_from(raw, 4)
            pos = _cdr_string_end(raw, _cdr_string_end(raw, 8))
            pos = (pos + 7) & ~7
            base, end_slack = 4, 8
        px, py, _pz, qx, qy, qz, qw = _POSE.unpack_from(raw, base + pos)
        twist = base + pos + 56 + _COVARIANCE
        vx = _D.unpack_from(raw, twist)[0]
        wz = _D.unpack_from(raw, twist + 40)[0]
        end = twist + 48 + _COVARIANCE
        if not end <= len(raw) <= end + end_slack:
            return None
    except (struct.error, IndexError):
        return None
    return sec * 1_000_000_000 + nsec, (px, py, yaw_from_quaternion(qx, qy, qz, qw), vx, wz)


def fast_compressed_image(raw: bytes, ros1: bool) -> tuple[int, ImagePayload] | None:
    """(header stamp ns, payload) of a serialised sensor_msgs/CompressedImage, or None (not JPEG, unparsable)."""
    try:
        if ros1:
            sec, nsec = _STAMP1.unpack_from(raw, 4)
            pos = _ros1_string_end(raw, _ros1_string_end(raw, 12))
            start = pos + 4
            end_slack = 0
        else:
            if raw[:2] not in _CDR_LE:
                return None
            sec, nsec = _STAMP2.unpack_from(raw, 4)
            pos = (_cdr_string_end(raw, _cdr_string_end(raw, 8)) + 3) & ~3
            pos += 4  # the payload offset of the header
            start = pos + 4
            end_slack = 3
        count = _U32.unpack_from(raw, pos)[0]
        end = start + count
        if not end <= len(raw) <= end + end_slack or raw[start : start + 2] != images.JPEG_SOI:
            return None
    except (struct.error, IndexError):
        return None
    return sec * 1_000_000_000 + nsec, ImagePayload("jpeg", memoryview(raw)[start:end])


_TWIST = struct.Struct("<6d")
_NAVSAT1 = struct.Struct("<bH3d")  # ROS1: packed int8 status, uint16 service, lat, lon, alt


def fast_twist(raw: bytes, ros1: bool) -> tuple[None, tuple[float, ...]] | None:
    """(None, CMD_FIELDS values) of a serialised geometry_msgs/Twist (it has no header), or None."""
    if ros1:
        if len(raw) != 48:
            return None
        vx, _vy, _vz, _wx, _wy, wz = _TWIST.unpack_from(raw, 0)
    else:
        if raw[:2] not in _CDR_LE or not 52 <= len(raw) <= 56:
            return None
        vx, _vy, _vz, _wx, _wy, wz = _TWIST.unpack_from(raw, 4)
    return None, (vx, wz)


def fast_navsatfix(raw: bytes, ros1: bool) -> tuple[int, tuple[float, ...]] | None:
    """(header stamp ns, GPS_FIELDS values) of a serialised sensor_msgs/NavSatFix, or None."""
    try:
        if ros1:
            sec, nsec = _STAMP1.unpack_from(raw, 4)
            pos = _ros1_string_end(raw, 12)
            status, _service, lat, lon, alt = _NAVSAT1.unpack_from(raw, pos)
            end = pos + _NAVSAT1.size + 9 * 8 + 1
            ok = len(raw) == end
        else:
            if raw[:2] not in _CDR_LE:
                return None
            sec, nsec = _STAMP2.unpack_from(raw, 4)
            pos = _cdr_string_end(raw, 8)
            status = struct.unpack_from("<b", raw, 4 + pos)[0]
            pos = ((pos + 1 + 1) & ~1) + 2  # uint16 service, aligned to 2
            pos = (pos + 7) & ~7
            lat, lon, alt = struct.unpack_from("<3d", raw, 4 + pos)
            end = 4 + pos + 24 + 9 * 8 + 1
            ok = end <= len(raw) <= end + 7
    except (struct.error, IndexError):
        return None
    if not ok:
        return None
    fixed = status >= 0
    nan = math.nan
    return sec * 1_000_000_000 + nsec, (lat, lon, alt, 1.0) if fixed else (nan, nan, nan, 0.0)
