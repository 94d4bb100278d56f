"""Bags -> dataset format v1: ``revind convert bag SRC... -o DATASET``.

Each source (a ``.bag``, ``.db3``, ``.mcap`` file or a rosbag2 folder) is one independent recording. Sources
are sorted by name (their trajectory-id prefix); the trajectories of one source are its segments in
recording order, ``<stem>_s0000``, ``<stem>_s0001``, ... (see :mod:`datatools.bags.sync` for the splits).
Each source becomes one segment of shards (:meth:`~datatools.dataset.DatasetWriter.segment_writer`), so
``--workers N`` converts N sources at once in worker processes that write their shards themselves.

Memory: a recording is read twice. The first pass runs the synchroniser with each image's stamp and size
only (its bytes are dropped as soon as it is read) and, per trajectory, builds every column but the images,
the heading fusion included (:func:`trajectory_columns`, a few hundred bytes a frame); the second pass
streams each trajectory's JPEGs to the segment writer in pieces of :data:`PIECE_FRAMES` frames
(:meth:`~datatools.dataset.ShardSequenceWriter.begin` / ``append`` / ``end``). Peak memory is the
synchroniser's short window of images, one piece and one row group besides those columns, whatever the
length of a trajectory; ``--max-segment-frames`` only chooses how long trajectories may be. Between the
passes the memory the first freed goes back to the system (:func:`~datatools.memory.release_unused`), and
the driver keeps pyarrow from importing pandas. What still grows with a trajectory: its planned columns, the
heading fit's sparse system during the first pass, and a container reader's own index (ROS1 bags are read
without one, :mod:`datatools.bags.ros1`, unless that reader declines the bag). Measured by
``python tests/benchmarks/bench_bags.py --one-trajectory``.
"""

from __future__ import annotations

import hashlib
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
import pyarrow as pa
from tqdm import tqdm

from datatools import conversion, images
from datatools.bags import messages as m
from datatools.bags.containers import Container, open_recording
from datatools.bags.errors import BagError, SyncError
from datatools.bags.sync import (
    NS,
    Candidate,
    Matcher,
    Piece,
    SyncConfig,
    SyncStats,
    select_frames,
    split_on_gaps,
    split_on_stops,
    trajectory_pieces,
)
from datatools.bags.topics import ROLE_TYPES, ROLES, TopicChoice, choose_topics
from datatools.conversion import (
    SourceLayout,
    TrajectorySink,
    check_output,
    find_sources,
    fixed_list_array,
    resolve_workers,
)
from datatools.dataset import DatasetWriter
from datatools.engines import LOCAL, EngineConfig
from datatools.errors import RevindError
from datatools.memory import release_unused
from datatools.world_frame import FusionConfig, trajectory_world_frame, world_columns

BAG_SUFFIXES = (".bag", ".db3", ".mcap")
CLOCKS = ("header", "log")
PIECE_FRAMES = 64
"""Frames handed to the dataset writer at once (about 3 MB of 50 KB JPEGs)."""


@dataclass(frozen=True)
class BagOptions:
    """Everything a conversion of one bag depends on."""

    sync: SyncConfig = SyncConfig()
    clock: str = "header"
    """'header': the messages' header stamps (commands without a header use the recording time);
    'log': the recording time of every message (for bags with bad stamps)."""
    topics: dict[str, str | None] = field(default_factory=dict)
    """Explicit topics by role (image, odom, gps, cmd, imu); 'none' switches an optional role off."""
    profile: str = "generic"
    jpeg_quality: int = 90
    """Quality of JPEGs encoded from raw or PNG images (JPEG CompressedImage passes through)."""
    pose_frames: tuple[str, str] = ("odom", "base_link")
    """Parent and child frame of the pose when the pose source is /tf (tf2_msgs/TFMessage)."""
    world_frame: FusionConfig = FusionConfig()

    def validate(self) -> None:
        self.sync.validate()
        if self.clock not in CLOCKS:
            raise BagError(f"unknown clock {self.clock!r}", field="--clock", hint="header or log")
        if not 1 <= self.jpeg_quality <= 100:
            raise BagError("must be within 1..100", field="--jpeg-quality")
        if len(self.pose_frames) != 2 or not all(f.strip("/") for f in self.pose_frames):
            raise BagError("needs two frame names", field="--pose-frames", hint="e.g. --pose-frames odom,base_link")


