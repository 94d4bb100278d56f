"""The index-free ROS1 reader against rosbags' reader, on bags written with rosbags' ROS1 writer."""

from __future__ import annotations

import struct
from pathlib import Path

import pytest

from datatools.bags.containers import Ros1BagContainer, RosbagsContainer, open_container
from datatools.bags.errors import BagError
from tests.datatools.bags.bagfiles import (
    CMD_TOPIC,
    GPS_TOPIC,
    IMU_TOPIC,
    ODOM_TOPIC,
    Drive,
    Msg,
    make_drive,
    serialized,
)


def write(path: Path, messages: list[Msg], *, compression: str = "none", threshold: int = 4096) -> Path:
    """``messages`` in the given order; a new chunk once one holds more than ``threshold`` bytes."""
    from rosbags.rosbag1 import Writer

    from tests.datatools.bags.bagfiles import _typestores

    ts1, _ = _typestores()
    writer = Writer(path)
    writer.chunk_threshold = threshold
    if compression != "none":
        writer.set_compression(Writer.CompressionFormat[compression.upper()])
    with writer as w:
        conns = {}
        for m in messages:
            if m.topic not in conns:
                conns[m.topic] = w.add_connection(m.topic, m.msgtype, typestore=ts1)
        for m, data in serialized(Drive(messages), True):
            w.write(conns[m.topic], m.log_ns, data)
    return path


def read(container: RosbagsContainer | Ros1BagContainer) -> tuple[dict, list[tuple[str, int, bytes]]]:
    with container:
        return container.topics, list(container.messages(list(container.topics)))


def drive() -> list[Msg]:
    return make_drive(3.0, imu_hz=20.0).sorted().messages


def test_reads_what_rosbags_reads(tmp_path: Path) -> None:
    for compression in ("none", "bz2", "lz4"):
        bag = write(tmp_path / f"{compression}.bag", drive(), compression=compression)
        ours = Ros1BagContainer(bag)
        topics, messages = read(ours)
        assert ours.kind == "rosbag1"
        want_topics, want = read(RosbagsContainer(bag, "rosbag1"))
        assert topics == want_topics
        assert len(topics) == 5 and sum(t.count for t in topics.values()) == len(want)
        assert messages == want  # topics, times, bytes and order
        with Ros1BagContainer(bag) as c:
            assert c._bag is not None and len(c._bag.chunks) >= 5
            two = [m for m in want if m[0] in (ODOM_TOPIC, GPS_TOPIC)]
            assert list(c.messages([GPS_TOPIC, ODOM_TOPIC])) == two
            assert c.counts == {GPS_TOPIC: 16, ODOM_TOPIC: 151}
            raw = two[0][2]
            assert c.deserialize(ODOM_TOPIC, raw).header.stamp.sec == 1_650_000_000


def test_equal_times_across_chunks_come_in_rosbags_order(tmp_path: Path) -> None:
    # every message its own chunk; at each time the later connections are written first
    base = drive()
    t0 = base[0].log_ns
    order = [CMD_TOPIC, IMU_TOPIC, GPS_TOPIC, ODOM_TOPIC]
    first: dict[str, Msg] = {}
    for m in base:
        first.setdefault(m.topic, m)
    messages = [Msg(first[t].topic, first[t].msgtype, t0, first[t].fields) for t in order]  # connection order
    for k in range(1, 6):
        messages += [Msg(first[t].topic, first[t].msgtype, t0 + k * 1000, first[t].fields) for t in reversed(order)]
    bag = write(tmp_path / "ties.bag", messages, threshold=0)
    ours = Ros1BagContainer(bag)
    _, got = read(ours)
    _, want = read(RosbagsContainer(bag, "rosbag1"))
    assert ours.kind == "rosbag1"
    assert got == want
    assert [t for t, _n, _r in got[4:8]] == order  # rosbags' order at a shared time: connection order


def test_overlapping_chunks_fall_back_to_rosbags(tmp_path: Path) -> None:
    messages = drive()
    half = len(messages) // 2
    bag = write(tmp_path / "overlap.bag", messages[half:] + messages[:half])  # written out of time order
    ours = Ros1BagContainer(bag)
    _, got = read(ours)
    assert ours.kind == "rosbag1-rosbags"
    _, want = read(RosbagsContainer(bag, "rosbag1"))
    assert got == want and [m[1] for m in got] == sorted(m[1] for m in got)


def test_truncated_bag_is_one_line(tmp_path: Path) -> None:
    bag = write(tmp_path / "drive.bag", drive())
    data = bag.read_bytes()
    for cut in (len(data) // 2, len(data) - 10, 3000):
        bag.write_bytes(data[:cut])
        with pytest.raises(BagError, match="truncated") as err, open_container(bag):
            pass
        assert "\n" not in str(err.value) and "drive.bag" in str(err.value)


def _record(data: bytes | bytearray, pos: int) -> tuple[int, int]:
    """(data offset, data length) of the bag record at ``pos``."""
    (hlen,) = struct.unpack_from("<I", data, pos)
    (dlen,) = struct.unpack_from("<I", data, pos + 4 + hlen)
    return pos + 8 + hlen, dlen


def test_counts_are_checked_against_the_chunk_infos(tmp_path: Path) -> None:
    bag = write(tmp_path / "drive.bag", drive())
    data = bytearray(bag.read_bytes())

    def record(pos: int) -> tuple[int, int]:
        return _record(data, pos)

    index = data.index(b"index_pos=")
    (pos,) = struct.unpack_from("<Q", data, index + len(b"index_pos="))
    for _ in range(5):  # the connection records
        start, length = record(pos)
        pos = start + length
    start, _length = record(pos)  # the first chunk-info record: (conn, count) pairs
    struct.pack_into("<I", data, start + 4, struct.unpack_from("<I", data, start + 4)[0] + 1)
    bag.write_bytes(bytes(data))
    with Ros1BagContainer(bag) as c, pytest.raises(BagError, match="index promises"):
        list(c.messages(list(c.topics)))


def test_times_are_checked_against_the_index_records(tmp_path: Path) -> None:
    bag = write(tmp_path / "drive.bag", drive())
    data = bytearray(bag.read_bytes())
    start, length = _record(data, len(b"#ROSBAG V2.0\n"))  # the bag header record (padded)
    start, length = _record(data, start + length)  # the first chunk
    entry, _length = _record(data, start + length)  # its first index record: (sec, nsec, offset) per message
    struct.pack_into("<I", data, entry + 4, struct.unpack_from("<I", data, entry + 4)[0] + 1)
    bag.write_bytes(bytes(data))
    with Ros1BagContainer(bag) as c, pytest.raises(BagError, match="index records after the chunk"):
        list(c.messages(list(c.topics)))


def test_a_real_recorders_bag_reads_as_rosbags_reads_it() -> None:
    # robot_localization's Husky drive, written by ROS's own recorder (bz2 chunks, connection records inside)
    bag = Path(__file__).resolve().parents[2] / "data" / "robot_localization" / "test1.bag"
    ours = Ros1BagContainer(bag)
    topics, got = read(ours)
    assert ours.kind == "rosbag1"
    want_topics, want = read(RosbagsContainer(bag, "rosbag1"))
    assert topics == want_topics and got == want and len(got) == 16806
