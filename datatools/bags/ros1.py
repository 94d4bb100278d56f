"""A sequential ROS1 bag (format 2.0) reader that keeps no per-message index.

rosbags' ROS1 reader indexes every message of a bag when it opens it, so its memory grows with the bag.
This reader keeps one small record per chunk: :func:`open_bag` reads the bag header and the index section
at the end of the file (the connection records and one chunk-info record per chunk, with the chunk's time
range and message count per connection) and each chunk's record header (its compression);
:meth:`Ros1Bag.messages` then reads the chunks in file order, decompresses one at a time (none and bz2
through the standard library, lz4 through the ``lz4`` package) and yields each chunk's messages sorted by
(time, connection order, position in the bag): the order rosbags' reader yields them in. That holds while
every chunk starts no earlier than the previous one ends; messages at a time shared by the end of one chunk
and the start of the next are held back and merged with the next chunk's.

Counts are checked as the chunks are read: each chunk must hold exactly the messages per connection that
its chunk-info record promises, at times within its range, and the index records that follow it (a time and
an offset per message, in any order) must name exactly its messages.

:func:`open_bag` returns None for bags it does not read this way -- chunks that overlap in time, an unknown
compression, encryption, another format version, connections without a message definition, unordered
chunks -- and the caller reads those with rosbags. A truncated or damaged bag raises
:class:`~datatools.bags.errors.BagError`.
"""

from __future__ import annotations

import bz2
import os
import struct
from collections.abc import Callable, Collection, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from datatools.bags.errors import BagError

MAGIC = b"#ROSBAG V2.0\n"
OP_MSGDATA = 2
OP_BAGHEADER = 3
OP_IDXDATA = 4
OP_CHUNK = 5
OP_CHUNK_INFO = 6
OP_CONNECTION = 7
REINDEX = "re-copy it, or repair it with `rosbag reindex`"

_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_TIME = struct.Struct("<II")


class Unsupported(Exception):
    """The bag is valid as far as read but not one this reader streams (the caller uses rosbags)."""


@dataclass(frozen=True, slots=True)
class Connection:
    id: int
    topic: str
    msgtype: str
    """As the bag names it (ROS1 ``pkg/Name``)."""
    msgdef: str
    md5sum: str


@dataclass(frozen=True, slots=True)
class Chunk:
    """One chunk as the index section and its record header describe it."""

    data_pos: int
    """File offset of the (compressed) chunk data."""
    data_size: int
    size: int
    """Length of the decompressed data."""
    compression: str
    start: int
    """Earliest message time (ns)."""
    end: int
    """Latest message time (ns), inclusive."""
    counts: tuple[tuple[int, int], ...]
    """(connection id, messages) for each connection in the chunk."""


def _fields(buf: bytes, path: Path, where: str) -> dict[str, bytes]:
    """The ``name=value`` fields of a record header."""
    out: dict[str, bytes] = {}
    pos, n = 0, len(buf)
    while pos < n:
        if pos + 4 > n:
            raise BagError(f"a record header at {where} is cut short", path=path, hint=REINDEX)
        (size,) = _U32.unpack_from(buf, pos)
        pos += 4
        end = pos + size
        eq = buf.find(b"=", pos, end)
        if end > n or eq < 0:
            raise BagError(f"a record header at {where} is malformed", path=path, hint=REINDEX)
        out[buf[pos:eq].decode("latin-1")] = buf[eq + 1 : end]
        pos = end
    return out


def _read(f: BinaryIO, size: int, path: Path, what: str) -> bytes:
    """``size`` bytes at ``f``'s position (a length past the end of the file is refused before reading)."""
    left = os.fstat(f.fileno()).st_size - f.tell()
    if size > left:
        raise BagError(
            f"is truncated: {what} needs {size} bytes, the file has {max(left, 0)} left", path=path, hint=REINDEX
        )
    data = f.read(size)
    if len(data) != size:
        raise BagError(f"is truncated: {what} ends after {len(data)} of {size} bytes", path=path, hint=REINDEX)
    return data