@dataclass
class BagReport:
    source: str
    container: str = ""
    topics: dict[str, str | None] = field(default_factory=dict)
    pose_type: str | None = None
    """Message type of the pose source (None: images without poses)."""
    trajectories: int = 0
    frames: int = 0
    fallback_used: bool = False
    count_mismatch: dict[str, list[int]] = field(default_factory=dict)
    """topic -> [promised by the metadata or index, yielded]."""
    sync: SyncStats = field(default_factory=SyncStats)

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class BagConversionReport:
    output: Path
    frames: int
    trajectories: int
    skipped: list[tuple[str, str]]
    bags: list[BagReport]


def bag_stem(path: Path) -> str:
    return path.name if path.is_dir() else path.stem


def is_rosbag2_folder(path: Path) -> bool:
    return (path / "metadata.yaml").is_file()


LAYOUT = SourceLayout(
    error=BagError,
    is_file=lambda p: p.suffix.lower() in BAG_SUFFIXES,
    is_folder=is_rosbag2_folder,
    trajectory_id=bag_stem,
    sort_key=lambda stem: f"{stem}_s",
    missing_hint="pass .bag/.db3/.mcap files or rosbag2 folders",
    none_found="no bags found",
    none_hint="expected .bag, .db3, .mcap or rosbag2",
    id_name="trajectory id prefix",
    duplicate_hint="rename one, or convert them into separate datasets",
)
"""Bag sources: .bag/.db3/.mcap files and rosbag2 folders (a folder with metadata.yaml), sorted by stem."""


# ------------------------------------------------------------------------------------ one bag


def image_encodings(container: Container, limit: int = 10_000) -> dict[str, str]:
    """Image topic -> the encoding of its first message (reads until each has one, at most ``limit``)."""
    wanted = [t.name for t in container.topics.values() if t.msgtype in ROLE_TYPES["image"] and t.count != 0]
    found: dict[str, str] = {}
    if not wanted:
        return found
    for n, (topic, _log, raw) in enumerate(container.messages(wanted)):
        if topic not in found:
            try:
                found[topic] = m.image_encoding(container.deserialize(topic, raw), container.topics[topic].msgtype)
            except Exception:  # noqa: BLE001 - an undecodable message shows no encoding; conversion reports it
                found[topic] = "unreadable"
        if len(found) == len(wanted) or n >= limit:
            break
    return found


def pick_topics(container: Container, options: BagOptions, path: Path) -> TopicChoice:
    """The topics of one recording; image candidates are told apart by their first message's encoding."""
    explicit = options.topics
    encodings = {} if explicit.get("image") else image_encodings(container)
    return choose_topics(container.topics, explicit, options.profile, path, encodings)


