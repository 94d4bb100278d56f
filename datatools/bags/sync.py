"""Header-stamp synchronisation, frame selection and trajectory splitting, all streaming.

The pipeline, each stage a generator over :class:`Candidate` (one image with what was matched to it):

1. :class:`Matcher`: every image is matched to the nearest odometry message within ``tolerance`` (none:
   the image is dropped and counted), the nearest GPS fix within ``gps_tolerance`` (none: NaN), the nearest
   IMU sample within ``tolerance`` (none: NaN) and the latest command at or before it, if not older than
   ``cmd_timeout`` (none: 0, the base has stopped; no command topic at all: NaN). An image is resolved as
   soon as every stream has passed its stamp (or has gone quiet for ``stale`` seconds of recording time, or
   ended), so only a short window of images is held.
2. :func:`split_on_gaps`: a new trajectory wherever consecutive matched images are more than ``max_gap``
   apart (a recording gap, or a stretch without odometry).
3. :func:`select_frames`: per trajectory, a grid every ``1/rate`` seconds (or every ``spacing`` metres of
   odometry path, counted in steps of at least 2 cm so that pose jitter at a standstill does not add up),
   anchored at the trajectory's first image; each grid point takes the nearest image
   (ties: the earlier one), an image is taken once. The last image is kept when the next grid point lies
   less than half a step after it, so a trajectory does not lose its end.
4. :func:`split_on_stops` (only when asked): a stop is a run of frames between which the robot moves slower
   than ``stop_speed``; a stop longer than ``split_on_stop`` seconds ends the trajectory at the frame where
   the robot came to rest and starts the next one at the frame where it moves off; the stationary frames in
   between are dropped (counted). Shorter pauses are kept as they are.
5. :func:`trajectory_pieces`: trajectories of at least ``min_frames`` frames, cut after ``max_frames``
   frames (a choice of how long a trajectory may be, not a memory bound: trajectories stream in pieces).

Times are integer nanoseconds throughout, so every container gives the same selection.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

from datatools.bags.errors import SyncError
from datatools.bags.messages import NO_POSE, ImagePayload

NS = 1_000_000_000


@dataclass(frozen=True)
class SyncConfig:
    """Parameters of the synchronisation and splitting (CLI flags in brackets)."""

    rate_hz: float = 4.0
    """Frames per second on the image stamps [--rate]; 0 keeps every image."""
    spacing_m: float | None = None
    """Select by odometry distance travelled instead of time [--spacing]."""
    tolerance_s: float = 0.2
    """Odometry and IMU: nearest message within this [--tolerance]."""
    gps_tolerance_s: float = 0.6
    """GPS: nearest fix within this; receivers publish at 1-10 Hz [--gps-tolerance]."""
    cmd_timeout_s: float = 0.5
    """A command older than this has lapsed: the base has stopped [--cmd-timeout]."""
    max_gap_s: float = 1.0
    """Split where consecutive matched images are further apart [--max-gap]."""
    split_on_stop_s: float | None = None
    """Split on stops longer than this; None: never [--split-on-stop]."""
    stop_speed_mps: float = 0.05
    """Below this speed between frames the robot is stopped [--stop-speed]."""
    max_frames: int = 2000
    """Cut trajectories after this many frames: a choice of trajectory length, not a memory bound (a trajectory
    of any length streams to disk) [--max-segment-frames]."""
    min_frames: int = 2
    """Drop trajectories shorter than this [--min-segment-frames]."""
    stale_s: float = 2.0
    """A stream silent for this long (recording time) no longer holds images back."""
    max_pending_images: int = 512  # images held back waiting for other streams, at most
    max_pending_bytes: int = 64 * 1024 * 1024  # and their bytes

    def validate(self) -> None:
        checks = [
            (self.rate_hz >= 0, "--rate", "must be >= 0"),
            (self.spacing_m is None or self.spacing_m > 0, "--spacing", "must be > 0"),
            (self.tolerance_s > 0, "--tolerance", "must be > 0"),
            (self.gps_tolerance_s > 0, "--gps-tolerance", "must be > 0"),
            (self.max_gap_s > 0, "--max-gap", "must be > 0"),
            (self.split_on_stop_s is None or self.split_on_stop_s > 0, "--split-on-stop", "must be > 0"),
            (self.max_frames >= 2, "--max-segment-frames", "must be >= 2"),
            (self.min_frames >= 1, "--min-segment-frames", "must be >= 1"),
        ]
        for ok, flag, problem in checks:
            if not ok:
                raise SyncError(problem, field=flag)


@dataclass
class SyncStats:
    images: int = 0
    duplicate_stamps: int = 0
    dropped_no_odom: int = 0
    gps_missing: int = 0
    selected: int = 0
    dropped_in_stops: int = 0
    dropped_short: int = 0
    splits_gap: int = 0
    splits_stop: int = 0
    splits_max_frames: int = 0


@dataclass(slots=True)
class Candidate:
    stamp: int
    log_ns: int
    payload: ImagePayload | None
    odom: tuple[float, ...]
    gps: tuple[float, ...] | None = None
    cmd: tuple[float, ...] | None = None
    imu: tuple[float, ...] | None = None
    new_segment: bool = False
    jpeg: bytes | memoryview | None = None
    digest: bytes = b""


class Stream:
    """Samples of one topic in stamp order; old samples are trimmed as frames are resolved."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.stamps: list[int] = []
        self.values: list[tuple[float, ...]] = []
        self.start = 0
        self.last_stamp: int | None = None
        self.last_log: int | None = None
        self.finished = False

    def append(self, stamp: int, log_ns: int, values: tuple[float, ...]) -> None:
        if self.last_stamp is not None and stamp < self.last_stamp:
            raise SyncError(
                f"stamps go back in time ({stamp / NS:.6f} s after {self.last_stamp / NS:.6f} s)",
                field=self.name,
                hint="pass --clock log to use the recording time instead of the header stamps",
            )
        self.stamps.append(stamp)
        self.values.append(values)
        self.last_stamp = stamp
        self.last_log = log_ns

    def nearest(self, t: int, tol: int) -> tuple[float, ...] | None:
        i = bisect.bisect_left(self.stamps, t, lo=self.start)
        best: int | None = None
        for j in (i - 1, i):  # the neighbours of t; ties go to the earlier sample
            inside = self.start <= j < len(self.stamps)
            if inside and (best is None or abs(self.stamps[j] - t) < abs(self.stamps[best] - t)):
                best = j
        if best is None or abs(self.stamps[best] - t) > tol:
            return None
        return self.values[best]

    def latest(self, t: int, max_age: int) -> tuple[float, ...] | None:
        j = bisect.bisect_right(self.stamps, t, lo=self.start) - 1
        if j < self.start or t - self.stamps[j] > max_age:
            return None
        return self.values[j]

    def passed(self, t: int, log_now: int, stale: int) -> bool:
        if self.finished or self.last_stamp is None or self.last_stamp > t:
            return True
        return log_now - (self.last_log or 0) > stale

    def trim(self, before: int) -> None:
        """Forget samples older than ``before`` except the last one before it."""
        i = bisect.bisect_left(self.stamps, before, lo=self.start) - 1
        self.start = max(self.start, i)
        if self.start > 4096 and self.start * 2 > len(self.stamps):
            del self.stamps[: self.start]
            del self.values[: self.start]
            self.start = 0


