"""Open any bag container as one stream of decoded messages in recording (log-time) order.

Supported: ROS1 ``.bag`` (read chunk by chunk without a message index, :mod:`datatools.bags.ros1`; rosbags'
reader for the bags that reader declines); rosbag2 folders (``metadata.yaml`` with sqlite3 or mcap
storage); bare ``.db3``; ``.mcap`` with the ``ros2`` profile (rosbag2 or any other writer: rosbags'
AnyReader) and MCAP files of other profiles, notably ``ros1`` (the ``mcap`` reader; messages decoded with
a rosbags typestore built from the file's schemas, so every container yields the same message classes).

rosbags >= 0.11.6 can silently yield zero messages from a rosbag2 folder (its reader matches the
connections of ``metadata.yaml`` against those of the storage files by QoS and type hash; when they
differ, nothing matches). Before reading, :class:`Rosbag2FolderContainer` probes each wanted topic that
``metadata.yaml`` promises messages for; if rosbags yields none it opens the storage files directly
(sqlite3 via the ``sqlite3`` module, mcap via the ``mcap`` reader). Iterated counts are compared with the
metadata afterwards (:attr:`Container.counts`).
"""

from __future__ import annotations

import contextlib
import heapq
import sqlite3
from abc import ABC, abstractmethod
from collections.abc import Collection, Iterator
from dataclasses import dataclass
from pathlib import Path, PurePath
from types import TracebackType
from typing import Any

from datatools.bags import ros1
from datatools.bags.errors import BagError

MCAP_MAGIC = b"\x89MCAP0\r\n"


@dataclass(frozen=True)
class TopicInfo:
    name: str
    msgtype: str
    """Normalised ``pkg/msg/Name`` (ROS1 ``pkg/Name`` gets the ``msg`` part)."""
    count: int
    """Messages the container's index or metadata promises (-1 when it does not say)."""


def normalise_msgtype(name: str) -> str:
    parts = name.split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return name


def _unreadable(path: Path, err: BaseException, what: str = "cannot be opened") -> BagError:
    detail = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
    repair = {".bag": "`rosbag reindex`", ".mcap": "`mcap recover`"}.get(path.suffix.lower())
    for storage in path.glob("*.mcap") if path.is_dir() else ():
        repair = f"`mcap recover` on {storage.name}"
    hint = "the file is truncated or corrupt; re-copy it" + (f" or repair it with {repair}" if repair else "")
    return BagError(f"{what} ({type(err).__name__}: {detail})", path=path, hint=hint)


class Container(ABC):
    """One recording. Use as a context manager.

    :meth:`messages` yields ``(topic, log_time_ns, raw)`` (serialised bytes), :meth:`deserialize` turns
    ``raw`` into a rosbags message object, :meth:`is_ros1` says which serialisation it is in (ROS1 or CDR),
    so that hot message types can be parsed without building objects (:mod:`datatools.bags.messages`).
    """

    kind: str = "?"

    def __init__(self, path: Path) -> None:
        self.path = path
        self.counts: dict[str, int] = {}
        """Messages yielded per topic by the last :meth:`messages` run."""
        self.fallback_used = False

    @property
    @abstractmethod
    def topics(self) -> dict[str, TopicInfo]: ...

    @abstractmethod
    def _iter(self, topics: Collection[str]) -> Iterator[tuple[str, int, bytes]]: ...

    @abstractmethod
    def deserialize(self, topic: str, raw: bytes) -> Any: ...

    @abstractmethod
    def is_ros1(self, topic: str) -> bool: ...

    def open(self) -> None:  # noqa: B027 - optional hook
        pass

    def close(self) -> None:  # noqa: B027 - optional hook
        pass

    def __enter__(self) -> Container:
        try:
            self.open()
        except BagError:
            raise
        except Exception as err:  # noqa: BLE001 - any reader failure is one line for the user
            raise _unreadable(self.path, err) from err
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None):
        self.close()
        return False

    def decoded(self, topics: Collection[str]) -> Iterator[tuple[str, int, Any]]:
        """Like :meth:`messages`, with each message deserialised."""
        for topic, log_ns, raw in self.messages(topics):
            yield topic, log_ns, self.deserialize(topic, raw)

    def messages(self, topics: Collection[str]) -> Iterator[tuple[str, int, bytes]]:
        """Serialised messages of ``topics`` in log-time order; reader failures become :class:`BagError`."""
        self.counts = counts = {t: 0 for t in topics}
        try:
            for item in self._iter(topics):
                counts[item[0]] += 1
                yield item
        except BagError:
            raise
        except Exception as err:  # noqa: BLE001
            raise _unreadable(self.path, err, f"cannot be read after {sum(counts.values())} messages") from err