def _decoders(
    container: Container, choice: TopicChoice, options: BagOptions | None = None
) -> dict[str, Callable[[bytes], tuple[int | None, Any]]]:
    """Per topic: raw bytes -> (header stamp ns or None, what the matcher takes for its role).

    A /tf pose source gives (None, None) for messages without the ``pose_frames`` transform.
    """
    roles = choice.role_of()
    out: dict[str, Callable[[bytes], tuple[int | None, Any]]] = {}
    frames = (options or BagOptions()).pose_frames
    for topic, role in roles.items():
        msgtype = choice.types[topic]
        ros1 = container.is_ros1(topic)
        tf = m.TfPose(*frames) if role == "odom" and msgtype == m.TF_MESSAGE else None

        def slow(
            raw: bytes, topic: str = topic, role: str = role, msgtype: str = msgtype, tf: m.TfPose | None = tf
        ) -> tuple[int | None, Any]:
            msg = container.deserialize(topic, raw)
            if role == "image":
                return m.stamp_ns(msg), m.image_payload(msg, msgtype)
            if tf is not None:
                return tf(msg)
            if role == "odom":
                return m.stamp_ns(msg), m.pose_values(msg, msgtype)
            if role == "gps":
                return m.stamp_ns(msg), m.gps_values(msg)
            if role == "cmd":
                return m.stamp_ns(msg), m.cmd_values(msg, msgtype)
            return m.stamp_ns(msg), m.imu_values(msg)

        fast: Callable[[bytes, bool], Any] | None = {
            ("odom", m.ODOMETRY): m.fast_odometry,
            ("image", m.COMPRESSED_IMAGE): m.fast_compressed_image,
            ("gps", m.NAVSATFIX): m.fast_navsatfix,
            ("cmd", m.TWIST): m.fast_twist,
        }.get((role, msgtype))
        if tf is not None:
            slow.tf = tf  # type: ignore[attr-defined]  # read by _frame_stream's check
        if fast is None:
            out[topic] = slow
        else:

            def decode(raw: bytes, fast: Any = fast, slow: Any = slow, ros1: bool = ros1) -> tuple[int | None, Any]:
                return fast(raw, ros1) or slow(raw)

            out[topic] = decode
    return out


@dataclass(frozen=True, slots=True)
class SizedImage:
    """An image as the first pass keeps it: its size as recorded (the synchroniser's window counts those
    bytes) and the length of its JPEG in the dataset."""

    nbytes: int
    jpeg_bytes: int


def _sized(decode: Callable[[bytes], tuple[int | None, Any]]) -> Callable[[bytes], tuple[int | None, Any]]:
    """The decoder of a JPEG passing through as :class:`SizedImage` (other images are encoded once selected)."""

    def sized(raw: bytes) -> tuple[int | None, Any]:
        stamp, payload = decode(raw)
        if payload.kind != "jpeg":
            return stamp, payload
        return stamp, SizedImage(payload.nbytes, payload.nbytes)

    return sized


def _frame_stream(
    container: Container,
    choice: TopicChoice,
    options: BagOptions,
    stats: SyncStats,
    tick: Callable[[int], None],
    sizes_only: bool = False,
) -> Iterator[Candidate]:
    """Stage 1 of the pipeline: container messages -> matched candidates (``sizes_only``: JPEGs as
    :class:`SizedImage`)."""
    roles = choice.role_of()
    decoders = _decoders(container, choice, options)
    if sizes_only and choice.image is not None:
        decoders[choice.image] = _sized(decoders[choice.image])
    matcher = Matcher(options.sync, stats, roles.values())
    log_clock = options.clock == "log"
    n = 0
    for topic, log_ns, raw in container.messages(choice.topics()):
        n += 1
        if n % 256 == 0:
            tick(256)
        role = roles[topic]
        try:
            stamp, value = decoders[topic](raw)
            if value is None:  # a /tf message without the pose transform
                continue
            t = log_ns if log_clock or stamp is None else stamp
            if role == "image":
                yield from matcher.push_image(t, log_ns, value)
            else:
                yield from matcher.push(role, t, log_ns, value)
        except RevindError as err:
            if err.path is None:  # name the bag and the topic (the matcher knows roles only)
                field = topic if err.field in (None, *ROLES) else err.field
                err = type(err)(err.problem, path=container.path, field=field, hint=err.hint)
            raise err from None
    tick(n % 256)
    tf = getattr(decoders.get(choice.odom or ""), "tf", None)
    if tf is not None and tf.matched == 0:
        parent, child = options.pose_frames
        raise BagError(
            f"{choice.odom} has no transform {parent} -> {child}; it has {tf.seen()}",
            path=container.path,
            field="--pose-frames",
            hint="name the pair with --pose-frames PARENT,CHILD (a direct transform, e.g. odom,base_link)",
        )
    yield from matcher.finish()