def _record(f: BinaryIO, path: Path, what: str) -> tuple[dict[str, bytes], int]:
    """The header fields of the record at ``f``'s position and the length of its data (not read)."""
    where = f"byte {f.tell()} ({what})"
    (hlen,) = _U32.unpack(_read(f, 4, path, what))
    header = _fields(_read(f, hlen, path, what), path, where)
    (dlen,) = _U32.unpack(_read(f, 4, path, what))
    return header, dlen


def _unpack(header: dict[str, bytes], name: str, layout: struct.Struct, path: Path, what: str) -> tuple[int, ...]:
    value = header.get(name)
    if value is None or len(value) != layout.size:
        raise BagError(f"{what} has no valid {name!r} field", path=path, hint=REINDEX)
    return layout.unpack(value)


def _u32(header: dict[str, bytes], name: str, path: Path, what: str) -> int:
    return int(_unpack(header, name, _U32, path, what)[0])


def _u64(header: dict[str, bytes], name: str, path: Path, what: str) -> int:
    return int(_unpack(header, name, _U64, path, what)[0])


def _time(header: dict[str, bytes], name: str, path: Path, what: str) -> int:
    sec, nsec = _unpack(header, name, _TIME, path, what)
    return sec * 1_000_000_000 + nsec


def _op(header: dict[str, bytes]) -> int:
    op = header.get("op", b"")
    return op[0] if len(op) == 1 else -1


def _decompressor(name: str) -> Callable[[bytes], bytes]:
    if name == "none":
        return lambda data: data
    if name == "bz2":
        return bz2.decompress
    if name == "lz4":
        try:
            from lz4.frame import decompress
        except ImportError:
            raise Unsupported("lz4 chunks need the lz4 package") from None
        return decompress
    raise Unsupported(f"compression {name!r}")