# ------------------------------------------------------------------------------------- rosbags based


def _default_typestore(ros1: bool) -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)


class RosbagsContainer(Container):
    """ROS1 ``.bag``, bare ``.db3`` and ros2-profile ``.mcap`` through rosbags' AnyReader."""

    def __init__(self, path: Path, kind: str) -> None:
        super().__init__(path)
        self.kind = kind
        self._reader: Any = None
        self._msgtypes: dict[str, str] = {}

    def open(self) -> None:
        from rosbags.highlevel import AnyReader, AnyReaderError

        # Bags carry their message definitions; the default store (slow to import) is for those that do not.
        self._reader = AnyReader([self.path])
        try:
            self._reader.open()
        except AnyReaderError as err:
            if "no type definitions" not in str(err):
                raise
            self._reader = AnyReader([self.path], default_typestore=_default_typestore(self.path.suffix == ".bag"))
            self._reader.open()
        self._msgtypes = {c.topic: c.msgtype for c in self._reader.connections}

    def close(self) -> None:
        if self._reader is not None and self._reader.stack is not None:
            self._reader.close()
        self._reader = None

    @property
    def topics(self) -> dict[str, TopicInfo]:
        return {
            name: TopicInfo(name, normalise_msgtype(info.msgtype or "?"), int(info.msgcount))
            for name, info in self._reader.topics.items()
        }

    def _connections(self, topics: Collection[str]) -> list[Any]:
        return [c for c in self._reader.connections if c.topic in topics]

    def _iter(self, topics: Collection[str]) -> Iterator[tuple[str, int, bytes]]:
        conns = self._connections(topics)
        if not conns:
            return
        yield from ((conn.topic, log_ns, raw) for conn, log_ns, raw in self._reader.messages(connections=conns))

    def deserialize(self, topic: str, raw: bytes) -> Any:
        return self._reader.deserialize(raw, self._msgtypes[topic])

    def is_ros1(self, topic: str) -> bool:
        return not self._reader.is2