class Matcher:
    """Stage 1: feed messages in recording order, get matched images back in stamp order."""

    def __init__(self, config: SyncConfig, stats: SyncStats, roles: Iterable[str]) -> None:
        self.config = config
        self.stats = stats
        self.streams = {r: Stream(r) for r in roles if r != "image"}
        self.tol = round(config.tolerance_s * NS)
        self.gps_tol = round(config.gps_tolerance_s * NS)
        self.cmd_age = round(config.cmd_timeout_s * NS)
        self.stale = round(config.stale_s * NS)
        self.pending: deque[tuple[int, int, ImagePayload]] = deque()
        self.pending_bytes = 0
        self.last_image_stamp: int | None = None
        self.log_now = 0
        self.blocker: str | None = None
        margins = {"cmd": 0, "gps": self.gps_tol}
        self.horizons = [(r, s, margins.get(r, self.tol)) for r, s in self.streams.items()]

    def push_image(self, stamp: int, log_ns: int, payload: ImagePayload) -> Iterator[Candidate]:
        self.stats.images += 1
        self.log_now = max(self.log_now, log_ns)
        if self.last_image_stamp is not None:
            if stamp < self.last_image_stamp:
                raise SyncError(
                    f"image stamps go back in time at image {self.stats.images} "
                    f"({stamp / NS:.6f} s after {self.last_image_stamp / NS:.6f} s)",
                    field="image",
                    hint="pass --clock log to use the recording time instead of the header stamps",
                )
            if stamp == self.last_image_stamp:
                self.stats.duplicate_stamps += 1
                return
        self.last_image_stamp = stamp
        self.pending.append((stamp, log_ns, payload))
        self.pending_bytes += payload.nbytes
        yield from self._resolve()

    def push(self, role: str, stamp: int, log_ns: int, values: tuple[float, ...]) -> Iterator[Candidate]:
        self.log_now = max(self.log_now, log_ns)
        self.streams[role].append(stamp, log_ns, values)
        # Only the stream that held the oldest image back can release it now (staleness is rechecked on
        # every image, which also bounds the window).
        if self.pending and (self.blocker is None or self.blocker == role):
            yield from self._resolve()

    def finish(self) -> Iterator[Candidate]:
        for s in self.streams.values():
            s.finished = True
        yield from self._resolve()

    def _blocking(self, t: int) -> str | None:
        """The stream that has not passed image time ``t`` yet, or None when the image can be matched."""
        cfg = self.config
        if len(self.pending) > cfg.max_pending_images or self.pending_bytes > cfg.max_pending_bytes:
            return None
        for role, s, margin in self.horizons:
            if not s.passed(t + margin, self.log_now, self.stale):
                return role
        return None

    def _resolve(self) -> Iterator[Candidate]:
        while self.pending:
            self.blocker = self._blocking(self.pending[0][0])
            if self.blocker is not None:
                return
            stamp, log_ns, payload = self.pending.popleft()
            self.pending_bytes -= payload.nbytes
            cand = self._match(stamp, log_ns, payload)
            if cand is not None:
                yield cand

    def _match(self, t: int, log_ns: int, payload: ImagePayload) -> Candidate | None:
        odom = self.streams["odom"].nearest(t, self.tol) if "odom" in self.streams else None
        gps = imu = cmd = None
        if "gps" in self.streams:
            gps = self.streams["gps"].nearest(t, self.gps_tol)
            self.streams["gps"].trim(t - self.gps_tol)
        if gps is None:
            self.stats.gps_missing += 1
        if "imu" in self.streams:
            imu = self.streams["imu"].nearest(t, self.tol)
            self.streams["imu"].trim(t - self.tol)
        if "cmd" in self.streams:
            cmd = self.streams["cmd"].latest(t, self.cmd_age) or (0.0, 0.0)
            self.streams["cmd"].trim(t - self.cmd_age)
        if "odom" not in self.streams:  # images without a pose source
            return Candidate(t, log_ns, payload, NO_POSE, gps, cmd, imu)
        self.streams["odom"].trim(t - self.tol)
        if odom is None:
            self.stats.dropped_no_odom += 1
            return None
        return Candidate(t, log_ns, payload, odom, gps, cmd, imu)


