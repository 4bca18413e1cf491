"""Open any supported robot log behind one small interface.

ROS1 bags and ROS2 bags (folders or bare ``.db3`` / ``.mcap`` storage files) go through
``rosbags.highlevel.AnyReader``; MCAP files of another profile (``ros1``) are read with the ``mcap``
library and deserialised with a ``rosbags`` typestore built from the file's own schemas. No format is
parsed here: this module only chooses the library and wraps its errors with the file name.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO, Protocol

from forgevla_cli.errors import LogError, UsageError
from forgevla_cli.fsutil import resolved

ROS1 = "ros1"
ROS2_SQLITE3 = "ros2-sqlite3"
ROS2_MCAP = "ros2-mcap"
MCAP_ROS1 = "mcap-ros1"
HDF5 = "hdf5-robomimic"

BAG_SUFFIXES = {".bag": ROS1, ".db3": ROS2_SQLITE3, ".mcap": ROS2_MCAP}
HDF5_SUFFIXES = {".hdf5", ".h5"}


@dataclass(frozen=True)
class LogFile:
    """One unit of input: a log file, or a ROS2 bag folder holding ``metadata.yaml``."""

    path: Path
    storage: str

    @property
    def files(self) -> list[Path]:
        """The files whose bytes make up this log (for checksums)."""
        if self.path.is_dir():
            return sorted(p for p in self.path.iterdir() if p.is_file())
        return [self.path]


def _ros2_folder_storage(folder: Path) -> str:
    kinds = {BAG_SUFFIXES.get(p.suffix) for p in folder.iterdir() if p.is_file()}
    return ROS2_MCAP if ROS2_MCAP in kinds else ROS2_SQLITE3


def classify(path: Path) -> str | None:
    """The storage kind of ``path`` from its name, or None when it is not a log."""
    if path.is_dir():
        return _ros2_folder_storage(path) if (path / "metadata.yaml").is_file() else None
    if path.suffix in HDF5_SUFFIXES:
        return HDF5
    return BAG_SUFFIXES.get(path.suffix)


def discover(paths: Iterable[Path]) -> list[LogFile]:
    """Every log under ``paths`` (files or folders, recursively), sorted, each once.

    A folder with ``metadata.yaml`` is one ROS2 bag: its storage files are not listed separately.
    A path given by name that does not exist, or a file of unknown kind given by name, is an error.
    """
    found: dict[Path, LogFile] = {}

    def add(path: Path, storage: str) -> None:
        found.setdefault(resolved(path), LogFile(path, storage))

    for path in paths:
        if not path.exists():
            raise UsageError(f"{path}: no such file or folder")
        storage = classify(path)
        if storage is not None:
            add(path, storage)
        elif path.is_file():
            raise UsageError(f"{path}: not a supported log (.bag, .db3, .mcap, ROS2 bag folder, .hdf5/.h5)")
        else:
            for root, dirs, names in os.walk(path):
                folder = Path(root)
                if "metadata.yaml" in names:
                    add(folder, _ros2_folder_storage(folder))
                    dirs.clear()
                    continue
                dirs.sort()
                for name in sorted(names):
                    kind = classify(folder / name)
                    if kind is not None:
                        add(folder / name, kind)
    return sorted(found.values(), key=lambda log: str(log.path))


@dataclass(frozen=True)
class Topic:
    """What a log says about one topic, without reading its messages."""

    name: str
    msgtype: str
    count: int


class MessageLog(Protocol):
    """A message log open for reading: topics up front, then messages in log-time order."""

    path: Path
    storage: str
    topics: dict[str, Topic]
    start_ns: int
    end_ns: int

    def log_times(self) -> Iterator[tuple[str, int]]:
        """Yield ``(topic, log_time_ns)`` for every message, without deserialising it."""
        ...

    def raw_messages(self, topics: Iterable[str]) -> Iterator[tuple[str, int, bytes]]:
        """Yield ``(topic, log_time_ns, serialised bytes)``; :meth:`deserialize` decodes one later."""
        ...

    def deserialize(self, topic: str, raw: bytes) -> Any: ...

    def header_decoder(self, topic: str) -> Callable[[bytes], int] | None:
        """A function reading only the leading ``std_msgs/Header`` stamp (ns) of a raw message, or None
        when the topic's type does not start with a header. Ingest uses it to align on header stamps
        while deserialising in full only the messages a sample uses."""
        ...


def _header_decoder(typestore: Any, msgtype: str, ros1: bool) -> Callable[[bytes], int] | None:
    fields = typestore.fielddefs.get(msgtype)
    if not fields or not fields[1] or fields[1][0][0] != "header":
        return None
    if fields[1][0][1][1] != "std_msgs/msg/Header":
        return None
    # Only the stamp is read, with rosbags' own deserialiser for builtin_interfaces/Time: it opens
    # the CDR payload; in ROS1 it follows the header's uint32 seq.
    msgdef = typestore.get_msgdef("builtin_interfaces/msg/Time")
    cls = msgdef.cls
    ros1_deserialize = msgdef.deserialize_ros1
    le, be = msgdef.deserialize_cdr_le, msgdef.deserialize_cdr_be

    def ros1_stamp(raw: bytes) -> int:
        stamp, _ = ros1_deserialize(raw, 4, cls, typestore)
        return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)

    def cdr_stamp(raw: bytes) -> int:
        stamp, _ = (le if raw[1] else be)(memoryview(raw)[4:], 0, cls, typestore)
        return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)

    return ros1_stamp if ros1 else cdr_stamp


_TYPESTORES: dict[str, Any] = {}
"""Typestores by their type definitions: rosbags generates (de)serialisers per typestore, which costs
~15 ms per log; logs with the same definitions share one typestore in this process."""


def _shared_typestore(typestore: Any) -> Any:
    key = repr(sorted(typestore.fielddefs.items()))
    return _TYPESTORES.setdefault(key, typestore)


class RosbagsLog:
    """ROS1 and ROS2 logs through ``rosbags.highlevel.AnyReader``."""

    def __init__(self, path: Path, storage: str, stack: ExitStack) -> None:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        self.path = path
        self.storage = storage
        self._reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        stack.enter_context(self._reader)
        self.topics: dict[str, Topic] = {}
        for con in self._reader.connections:
            old = self.topics.get(con.topic)
            count = con.msgcount + (old.count if old else 0)
            self.topics[con.topic] = Topic(con.topic, con.msgtype, count)
        self.start_ns = self._reader.start_time if self._reader.message_count else 0
        self.end_ns = self._reader.end_time if self._reader.message_count else 0
        self._typestore = _shared_typestore(self._reader.typestore)
        self._ros1 = not self._reader.is2

    def log_times(self) -> Iterator[tuple[str, int]]:
        for con, log_ns, _raw in self._reader.messages():
            yield con.topic, log_ns

    def raw_messages(self, topics: Iterable[str]) -> Iterator[tuple[str, int, bytes]]:
        wanted = set(topics)
        cons = [c for c in self._reader.connections if c.topic in wanted]
        # One log, one sub-reader: iterate it directly (AnyReader's merge across logs costs ~10%).
        (sub,) = self._reader.readers
        for con, log_ns, raw in sub.messages(connections=cons):
            yield con.topic, log_ns, raw

    def deserialize(self, topic: str, raw: bytes) -> Any:
        msgtype = self.topics[topic].msgtype
        if self._ros1:
            return self._typestore.deserialize_ros1(raw, msgtype)
        return self._typestore.deserialize_cdr(raw, msgtype)

    def header_decoder(self, topic: str) -> Callable[[bytes], int] | None:
        return _header_decoder(self._typestore, self.topics[topic].msgtype, self._ros1)


class McapLog:
    """MCAP files of a non-ROS2 profile, via ``mcap`` and a typestore built from the file's schemas."""

    def __init__(self, path: Path, stack: ExitStack) -> None:
        from mcap.reader import make_reader
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        self.path = path
        self.storage = MCAP_ROS1
        stream: BinaryIO = stack.enter_context(path.open("rb"))
        self._reader = make_reader(stream)
        summary = self._reader.get_summary()
        if summary is None or summary.statistics is None:
            raise LogError(path, "MCAP file has no summary section (unfinished recording?)")
        self._typestore = get_typestore(Stores.ROS1_NOETIC)
        self._msgtypes: dict[int, str] = {}
        self._encodings: dict[int, str] = {}
        self._channel_ids: dict[str, int] = {}
        counts = summary.statistics.channel_message_counts
        self.topics: dict[str, Topic] = {}
        for channel in summary.channels.values():
            schema = summary.schemas.get(channel.schema_id)
            name = schema.name if schema else "?"
            msgtype = name if "/msg/" in name else name.replace("/", "/msg/", 1)
            if schema and schema.encoding in ("ros1msg", "ros2msg"):
                types = get_types_from_msg(schema.data.decode(), msgtype)
                self._typestore.register(types)
            self._msgtypes[channel.id] = msgtype
            self._encodings[channel.id] = channel.message_encoding
            self._channel_ids[channel.topic] = channel.id
            self.topics[channel.topic] = Topic(channel.topic, msgtype, counts.get(channel.id, 0))
        self.start_ns = summary.statistics.message_start_time
        self.end_ns = summary.statistics.message_end_time

    def log_times(self) -> Iterator[tuple[str, int]]:
        for _schema, channel, message in self._reader.iter_messages(log_time_order=True):
            yield channel.topic, message.log_time

    def raw_messages(self, topics: Iterable[str]) -> Iterator[tuple[str, int, bytes]]:
        for _schema, channel, message in self._reader.iter_messages(topics=list(topics), log_time_order=True):
            yield channel.topic, message.log_time, message.data

    def deserialize(self, topic: str, raw: bytes) -> Any:
        cid = self._channel_ids[topic]
        if self._encodings[cid] == "ros1":
            return self._typestore.deserialize_ros1(raw, self._msgtypes[cid])
        if self._encodings[cid] == "cdr":
            return self._typestore.deserialize_cdr(raw, self._msgtypes[cid])
        raise LogError(self.path, f"{topic}: unsupported message encoding {self._encodings[cid]!r}")

    def header_decoder(self, topic: str) -> Callable[[bytes], int] | None:
        cid = self._channel_ids[topic]
        if self._encodings[cid] not in ("ros1", "cdr"):
            return None
        return _header_decoder(self._typestore, self._msgtypes[cid], self._encodings[cid] == "ros1")


def open_message_log(log: LogFile, stack: ExitStack) -> MessageLog:
    """Open a bag-like log; the ``stack`` closes it. Library errors become :class:`LogError`."""
    from rosbags.highlevel import AnyReaderError

    if log.path.is_file() and log.path.stat().st_size == 0:
        raise LogError(log.path, "empty file")
    try:
        return RosbagsLog(log.path, log.storage, stack)
    except AnyReaderError as err:
        if log.storage == ROS2_MCAP and "Profile is not ros2" in str(err):
            try:
                return McapLog(log.path, stack)
            except LogError:
                raise
            except Exception as inner:
                raise LogError(log.path, f"cannot read MCAP file: {describe(inner)}") from inner
        raise LogError(log.path, f"cannot read {log.storage} log: {describe(err)}") from err
    except LogError:
        raise
    except Exception as err:
        raise LogError(log.path, f"cannot read {log.storage} log: {describe(err)}") from err


def describe(err: BaseException) -> str:
    """One line for a library exception: its message, else its type name."""
    text = " ".join(str(err).split())
    return text or type(err).__name__