class Ros1BagContainer(Container):
    """A ROS1 ``.bag`` read chunk by chunk (:mod:`datatools.bags.ros1`), its messages decoded with a rosbags
    typestore built from the bag's message definitions (as rosbags' AnyReader builds it); bags that reader
    declines (chunks overlapping in time, ...) are read with rosbags' reader (kind ``rosbag1-rosbags``)."""

    kind = "rosbag1"

    def __init__(self, path: Path) -> None:
        super().__init__(path)
        self._bag: ros1.Ros1Bag | None = None
        self._rosbags: RosbagsContainer | None = None
        self._typestore: Any = None
        self._conns: dict[str, list[ros1.Connection]] = {}

    def open(self) -> None:
        bag = ros1.open_bag(self.path)
        if bag is not None:
            try:
                self._typestore = _ros1_typestore(bag.connections)
            except Exception:  # noqa: BLE001 - rosbags' reader gives its own error for such definitions
                bag.close()
                bag = None
        if bag is None:
            self.kind = "rosbag1-rosbags"
            self._rosbags = RosbagsContainer(self.path, self.kind)
            self._rosbags.open()
            return
        self._bag = bag
        for conn in bag.connections:
            self._conns.setdefault(conn.topic, []).append(conn)

    def close(self) -> None:
        if self._rosbags is not None:
            self._rosbags.close()
        if self._bag is not None:
            self._bag.close()
        self._bag = self._rosbags = None

    @property
    def topics(self) -> dict[str, TopicInfo]:
        if self._rosbags is not None:
            return self._rosbags.topics
        assert self._bag is not None
        counts = self._bag.counts
        out = {}
        for topic, conns in self._conns.items():
            types = {c.msgtype for c in conns}
            msgtype = normalise_msgtype(types.pop()) if len(types) == 1 else "?"
            out[topic] = TopicInfo(topic, msgtype, sum(counts[c.id] for c in conns))
        return out

    def _iter(self, topics: Collection[str]) -> Iterator[tuple[str, int, bytes]]:
        if self._rosbags is not None:
            yield from self._rosbags._iter(topics)
            return
        assert self._bag is not None
        ids = {c.id for t in topics for c in self._conns.get(t, ())}
        if ids:
            yield from ((conn.topic, t, raw) for conn, t, raw in self._bag.messages(ids))

    def deserialize(self, topic: str, raw: bytes) -> Any:
        if self._rosbags is not None:
            return self._rosbags.deserialize(topic, raw)
        from rosbags.serde import SerdeError

        msgtype = normalise_msgtype(self._conns[topic][0].msgtype)
        try:
            return self._typestore.deserialize_ros1(raw, msgtype)
        except SerdeError as err:
            raise BagError(f"a message cannot be decoded as {msgtype} ({err})", path=self.path, field=topic) from None

    def is_ros1(self, topic: str) -> bool:
        return True