def split_on_gaps(cands: Iterable[Candidate], max_gap_s: float, stats: SyncStats) -> Iterator[Candidate]:
    """Stage 2: mark the first candidate after a gap longer than ``max_gap_s`` as a new trajectory."""
    max_gap = round(max_gap_s * NS)
    prev: int | None = None
    for c in cands:
        if prev is None:
            c.new_segment = True
        elif c.stamp - prev > max_gap:
            c.new_segment = True
            stats.splits_gap += 1
        prev = c.stamp
        yield c


def grid_select(items: Iterable[tuple[float, Candidate]], step: float) -> Iterator[Candidate]:
    """Nearest item to each grid point ``c0 + k * step`` of each trajectory (see the module docstring)."""
    prev: tuple[float, Candidate] | None = None
    last: Candidate | None = None
    grid = 0.0

    def tail() -> Iterator[Candidate]:
        # strictly nearer the next grid point than half a step: on a tie the image belongs to the point
        # before it, which took an image already (ties go to the earlier), and two frames would be half a step apart
        if prev is not None and prev[1] is not last and grid - prev[0] < step / 2:
            yield prev[1]

    for coord, cand in items:
        if cand.new_segment or prev is None:
            yield from tail()
            yield cand
            last, grid, prev = cand, coord + step, (coord, cand)
            continue
        while coord >= grid:
            pick = prev[1] if grid - prev[0] <= coord - grid else cand
            if pick is not last:
                yield pick
                last = pick
            grid += step
        prev = (coord, cand)
    yield from tail()