class Ros1Bag:
    """An opened bag (see the module doc); iterate it with :meth:`messages`."""

    def __init__(self, path: Path, f: BinaryIO, connections: list[Connection], chunks: list[Chunk]) -> None:
        self.path = path
        self._f = f
        self.connections = connections
        self.chunks = chunks
        self.counts: dict[int, int] = {c.id: 0 for c in connections}
        """Messages per connection id, as the chunk-info records promise."""
        for chunk in chunks:
            for cid, n in chunk.counts:
                self.counts[cid] += n

    def close(self) -> None:
        self._f.close()

    def _chunk_data(self, chunk: Chunk) -> bytes:
        self._f.seek(chunk.data_pos)
        raw = _read(self._f, chunk.data_size, self.path, f"the chunk at byte {chunk.data_pos}")
        try:
            data = _decompressor(chunk.compression)(raw)
        except Exception as err:  # noqa: BLE001 - any decompressor failure is one line
            raise BagError(
                f"the {chunk.compression} chunk at byte {chunk.data_pos} does not decompress ({type(err).__name__})",
                path=self.path,
                hint=REINDEX,
            ) from None
        if len(data) != chunk.size:
            raise BagError(
                f"the chunk at byte {chunk.data_pos} holds {len(data)} bytes, its header says {chunk.size}",
                path=self.path,
                hint=REINDEX,
            )
        return data

    def _chunk_messages(
        self, chunk: Chunk, rank: dict[int, int], seq: int
    ) -> tuple[list[tuple[int, int, int, int, bytes]], int]:
        """The wanted messages of one chunk as (time, rank, seq, connection id, data), its counts checked."""
        data = self._chunk_data(chunk)
        where = f"the chunk at byte {chunk.data_pos}"
        found: dict[int, list[tuple[int, int]]] = {}  # connection id -> (time, offset) of its messages
        out: list[tuple[int, int, int, int, bytes]] = []
        pos, n = 0, len(data)
        while pos < n:
            start = pos
            if pos + 4 > n:
                raise BagError(f"{where} ends inside a record", path=self.path, hint=REINDEX)
            (hlen,) = _U32.unpack_from(data, pos)
            hend = pos + 4 + hlen
            if hend + 4 > n:
                raise BagError(f"{where} ends inside a record", path=self.path, hint=REINDEX)
            header = _fields(data[pos + 4 : hend], self.path, where)
            (dlen,) = _U32.unpack_from(data, hend)
            dstart = hend + 4
            pos = dstart + dlen
            if pos > n:
                raise BagError(f"{where} ends inside a message", path=self.path, hint=REINDEX)
            op = _op(header)
            if op == OP_CONNECTION:
                continue
            if op != OP_MSGDATA:
                raise BagError(f"{where} holds a record of type {op}", path=self.path, hint=REINDEX)
            cid = _u32(header, "conn", self.path, f"a message in {where}")
            t = _time(header, "time", self.path, f"a message in {where}")
            if not chunk.start <= t <= chunk.end:
                raise BagError(
                    f"{where} holds a message at {t} ns, outside its index's range {chunk.start}..{chunk.end}",
                    path=self.path,
                    hint=REINDEX,
                )
            found.setdefault(cid, []).append((t, start))
            r = rank.get(cid)
            if r is not None:
                out.append((t, r, seq, cid, data[dstart:pos]))
                seq += 1
        counts = {cid: len(v) for cid, v in found.items()}
        promised = dict(chunk.counts)
        if counts != promised:
            raise BagError(
                f"{where} holds messages per connection {counts}, its index promises {promised}",
                path=self.path,
                hint=REINDEX,
            )
        index = self._index_records(chunk)
        if {c: sorted(v) for c, v in index.items()} != {c: sorted(v) for c, v in found.items()}:
            raise BagError(
                f"the index records after {where} do not match its messages' times and offsets",
                path=self.path,
                hint=REINDEX,
            )
        return out, seq

    def _index_records(self, chunk: Chunk) -> dict[int, list[tuple[int, int]]]:
        """The (time, offset) of each message per connection, from the index records after ``chunk``."""
        self._f.seek(chunk.data_pos + chunk.data_size)
        out: dict[int, list[tuple[int, int]]] = {}
        for _ in chunk.counts:
            what = f"an index record after the chunk at byte {chunk.data_pos}"
            header, dlen = _record(self._f, self.path, what)
            if _op(header) != OP_IDXDATA or _u32(header, "ver", self.path, what) != 1:
                raise BagError(f"{what} is not an index record of version 1", path=self.path, hint=REINDEX)
            cid, count = _u32(header, "conn", self.path, what), _u32(header, "count", self.path, what)
            if dlen != 12 * count:
                raise BagError(f"{what} holds {dlen} bytes for {count} messages", path=self.path, hint=REINDEX)
            entries = out.setdefault(cid, [])
            for sec, nsec, offset in struct.iter_unpack("<III", _read(self._f, dlen, self.path, what)):
                entries.append((sec * 1_000_000_000 + nsec, offset))
        return out

    def messages(self, connections: Collection[int]) -> Iterator[tuple[Connection, int, bytes]]:
        """(connection, time ns, serialised message) of the ``connections`` (ids), in time order.

        Chunks without any of them are not read.
        """
        order = [c.id for c in self.connections if c.id in connections]
        rank = {cid: i for i, cid in enumerate(order)}
        by_id = {c.id: c for c in self.connections}
        held: list[tuple[int, int, int, int, bytes]] = []
        seq = 0
        last = len(self.chunks) - 1
        for i, chunk in enumerate(self.chunks):
            items = held
            if any(cid in rank for cid, _n in chunk.counts):
                fresh, seq = self._chunk_messages(chunk, rank, seq)
                items = held + fresh
                items.sort(key=lambda m: m[:3])
                del fresh
            upto = len(items)
            if i < last:  # what the next chunk may still precede (it starts no earlier than this one ends)
                boundary = self.chunks[i + 1].start
                while upto and items[upto - 1][0] >= boundary:
                    upto -= 1
            held = items[upto:]
            for m in items[:upto]:
                yield by_id[m[3]], m[0], m[4]
            del items