def _encode(frames: Iterable[Candidate], options: BagOptions, path: Path) -> Iterator[Candidate]:
    """JPEG of each selected frame; refuses images whose size changes within the bag."""
    size: tuple[int, int] | None = None
    for f in frames:
        try:
            f.jpeg = f.payload.jpeg(options.jpeg_quality)  # type: ignore[union-attr]
        except RevindError as err:
            raise type(err)(err.problem, path=path, field=err.field, hint=err.hint) from None
        f.payload = None
        f.digest = hashlib.sha256(f.jpeg).digest()
        this = images.jpeg_size(f.jpeg)  # type: ignore[arg-type]  # reads any bytes-like
        if this is None:
            raise BagError("an image is not a readable JPEG", path=path, field="image", hint="the bag is corrupt")
        if size is None:
            size = this
        elif this != size:
            raise SyncError(
                f"image size changes from {size[0]}x{size[1]} to {this[0]}x{this[1]} at {f.stamp / NS:.3f} s",
                path=path,
                field="image",
                hint="convert one camera resolution per dataset (split the bag at the change)",
            )
        yield f


def _jpeg_sizes(frames: Iterable[Candidate], options: BagOptions, path: Path) -> Iterator[Candidate]:
    """The first pass's stand-in for :func:`_encode`: images that are not passed through are encoded, and
    only their JPEG's length is kept."""
    for f in frames:
        if not isinstance(f.payload, SizedImage):
            assert f.payload is not None  # set by the matcher
            try:
                sized = SizedImage(f.payload.nbytes, len(f.payload.jpeg(options.jpeg_quality)))
            except RevindError as err:
                raise type(err)(err.problem, path=path, field=err.field, hint=err.hint) from None
            f.payload = sized  # type: ignore[assignment]  # the first pass keeps sizes where payloads were
        yield f


def _nan_cols(rows: list[tuple[float, ...] | None], width: int) -> np.ndarray:
    out = np.full((len(rows), width), np.nan)
    for i, r in enumerate(rows):
        if r is not None:
            out[i] = r
    return out