def _with_distance(cands: Iterable[Candidate], deadband: float) -> Iterator[tuple[float, Candidate]]:
    """Odometry path length at each candidate; movement counts once ``deadband`` metres from the last
    counted point, so the jitter of a filtered pose while the robot stands still does not add up."""
    travelled = 0.0
    ax = ay = 0.0
    for c in cands:
        x, y = c.odom[0], c.odom[1]
        if c.new_segment:
            travelled, ax, ay = 0.0, x, y
        else:
            step = math.hypot(x - ax, y - ay)
            if step >= deadband:
                travelled += step
                ax, ay = x, y
        yield travelled, c


def select_frames(cands: Iterable[Candidate], config: SyncConfig, stats: SyncStats) -> Iterator[Candidate]:
    """Stage 3: frames at ``rate_hz`` on the stamps, or every ``spacing_m`` metres of odometry path."""
    if config.spacing_m is not None:
        chosen = grid_select(_with_distance(cands, min(0.02, config.spacing_m / 10)), config.spacing_m)
    elif config.rate_hz == 0:
        chosen = iter(cands)
    else:
        step = round(NS / config.rate_hz)
        chosen = grid_select(((c.stamp, c) for c in cands), step)
    for c in chosen:
        stats.selected += 1
        yield c


def split_on_stops(frames: Iterable[Candidate], config: SyncConfig, stats: SyncStats) -> Iterator[Candidate]:
    """Stage 4: split on stops longer than ``split_on_stop_s`` (see the module docstring)."""
    if config.split_on_stop_s is None:
        yield from frames
        return
    min_stop = round(config.split_on_stop_s * NS)
    prev: Candidate | None = None
    rest: Candidate | None = None  # the frame where the robot came to rest (already emitted)
    held: list[Candidate] = []  # still frames after ``rest``, not yet emitted
    long_stop = False

    def release(moving_on: bool) -> Iterator[Candidate]:
        nonlocal held, long_stop, rest
        if held:
            if long_stop:
                # keep the frame it moves off from as the start of the next trajectory (if it moves off)
                stats.dropped_in_stops += len(held) - (1 if moving_on else 0)
                if moving_on:
                    held[-1].new_segment = True
                    stats.splits_stop += 1
                    yield held[-1]
            else:
                yield from held
        held, long_stop, rest = [], False, None

    for f in frames:
        if f.new_segment or prev is None:
            yield from release(False)
            prev = f
            yield f
            continue
        dt = (f.stamp - prev.stamp) / NS
        dist = math.hypot(f.odom[0] - prev.odom[0], f.odom[1] - prev.odom[1])
        still = dt > 0 and dist / dt < config.stop_speed_mps
        if still:
            if rest is None:
                rest = prev
            held.append(f)
            if f.stamp - rest.stamp > min_stop:
                long_stop = True
                stats.dropped_in_stops += len(held) - 1
                held = held[-1:]
        else:
            yield from release(True)
            yield f
        prev = f
    yield from release(False)


@dataclass
class Piece:
    """Consecutive frames of one trajectory (:func:`trajectory_pieces`)."""

    frames: list[Candidate]
    first: bool
    """The trajectory's first piece."""
    last: bool
    """Its last piece (which may hold no frames)."""


def trajectory_pieces(
    frames: Iterable[Candidate], config: SyncConfig, stats: SyncStats, piece_frames: int = 64
) -> Iterator[Piece]:
    """Stage 5: trajectories of ``min_frames``..``max_frames`` frames, streamed in pieces of ``piece_frames``.

    A trajectory's frames are held until it has ``min_frames`` (so a short one is dropped before any of it
    is given out), then handed on ``piece_frames`` at a time: memory is one piece, whatever the length.
    """
    held: list[Candidate] = []
    count = 0  # frames of the current trajectory so far
    given = False  # a piece of it was handed on

    def close() -> Iterator[Piece]:
        nonlocal held, count, given
        if count >= config.min_frames:
            yield Piece(held, not given, True)
        elif count:
            stats.dropped_short += count
        held, count, given = [], 0, False

    for f in frames:
        if f.new_segment:
            yield from close()
        held.append(f)
        count += 1
        if count >= config.max_frames:
            stats.splits_max_frames += 1
            yield from close()
        elif len(held) >= piece_frames and count >= config.min_frames:
            yield Piece(held, not given, False)
            held, given = [], True
    yield from close()


def segments(frames: Iterable[Candidate], config: SyncConfig, stats: SyncStats) -> Iterator[list[Candidate]]:
    """Stage 5 with each trajectory whole (see :func:`trajectory_pieces`)."""
    current: list[Candidate] = []
    for piece in trajectory_pieces(frames, config, stats):
        current += piece.frames
        if piece.last:
            yield current
            current = []