def _connection(f: BinaryIO, path: Path) -> Connection:
    what = "a connection record of the index"
    header, dlen = _record(f, path, what)
    if _op(header) != OP_CONNECTION:
        raise Unsupported("the index section does not start with its connection records")
    cid = _u32(header, "conn", path, what)
    topic = header.get("topic", b"").decode("utf-8", "replace")
    info = _fields(_read(f, dlen, path, what), path, what)
    msgtype = info.get("type", b"").decode("utf-8", "replace")
    msgdef = info.get("message_definition", b"").decode("utf-8", "replace")
    md5sum = info.get("md5sum", b"").decode("utf-8", "replace")
    if not topic or not msgtype or not msgdef.strip():
        raise Unsupported(f"connection {cid} lacks a topic, type or message definition")
    return Connection(cid, topic, msgtype, msgdef, md5sum)


def _chunk_info(f: BinaryIO, path: Path) -> tuple[int, int, int, tuple[tuple[int, int], ...]]:
    what = "a chunk-info record of the index"
    header, dlen = _record(f, path, what)
    if _op(header) != OP_CHUNK_INFO:
        raise Unsupported("the index section holds other records than connections and chunk infos")
    if _u32(header, "ver", path, what) != 1:
        raise Unsupported("chunk-info version other than 1")
    pos = _u64(header, "chunk_pos", path, what)
    start, end = _time(header, "start_time", path, what), _time(header, "end_time", path, what)
    count = _u32(header, "count", path, what)
    if dlen != 8 * count:
        raise BagError(f"{what} holds {dlen} bytes for {count} connections", path=path, hint=REINDEX)
    data = _read(f, dlen, path, what)
    counts = tuple((int(a), int(b)) for a, b in struct.iter_unpack("<II", data))
    return pos, start, end, counts


def _chunk(f: BinaryIO, path: Path, info: tuple[int, int, int, tuple[tuple[int, int], ...]]) -> Chunk:
    pos, start, end, counts = info
    f.seek(pos)
    what = f"the chunk record at byte {pos}"
    header, dlen = _record(f, path, what)
    if _op(header) != OP_CHUNK:
        raise BagError(f"the index points at byte {pos}, which is not a chunk", path=path, hint=REINDEX)
    compression = header.get("compression", b"").decode("latin-1")
    _decompressor(compression)
    return Chunk(f.tell(), dlen, _u32(header, "size", path, what), compression, start, end, counts)


def open_bag(path: Path) -> Ros1Bag | None:
    """The bag at ``path`` opened for sequential reading, or None where rosbags should read it."""
    f = open(path, "rb")  # noqa: SIM115 - owned by the returned Ros1Bag
    try:
        bag = _open(path, f)
    except Unsupported:
        f.close()
        return None
    except BaseException:
        f.close()
        raise
    return bag


def _open(path: Path, f: BinaryIO) -> Ros1Bag:
    if f.read(len(MAGIC)) != MAGIC:
        raise Unsupported("not a ROS1 bag of format 2.0")
    what = "the bag header"
    header, _dlen = _record(f, path, what)
    if _op(header) != OP_BAGHEADER:
        raise Unsupported("no bag header record")
    if header.get("encryptor"):
        raise Unsupported("encrypted")
    index_pos = _u64(header, "index_pos", path, what)
    conn_count = _u32(header, "conn_count", path, what)
    chunk_count = _u32(header, "chunk_count", path, what)
    if index_pos == 0 or chunk_count == 0 or conn_count == 0:
        raise Unsupported("unindexed or empty")
    size = f.seek(0, 2)
    if index_pos >= size:
        raise BagError(
            f"is truncated: its index should start at byte {index_pos}, the file has {size} bytes",
            path=path,
            hint=REINDEX,
        )
    f.seek(index_pos)
    connections = [_connection(f, path) for _ in range(conn_count)]
    infos = [_chunk_info(f, path) for _ in range(chunk_count)]
    ids = {c.id for c in connections}
    if len(ids) != len(connections) or any(cid not in ids for info in infos for cid, _n in info[3]):
        raise Unsupported("connection ids repeat or chunks name unknown connections")
    chunks = [_chunk(f, path, info) for info in infos if info[3]]
    for a, b in zip(chunks, chunks[1:], strict=False):
        if b.data_pos <= a.data_pos or b.start < a.end:
            raise Unsupported("chunks out of file order or overlapping in time")
    return Ros1Bag(path, f, connections, chunks)