def _binary(blobs: list[bytes | memoryview]) -> pa.Array:
    """A binary array from one joined buffer (one copy; appending blob by blob re-grows the buffer)."""
    sizes = [len(b) for b in blobs]
    if sum(sizes) >= 2**31:  # beyond 32-bit offsets: let pyarrow chunk it
        return pa.chunked_array([pa.array(blobs[: len(blobs) // 2], pa.binary()), _binary(blobs[len(blobs) // 2 :])])
    offsets = np.zeros(len(blobs) + 1, np.int32)
    np.cumsum(sizes, out=offsets[1:])
    return pa.Array.from_buffers(pa.binary(), len(blobs), [None, pa.py_buffer(offsets), pa.py_buffer(b"".join(blobs))])


@dataclass(frozen=True)
class TrajectoryPlan:
    """What the first pass knows of one trajectory before its images stream."""

    columns: pa.Table
    """Every frame column but ``image``."""
    summary: dict[str, Any]
    """The world-frame fit's summary."""
    stamps: np.ndarray
    """The frames' stamps (ns): the second pass must select the same frames."""
    image_bytes: np.ndarray
    """The JPEGs' lengths (so the writer cuts shards where it would cut the whole trajectory)."""


@dataclass(frozen=True)
class FrameValues:
    """What the first pass keeps of a run of frames: their small values as arrays (NaN where missing)."""

    stamps: np.ndarray
    """Stamps (ns, int64)."""
    log_ns: np.ndarray
    odom: np.ndarray
    """(n, 5): x, y, yaw, linear and angular velocity."""
    gps: np.ndarray
    """(n, 4): lat, lon, altitude, fixed."""
    cmd: np.ndarray
    imu: np.ndarray
    jpeg_bytes: np.ndarray
    """The length of each frame's JPEG in the dataset."""

    @classmethod
    def of(cls, frames: list[Candidate]) -> FrameValues:
        return cls(
            np.array([f.stamp for f in frames], np.int64),
            np.array([f.log_ns for f in frames], np.int64),
            np.array([f.odom for f in frames], dtype=np.float64).reshape(len(frames), 5),
            _nan_cols([f.gps for f in frames], 4),
            _nan_cols([f.cmd for f in frames], 2),
            _nan_cols([f.imu for f in frames], 6),
            np.array([f.payload.jpeg_bytes for f in frames], np.int64),  # type: ignore[union-attr]
        )

    @classmethod
    def join(cls, runs: list[FrameValues]) -> FrameValues:
        return cls(*(np.concatenate([getattr(r, name) for r in runs]) for name in cls.__dataclass_fields__))


def trajectory_columns(
    values: FrameValues, traj_id: str, source: str, options: BagOptions
) -> tuple[pa.Table, dict[str, Any]]:
    """One trajectory's frame columns, all but ``image``, and its world-frame fit summary."""
    n = len(values.stamps)
    odom, gps, cmd, imu = values.odom, values.gps, values.cmd, values.imu
    x, y, yaw = odom[:, 0], odom[:, 1], odom[:, 2]
    lat, lon = gps[:, 0], gps[:, 1]
    stamps = values.stamps / NS
    world = trajectory_world_frame(stamps, lat, lon, x, y, yaw, None, options.world_frame)
    columns: dict[str, pa.Array] = {
        "traj_id": pa.array([traj_id] * n, pa.string()),
        "step": pa.array(np.arange(n, dtype=np.int32)),
        "timestamp": pa.array(stamps, pa.float64()),
        "lat": pa.array(lat),
        "lon": pa.array(lon),
        "x": pa.array(x),
        "y": pa.array(y),
        "yaw": pa.array(yaw),
        "linear_velocity": pa.array(cmd[:, 0].astype(np.float32)),
        "angular_velocity": pa.array(cmd[:, 1].astype(np.float32)),
        "collision": pa.array(np.zeros(n, bool)),
        **world_columns(world),
        "gps_altitude": pa.array(gps[:, 2]),
        "gps_is_fixed": pa.array(gps[:, 3] == 1.0),
        "odom_linear_velocity": pa.array(odom[:, 3].astype(np.float32)),
        "odom_angular_velocity": pa.array(odom[:, 4].astype(np.float32)),
        "imu_angular_velocity": fixed_list_array(imu[:, :3], 3),
        "imu_linear_acceleration": fixed_list_array(imu[:, 3:], 3),
        "log_time": pa.array(values.log_ns / NS, pa.float64()),
        "source_file": pa.array([source] * n, pa.string()),
    }
    return pa.table(columns), world.summary


def _selected(
    container: Container,
    choice: TopicChoice,
    options: BagOptions,
    path: Path,
    stats: SyncStats,
    tick: Callable[[int], None],
    first_pass: bool,
) -> Iterator[Piece]:
    """Stages 1 to 5 over one recording: the pieces of its trajectories (the first pass: images' sizes only)."""
    cfg = options.sync
    candidates = _frame_stream(container, choice, options, stats, tick, sizes_only=first_pass)
    selected = select_frames(split_on_gaps(candidates, cfg.max_gap_s, stats), cfg, stats)
    frames = _jpeg_sizes(selected, options, path) if first_pass else _encode(selected, options, path)
    return trajectory_pieces(split_on_stops(frames, cfg, stats), cfg, stats, PIECE_FRAMES)


def plan_trajectories(parts: list[Path], options: BagOptions, stem: str, source: str) -> Iterator[TrajectoryPlan]:
    """The first pass over a recording: each trajectory's columns but images, in order.

    Images recorded as JPEG are only measured; others are encoded here too, for the length of their JPEG.
    """
    with open_recording(parts) as container:
        choice = pick_topics(container, options, parts[0])
        runs: list[FrameValues] = []
        index = 0
        for piece in _selected(container, choice, options, parts[0], SyncStats(), lambda n: None, True):
            runs.append(FrameValues.of(piece.frames))
            if not piece.last:
                continue
            values = FrameValues.join(runs)
            columns, summary = trajectory_columns(values, f"{stem}_s{index:04d}", source, options)
            yield TrajectoryPlan(columns, summary, values.stamps, values.jpeg_bytes)
            runs = []
            index += 1


def _changed(path: Path) -> BagError:
    return BagError(
        "the second reading selects other frames than the first", path=path, hint="was the bag written to meanwhile?"
    )


def convert_one(
    recording: Path | Sequence[Path],
    options: BagOptions,
    sink: TrajectorySink,
    progress: bool = False,
    position: int | None = None,
) -> BagReport:
    """Read one recording (a bag, or several merged) and stream each trajectory to ``sink`` in order.

    Two readings (see the module docstring): the first plans every trajectory's columns, the second streams
    their images.
    """
    parts = [recording] if isinstance(recording, Path) else list(recording)
    path = parts[0]
    report = BagReport(source=" + ".join(map(str, parts)))
    stem = bag_stem(path)
    source_name = "+".join(p.name for p in parts)
    # the first pass ends before the second starts: two open readers would hold two message indexes
    plans = deque(plan_trajectories(parts, options, stem, source_name))
    release_unused()  # what the first pass freed (its reader's index, the heading fits), before images stream
    with open_recording(parts) as container:
        report.container = container.kind
        topics = container.topics
        choice = pick_topics(container, options, path)
        report.topics = {r: getattr(choice, r) for r in ("image", "odom", "gps", "cmd", "imu")}
        report.pose_type = choice.types.get(choice.odom or "")
        for role in ("image", "odom"):
            t = getattr(choice, role)
            if t is not None and topics[t].count == 0:
                raise BagError(f"topic {t} has no messages", path=path, field=f"--{role}-topic")
        if choice.odom is None and options.sync.spacing_m is not None:
            raise BagError("selecting by distance needs a pose source", path=path, field="--spacing", hint="use --rate")
        total = sum(max(0, topics[t].count) for t in choice.topics())
        bar = tqdm(total=total or None, unit="msg", desc=stem, disable=not progress, position=position, leave=False)
        stats = report.sync
        stamps_planned: np.ndarray | None = None  # of the trajectory streaming (its plan is dropped once begun)
        done = 0  # frames of the current trajectory streamed
        for piece in _selected(container, choice, options, path, stats, bar.update, False):
            if piece.first:
                if not plans:
                    raise _changed(path)
                plan = plans.popleft()
                sink.begin(plan.columns, plan.summary, plan.image_bytes)
                stamps_planned = plan.stamps
                del plan
                done = 0
            assert stamps_planned is not None  # a trajectory's first piece comes first
            k = len(piece.frames)
            stamps = np.array([f.stamp for f in piece.frames], np.int64)
            if not np.array_equal(stamps, stamps_planned[done : done + k]):
                raise _changed(path)
            if k:
                jpegs = _binary(cast(list[bytes | memoryview], [f.jpeg for f in piece.frames]))  # set by _encode
                digests = [f.digest for f in piece.frames]
                piece.frames.clear()  # the JPEGs live on in the joined buffer only
                sink.append(jpegs, digests)
                del jpegs
            done += k
            report.frames += k
            if piece.last:
                sink.end()
                report.trajectories += 1
        if plans:
            raise _changed(path)
        bar.close()
        report.fallback_used = container.fallback_used
        for t in choice.topics():
            promised, got = topics[t].count, container.counts.get(t, 0)
            if promised > 0 and got == 0:
                raise BagError(
                    f"the metadata promises {promised} messages on {t}, reading yields 0",
                    path=path,
                    field=t,
                    hint="the storage files are incomplete; re-copy the bag",
                )
            if promised >= 0 and got != promised:
                report.count_mismatch[t] = [promised, got]
    if report.frames == 0:
        raise BagError(
            f"no frames: {stats.images} images, {stats.dropped_no_odom} without odometry within --tolerance, "
            f"{stats.duplicate_stamps} with a repeated stamp, {stats.dropped_short} in too short trajectories",
            path=path,
            hint="pass --clock log if the header stamps are off; else check --odom-topic or raise --tolerance",
        )
    return report


# ------------------------------------------------------------------------------------ many bags


def gps_fixes(parts: list[Path], options: BagOptions) -> Iterator[tuple[float, float]]:
    """The (lat, lon) of a recording's GPS messages in recording order (none without a GPS topic)."""
    with open_recording(parts) as container:
        choice = pick_topics(container, options, parts[0])
        if choice.gps is None:
            return
        decode = _decoders(container, choice)[choice.gps]
        for _topic, _log, raw in container.messages([choice.gps]):
            lat, lon = decode(raw)[1][:2]
            yield lat, lon


@dataclass(frozen=True)
class BagSource:
    """Recordings as a conversion :class:`~datatools.conversion.Source`: one item (and task) per recording."""

    recordings: tuple[tuple[Path, ...], ...]
    options: BagOptions = BagOptions()
    progress: bool = False
    """A bar over the messages of each recording (for a single recording converted inline)."""
    kind: str = "bag"
    unit: str = "bag"

    def items(self) -> Sequence[list[Path]]:
        return [list(parts) for parts in self.recordings]

    def tasks(self, workers: int) -> list[list[list[Path]]]:
        return [[parts] for parts in self.items()]

    def fixes(self, item: list[Path]) -> Iterator[tuple[float, float]]:
        return gps_fixes(item, self.options)

    def convert(self, item: list[Path], add: TrajectorySink) -> BagReport:
        return convert_one(item, self.options, add, self.progress)

    def name(self, item: list[Path]) -> str:
        return " + ".join(map(str, item))

    def unreadable(self, item: list[Path], err: Exception) -> RevindError:
        return BagError(f"cannot be converted ({type(err).__name__}: {err})", path=item[0])

    def nothing_converted(self, output: Path) -> RevindError:
        return BagError("no bag could be converted", path=str(output), hint="see the skipped bags")


def convert_bags(
    sources: Iterable[str | Path],
    output: str | Path,
    options: BagOptions = BagOptions(),
    *,
    workers: int | None = 1,
    on_error: str = "fail",
    overwrite: bool = False,
    progress: bool = True,
    name: str | None = None,
    merge: bool = False,
    engine: EngineConfig = LOCAL,
) -> BagConversionReport:
    """Convert bags (files or folders of them) into a new dataset at ``output``; atomic.

    Each bag is one recording, or with ``merge`` all of them together are one (split bags, or bags recorded
    side by side; messages merged on recording time). Each recording is one segment of shards
    (:meth:`DatasetWriter.segment_writer`), written inline, with ``workers`` > 1 in worker processes, or
    one Ray task per recording (``engine``); the segments join the dataset in source order, so the
    dataset is the same either way.
    """
    options.validate()
    output = check_output(output, overwrite)
    paths = find_sources(sources, LAYOUT)
    recordings = (tuple(paths),) if merge else tuple((p,) for p in paths)
    workers = resolve_workers(workers, len(recordings))
    converter = {
        "kind": "bag",
        "clock": options.clock,
        "profile": options.profile,
        "sync": asdict(options.sync),
        "jpeg_quality": options.jpeg_quality,
        "order": "sources sorted by name",
        "merged": merge,
    }

    def add_reports(writer: DatasetWriter, reports: list[BagReport]) -> None:
        writer.converter["bags"] = [r.to_json() for r in reports]

    single = len(recordings) == 1
    done = conversion.convert(
        BagSource(recordings, options, progress=progress and single and workers <= 1 and not engine.is_ray),
        output,
        name=name,
        sources=[str(p) for p in paths],
        converter=converter,
        workers=workers,
        on_error=on_error,
        overwrite=overwrite,
        progress=progress and not single,
        engine=engine,
        finish=add_reports,
    )
    return BagConversionReport(
        output=output, frames=done.frames, trajectories=done.trajectories, skipped=done.skipped, bags=done.infos
    )