def _ros1_typestore(connections: list[ros1.Connection]) -> Any:
    """A typestore of the connections' message definitions, each checked against its md5sum."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    types: dict[str, Any] = {}
    for conn in connections:
        types.update(get_types_from_msg(conn.msgdef, normalise_msgtype(conn.msgtype)))
    typestore = get_typestore(Stores.EMPTY)
    typestore.register(types)
    for conn in connections:
        have = typestore.generate_msgdef(normalise_msgtype(conn.msgtype))[1]
        if conn.md5sum and have != conn.md5sum:
            raise ValueError(f"{conn.msgtype}: md5sum {conn.md5sum} != {have}")
    return typestore


class Rosbag2FolderContainer(RosbagsContainer):
    """A rosbag2 folder; falls back to its storage files when rosbags yields nothing (see module doc)."""

    def __init__(self, path: Path) -> None:
        super().__init__(path, "rosbag2")
        self._direct: DirectStorageContainer | None = None

    def open(self) -> None:
        super().open()
        storage = self._metadata().get("storage_identifier", "?")
        self.kind = f"rosbag2-{storage}"

    def close(self) -> None:
        if self._direct is not None:
            self._direct.close()
            self._direct = None
        super().close()

    def _metadata(self) -> dict[str, Any]:
        from ruamel.yaml import YAML

        data = YAML(typ="safe").load((self.path / "metadata.yaml").read_text())
        return data["rosbag2_bagfile_information"]

    def _yields_nothing(self, conn: Any) -> bool:
        gen = self._reader.messages(connections=[conn])
        try:
            return next(gen, None) is None
        finally:
            gen.close()

    def _iter(self, topics: Collection[str]) -> Iterator[tuple[str, int, Any]]:
        conns = self._connections(topics)
        if any(c.msgcount > 0 and self._yields_nothing(c) for c in conns):
            meta = self._metadata()
            files = [self.path / PurePath(p).name for p in meta["relative_file_paths"]]
            if meta.get("compression_mode", "").lower() not in ("", "none"):
                raise BagError(
                    "rosbags yields no messages from this compressed rosbag2 folder",
                    path=self.path,
                    hint="decompress it (`ros2 bag convert`) and convert again",
                )
            self._direct = DirectStorageContainer(self.path, files, meta["storage_identifier"])
            self._direct.open()
            self.fallback_used = True
            yield from self._direct._iter(topics)
            return
        yield from super()._iter(topics)

    def deserialize(self, topic: str, raw: bytes) -> Any:
        if self._direct is not None:
            return self._direct.deserialize(topic, raw)
        return super().deserialize(topic, raw)


# ---------------------------------------------------------------------- storage files read directly


def _register_definitions(typestore: Any, definitions: dict[str, tuple[str, str]]) -> None:
    """Add ``{msgtype: (encoding, text)}`` definitions (ros1msg, ros2msg, ros2idl) to ``typestore``."""
    from rosbags.typesys import get_types_from_idl, get_types_from_msg

    types: dict[str, Any] = {}
    for msgtype, (encoding, text) in definitions.items():
        if not text.strip():
            continue
        if encoding in ("ros1msg", "ros2msg", "msg"):
            types.update(get_types_from_msg(text, msgtype))
        elif encoding in ("ros2idl", "idl", "omgidl"):
            sep = "=" * 80 + "\n"
            chunks = text.split(sep)[1:] if text.startswith(f"{sep}IDL: ") else [text]
            for chunk in chunks:
                types.update(get_types_from_idl(chunk.split("\n", 1)[1] if chunk.startswith("IDL: ") else chunk))
    missing = {k: v for k, v in types.items() if k not in typestore.fielddefs}
    typestore.register(missing)


class DirectStorageContainer(Container):
    """rosbag2 storage files read without rosbags' folder reader (the fallback)."""

    def __init__(self, path: Path, files: list[Path], storage: str) -> None:
        super().__init__(path)
        self.kind = f"rosbag2-{storage}-direct"
        self.files = files
        self.storage = storage
        self._topics: dict[str, TopicInfo] = {}
        self._dbs: list[sqlite3.Connection] = []
        self._typestore: Any = None

    def open(self) -> None:
        if self.storage not in ("sqlite3", "mcap"):
            raise BagError(f"storage {self.storage!r} is not supported", path=self.path, field="storage_identifier")
        self._typestore = _default_typestore(False)
        definitions: dict[str, tuple[str, str]] = {}
        counts: dict[str, list[Any]] = {}
        for f in self.files:
            if self.storage == "sqlite3":
                db = sqlite3.connect(f"file:{f}?mode=ro", uri=True)
                self._dbs.append(db)
                tables = {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
                rows = db.execute(
                    "SELECT topics.name, topics.type, COUNT(messages.id) FROM topics "
                    "LEFT JOIN messages ON messages.topic_id = topics.id GROUP BY topics.id"
                )
                for name, typ, n in rows:
                    counts.setdefault(name, [typ, 0])[1] += n
                if "message_definitions" in tables:
                    for typ, enc, text in db.execute(
                        "SELECT topic_type, encoding, encoded_message_definition FROM message_definitions"
                    ):
                        definitions[typ] = (enc, text)
            else:
                for name, typ, n, (enc, text) in _mcap_channels(f):
                    counts.setdefault(name, [typ, 0])[1] += n
                    definitions[typ] = (enc, text)
        _register_definitions(self._typestore, definitions)
        self._topics = {n: TopicInfo(n, normalise_msgtype(t), c) for n, (t, c) in counts.items()}

    def close(self) -> None:
        for db in self._dbs:
            db.close()
        self._dbs = []

    @property
    def topics(self) -> dict[str, TopicInfo]:
        return self._topics

    def _iter(self, topics: Collection[str]) -> Iterator[tuple[str, int, bytes]]:
        wanted = [n for n in topics if n in self._topics]
        if self.storage == "sqlite3":
            streams = [self._sqlite_rows(db, wanted) for db in self._dbs]
        else:
            streams = [_mcap_raw(f, wanted) for f in self.files]
        for log_ns, topic, raw in heapq.merge(*streams, key=lambda r: r[0]):
            yield topic, log_ns, raw

    def deserialize(self, topic: str, raw: bytes) -> Any:
        return self._typestore.deserialize_cdr(raw, self._topics[topic].msgtype)

    def is_ros1(self, topic: str) -> bool:
        return False

    @staticmethod
    def _sqlite_rows(db: sqlite3.Connection, topics: list[str]) -> Iterator[tuple[int, str, bytes]]:
        marks = ",".join("?" * len(topics))
        cur = db.execute(
            "SELECT messages.timestamp, topics.name, messages.data FROM messages "
            f"JOIN topics ON messages.topic_id = topics.id WHERE topics.name IN ({marks}) "
            "ORDER BY messages.timestamp, messages.id",
            topics,
        )
        yield from cur


def _mcap_channels(path: Path) -> list[tuple[str, str, int, tuple[str, str]]]:
    """(topic, schema name, message count, (schema encoding, schema text)) of each channel of an MCAP file."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    if summary is None:
        raise BagError("has no summary section (truncated?)", path=path, hint="repair it with `mcap recover`")
    counts = summary.statistics.channel_message_counts if summary.statistics else {}
    out = []
    for cid, ch in summary.channels.items():
        schema = summary.schemas.get(ch.schema_id)
        name = schema.name if schema else "?"
        definition = (schema.encoding, schema.data.decode(errors="replace")) if schema else ("", "")
        out.append((ch.topic, name, int(counts.get(cid, -1)), definition))
    return out


def _mcap_raw(path: Path, topics: list[str]) -> Iterator[tuple[int, str, bytes]]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(topics=topics, log_time_order=True):
            yield message.log_time, channel.topic, message.data


class McapContainer(Container):
    """An MCAP file read with the ``mcap`` reader (ros1 profile, or any profile with ros1/cdr messages)."""

    def __init__(self, path: Path, profile: str) -> None:
        super().__init__(path)
        self.kind = f"mcap-{profile or 'noprofile'}"
        self._topics: dict[str, TopicInfo] = {}
        self._encodings: dict[str, str] = {}
        self._typestore: Any = None

    def open(self) -> None:
        from mcap.reader import make_reader
        from rosbags.typesys import Stores, get_typestore

        with open(self.path, "rb") as f:
            summary = make_reader(f).get_summary()
        if summary is None:
            raise BagError("has no summary section (truncated?)", path=self.path, hint="repair it with `mcap recover`")
        counts = summary.statistics.channel_message_counts if summary.statistics else {}
        self._typestore = get_typestore(Stores.EMPTY)
        definitions: dict[str, tuple[str, str]] = {}
        for cid, ch in summary.channels.items():
            schema = summary.schemas.get(ch.schema_id)
            msgtype = normalise_msgtype(schema.name) if schema else "?"
            self._topics[ch.topic] = TopicInfo(ch.topic, msgtype, int(counts.get(cid, -1)))
            self._encodings[ch.topic] = ch.message_encoding
            if schema is not None and ch.message_encoding in ("ros1", "cdr"):
                definitions[msgtype] = (schema.encoding, schema.data.decode(errors="replace"))
        _register_definitions(self._typestore, definitions)

    @property
    def topics(self) -> dict[str, TopicInfo]:
        return self._topics

    def _iter(self, topics: Collection[str]) -> Iterator[tuple[str, int, bytes]]:
        wanted = [t for t in topics if t in self._topics]
        for t in wanted:
            if self._encodings[t] not in ("ros1", "cdr"):
                raise BagError(
                    f"message encoding {self._encodings[t]!r} is not supported (ros1 or cdr)",
                    path=self.path,
                    field=t,
                    hint="convert the file to a ROS bag first",
                )
        for log_ns, topic, raw in _mcap_raw(self.path, wanted):
            yield topic, log_ns, raw

    def deserialize(self, topic: str, raw: bytes) -> Any:
        ts = self._typestore
        decode = ts.deserialize_ros1 if self.is_ros1(topic) else ts.deserialize_cdr
        return decode(raw, self._topics[topic].msgtype)

    def is_ros1(self, topic: str) -> bool:
        return self._encodings[topic] == "ros1"


class MergedContainer(Container):
    """Several containers read as one recording (split bags, or bags recorded side by side).

    Messages are merged on their recording times; a topic present in several parts must have one type and
    one serialisation.
    """

    kind = "merged"

    def __init__(self, parts: list[Container]) -> None:
        super().__init__(parts[0].path)
        self.parts = parts
        self._owner: dict[str, Container] = {}
        self._stack = contextlib.ExitStack()

    def open(self) -> None:
        for part in self.parts:
            self._stack.enter_context(part)
        self.kind = "merged(" + ",".join(p.kind for p in self.parts) + ")"
        for part in self.parts:
            for name, info in part.topics.items():
                first = self._owner.setdefault(name, part)
                if first is part:
                    continue
                if first.topics[name].msgtype != info.msgtype or first.is_ros1(name) != part.is_ros1(name):
                    raise BagError(
                        f"topic {name} is {first.topics[name].msgtype} in {first.path.name} "
                        f"but {info.msgtype} in {part.path.name}",
                        path=part.path,
                        field=name,
                        hint="merge only parts of one recording",
                    )

    def close(self) -> None:
        self._stack.close()

    @property
    def fallback_used(self) -> bool:
        return any(p.fallback_used for p in self.parts)

    @fallback_used.setter
    def fallback_used(self, value: bool) -> None:
        pass

    @property
    def topics(self) -> dict[str, TopicInfo]:
        out: dict[str, TopicInfo] = {}
        for name, owner in self._owner.items():
            counts = [p.topics[name].count for p in self.parts if name in p.topics]
            count = -1 if min(counts) < 0 else sum(counts)
            out[name] = TopicInfo(name, owner.topics[name].msgtype, count)
        return out

    def _iter(self, topics: Collection[str]) -> Iterator[tuple[str, int, bytes]]:
        streams = [part.messages([t for t in topics if t in part.topics]) for part in self.parts]
        yield from heapq.merge(*streams, key=lambda m: m[1])

    def deserialize(self, topic: str, raw: bytes) -> Any:
        return self._owner[topic].deserialize(topic, raw)

    def is_ros1(self, topic: str) -> bool:
        return self._owner[topic].is_ros1(topic)


# ----------------------------------------------------------------------------------------- dispatch


def _mcap_profile(path: Path) -> str:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        head = f.read(8)
        if head != MCAP_MAGIC:
            raise BagError("is not an MCAP file (bad magic)", path=path, hint="the file is corrupt or not MCAP")
        f.seek(0)
        return make_reader(f).get_header().profile


def open_container(path: str | Path) -> Container:
    """The right container for ``path`` (not yet opened: use it as a context manager)."""
    path = Path(path)
    if not path.exists():
        raise BagError("no such file or folder", path=path, hint="pass .bag/.db3/.mcap files or rosbag2 folders")
    if path.is_dir():
        if (path / "metadata.yaml").is_file():
            return Rosbag2FolderContainer(path)
        raise BagError(
            "folder has no metadata.yaml (not a rosbag2 folder)",
            path=path,
            hint="pass the .db3 or .mcap files inside it directly",
        )
    suffix = path.suffix.lower()
    if suffix == ".bag":
        return Ros1BagContainer(path)
    if suffix == ".db3":
        return RosbagsContainer(path, "db3")
    if suffix == ".mcap":
        try:
            profile = _mcap_profile(path)
        except BagError:
            raise
        except Exception as err:  # noqa: BLE001
            raise _unreadable(path, err) from err
        if profile == "ros2":
            return RosbagsContainer(path, "mcap-ros2")
        return McapContainer(path, profile)
    raise BagError(f"unknown container type {suffix or '(no suffix)'!r}", path=path, hint="expected .bag, .db3, .mcap")


def open_recording(paths: list[Path]) -> Container:
    """One container, or several merged into one recording."""
    if len(paths) == 1:
        return open_container(paths[0])
    return MergedContainer([open_container(p) for p in paths])
