"""Open any supported robot log behind one small interface.

ROS1 bags and ROS2 bags (folders or bare ``.db3`` / ``.mcap`` storage files) are read with rosbags'
format readers (``rosbags.rosbag1.Reader``, ``rosbags.rosbag2.Reader``); MCAP files of another profile
(``ros1``) are read with the ``mcap`` library. Both are deserialised with a ``rosbags`` typestore built
from the log's own definitions. No format is parsed here: this module chooses the library, matches what
a log declares with what it stores, and wraps library errors with the file name.

rosbags' ``AnyReader`` is not used: it keeps a stored rosbag2 message only when its connection's QoS
and digest equal metadata.yaml's (rosbag2's own test bags differ there and read as empty), and one
definition it cannot parse makes the whole log unreadable. Here a rosbag2 folder's storage files are
read through their storage plugin's own connections, matched to metadata.yaml's topics by topic and
type (a differing serialization format is an error), and a topic whose definition cannot be used is
listed with its ``problem`` (its messages are still counted) while every other topic decodes.
"""

from __future__ import annotations

import functools
import heapq
import os
from collections.abc import Callable, Iterable, Iterator, Mapping
from contextlib import ExitStack
from dataclasses import dataclass
from operator import itemgetter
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
    kinds |= {BAG_SUFFIXES.get(Path(p.stem).suffix) for p in folder.iterdir() if p.suffix == ".zstd"}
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
    """What a log says about one topic, without reading its messages.

    ``count`` is what the log declares (metadata.yaml, the ROS1 chunk index, MCAP statistics);
    ``problem`` says why its messages cannot be decoded (None when they can): such a topic is still
    listed and counted, but not deserialised.
    """

    name: str
    msgtype: str
    count: int
    problem: str | None = None


class MessageLog(Protocol):
    """A message log open for reading: topics up front, then messages in log-time order."""

    path: Path
    storage: str
    topics: dict[str, Topic]

    def raw_messages(self, topics: Iterable[str]) -> Iterator[tuple[str, int, bytes]]:
        """Yield ``(topic, log_time_ns, serialised bytes)``; :meth:`deserialize` decodes one later."""
        ...

    def deserialize(self, topic: str, raw: bytes) -> Any: ...

    def header_decoder(self, topic: str) -> Callable[[bytes], int] | None:
        """A function reading only the leading ``std_msgs/Header`` stamp (ns) of a raw message, or None
        when the topic's type does not start with a header. Ingest uses it to align on header stamps
        while deserialising in full only the messages a sample uses."""
        ...


def checked_counts(
    path: Path, topics: Mapping[str, Topic], read: Mapping[str, int], names: Iterable[str], keep_going: bool, then: str
) -> list[str]:
    """Compare the messages read of each topic of ``names`` with what the log declares: a difference is a
    :class:`LogError` (``then`` says what ``--keep-going`` would do), or with ``keep_going`` one warning
    line each, returned."""
    differences = [
        f"{name}: {read.get(name, 0)} messages read, {topics[name].count} declared"
        for name in sorted(names)
        if read.get(name, 0) != topics[name].count
    ]
    said = "messages read differ from what the log declares"
    if differences and not keep_going:
        raise LogError(path, f"{said}: " + "; ".join(differences) + f" (--keep-going {then})")
    return [f"{path}: {said}: {d}" for d in differences]


def normalize_msgtype(msgtype: str) -> str:
    """``sensor_msgs/Image`` (ROS1 and early ROS 2 style) -> ``sensor_msgs/msg/Image``; names with a
    namespace (``pkg/msg/T``, ``pkg/srv/T``) are left as they are."""
    return msgtype.replace("/", "/msg/", 1) if msgtype.count("/") == 1 else msgtype


def _header_decoder(typestore: Any, msgtype: str, ros1: bool) -> Callable[[bytes], int] | None:
    fields = typestore.fielddefs.get(msgtype)
    if not fields or not fields[1] or fields[1][0][0] != "header":
        return None
    if normalize_msgtype(fields[1][0][1][1]) != "std_msgs/msg/Header":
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


# ---------------------------------------------------------------- typestores

EMPTY_MD5 = "d41d8cd98f00b204e9800998ecf8427e"
"""The ROS1 md5sum of an empty message definition (a type without fields, such as std_msgs/Empty)."""

_TYPESTORES: dict[str, Any] = {}
"""Typestores by their type definitions: registering types generates code (~15 ms per log) and
rosbags generates (de)serialisers per typestore; logs with the same definitions share one typestore
in this process."""

_CHECKED: dict[tuple[int, str, str], str | None] = {}
"""(typestore id, type, digest) -> the problem found when checking the digest, or None."""


def _default_typestore(ros1: bool) -> Any:
    from rosbags.typesys import Stores, get_typestore

    key = "default-ros1" if ros1 else "default-ros2"
    if key not in _TYPESTORES:
        _TYPESTORES[key] = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    return _TYPESTORES[key]


def _typestore_for(typs: dict[str, Any]) -> Any:
    from rosbags.typesys import Stores, get_typestore

    key = repr(sorted(typs.items()))
    store = _TYPESTORES.get(key)
    if store is None:
        store = get_typestore(Stores.EMPTY)
        store.register(typs)
        _TYPESTORES[key] = store
    return store


@functools.lru_cache(maxsize=1024)
def parse_definition(fmt: str, text: str, msgtype: str) -> dict[str, Any]:
    """The types of one message definition (``msg`` text or ``idl``), by rosbags' parsers (cached:
    logs of one recorder repeat the same definitions; the result is only read)."""
    from rosbags.typesys import get_types_from_idl, get_types_from_msg

    if fmt == "msg":
        return dict(get_types_from_msg(text, msgtype))
    sep = "=" * 80 + "\n"
    if not text.startswith(f"{sep}IDL: "):
        return dict(get_types_from_idl(text))
    typs: dict[str, Any] = {}
    for block in text.split(sep)[1:]:
        typs.update(get_types_from_idl(block.split("\n", 1)[1]))
    return typs


def _undefined(fielddefs: Mapping[str, Any], msgtype: str) -> str | None:
    """The first type ``msgtype`` needs that ``fielddefs`` lacks (itself included), or None."""
    from rosbags.interfaces import Nodetype

    seen: set[str] = set()
    todo = [msgtype]
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        entry = fielddefs.get(name)
        if entry is None:
            return name
        for _field, desc in entry[1]:
            while desc[0] in (Nodetype.ARRAY, Nodetype.SEQUENCE):  # (element, length)
                desc = desc[1][0]
            if desc[0] == Nodetype.NAME:
                todo.append(desc[1])
    return None


@dataclass(frozen=True)
class Definition:
    """One topic's type as a log defines it (``fmt`` "msg", "idl" or "" for none)."""

    topic: str
    msgtype: str
    fmt: str
    text: str
    digest: str = ""


def build_typestore(definitions: Iterable[Definition], ros1: bool) -> tuple[Any, dict[str, str], dict[str, str]]:
    """A typestore for a log's definitions, each topic's type name in it, and the topics whose type
    cannot be used, with why (an empty or unparsable definition, a missing sub-type, a digest that does
    not match). A topic without a definition uses the ROS distribution's default types."""
    problems: dict[str, str] = {}
    typs: dict[str, Any] = {}
    defs = [d if d.text.strip() or ros1 else Definition(d.topic, d.msgtype, "", "") for d in definitions]
    needs_default = False
    for d in defs:
        if not d.fmt:
            needs_default = True
            continue
        if not d.text.strip():
            if not ros1:  # an empty schema in a ROS 2 log: the distribution's own definition applies
                needs_default = True
            elif d.digest == EMPTY_MD5:  # a ROS1 type without fields (std_msgs/Empty)
                typs.setdefault(normalize_msgtype(d.msgtype), ([], []))
            else:
                problems[d.topic] = f"{d.msgtype} has an empty message definition"
            continue
        try:
            typs.update(parse_definition(d.fmt, d.text, d.msgtype))
        except Exception as err:
            problems[d.topic] = f"message definition of {d.msgtype} cannot be parsed: {describe(err)}"
    if not typs:
        store = _default_typestore(ros1)
    elif needs_default:
        store = _typestore_for({**_default_typestore(ros1).fielddefs, **typs})
    else:
        try:
            store = _typestore_for(typs)
        except Exception as err:
            raise ValueError(f"message definitions cannot be registered: {describe(err)}") from err
    names: dict[str, str] = {}
    for d in defs:
        if d.topic in problems:
            continue
        name = normalize_msgtype(d.msgtype)
        if name not in store.fielddefs and d.msgtype in store.fielddefs:
            name = d.msgtype
        names[d.topic] = name
        missing = _undefined(store.fielddefs, name)
        if missing is not None:
            problems[d.topic] = f"type {missing} is not defined" + (f" (needed by {name})" if missing != name else "")
        elif d.digest and d.fmt:
            problem = _digest_problem(store, name, d.digest, ros1)
            if problem:
                problems[d.topic] = problem
    return store, names, problems


def _digest_problem(store: Any, msgtype: str, digest: str, ros1: bool) -> str | None:
    key = (id(store), msgtype, digest)
    if key not in _CHECKED:
        try:
            have = store.generate_msgdef(msgtype)[1] if ros1 else store.hash_rihs01(msgtype)
            _CHECKED[key] = None if have == digest else f"{msgtype} definition does not match its digest {digest}"
        except Exception as err:
            _CHECKED[key] = f"{msgtype} digest cannot be checked: {describe(err)}"
    return _CHECKED[key]


def _zstd_decompress() -> Callable[[bytes], bytes]:
    """zstd as rosbags itself imports it (the standard library's from Python 3.14)."""
    import importlib
    import sys

    module = importlib.import_module("compression.zstd" if sys.version_info >= (3, 14) else "backports.zstd")
    decompress: Callable[[bytes], bytes] = module.decompress
    return decompress


# ---------------------------------------------------------------- readers


class _TypedLog:
    """What both readers share: a topic's type name in the log's typestore, refused for a topic whose
    type cannot be used."""

    path: Path
    topics: dict[str, Topic]
    _typenames: dict[str, str]

    def _typename(self, topic: str) -> str:
        info = self.topics[topic]
        if info.problem:
            raise LogError(self.path, f"{topic}: cannot decode: {info.problem}")
        return self._typenames[topic]


class RosbagsLog(_TypedLog):
    """ROS1 bags and ROS2 bags through rosbags' ``rosbag1.Reader`` / ``rosbag2.Reader``.

    A rosbag2 folder is read storage file by storage file through the storage plugin's connections,
    each matched to metadata.yaml's topic by topic and type, whatever QoS or digest either records.
    """

    def __init__(self, path: Path, storage: str, stack: ExitStack) -> None:
        from rosbags.interfaces import MessageDefinitionFormat
        from rosbags.rosbag1 import Reader as Reader1
        from rosbags.rosbag2 import Reader as Reader2
        from rosbags.rosbag2.reader import DirectoryReader

        self.path = path
        self.storage = storage
        self._ros1 = storage == ROS1
        reader: Any = Reader1(path) if self._ros1 else Reader2(path)
        stack.enter_context(reader)
        self._reader = reader
        declared: dict[str, int] = {}
        msgtypes: dict[str, str] = {}
        fmts = {MessageDefinitionFormat.MSG: "msg", MessageDefinitionFormat.IDL: "idl"}
        definitions: dict[str, Definition] = {}
        if self._ros1:
            for name, info in reader.topics.items():  # counts from the chunk index
                declared[name] = info.msgcount
            for con in reader.connections:
                msgtypes.setdefault(con.topic, con.msgtype)
                definitions.setdefault(
                    con.topic, Definition(con.topic, con.msgtype, "msg", con.msgdef.data, con.digest)
                )
        else:
            # What metadata.yaml (or, for a bare storage file, the file itself) declares.
            for con in reader.connections:
                declared[con.topic] = declared.get(con.topic, 0) + con.msgcount
                msgtypes.setdefault(con.topic, con.msgtype)
            directory = reader.storage if isinstance(reader.storage, DirectoryReader) else None
            storages = directory.storages if directory is not None else [reader.storage]
            compression = directory.metadata.compression_mode if directory is not None else None
            self._decompress = _zstd_decompress() if compression == "message" else None
            self._sources: list[tuple[Any, dict[int, str]]] = []
            conflicts: dict[str, str] = {}
            for st in storages:
                ids: dict[int, str] = {}
                for con in st.connections:
                    conflict = self._match(con, msgtypes, declared)
                    if conflict:
                        conflicts.setdefault(con.topic, conflict)
                    ids[con.id] = con.topic
                    fmt = fmts.get(con.msgdef.format, "")
                    if con.topic not in definitions or (fmt and not definitions[con.topic].fmt):
                        definitions[con.topic] = Definition(con.topic, con.msgtype, fmt, con.msgdef.data, con.digest)
                self._sources.append((st, ids))
            for name, msgtype in msgtypes.items():
                definitions.setdefault(name, Definition(name, msgtype, "", ""))
        self._typestore, self._typenames, problems = build_typestore(definitions.values(), self._ros1)
        if not self._ros1:
            problems.update(conflicts)
        self.topics: dict[str, Topic] = {
            name: Topic(name, normalize_msgtype(msgtypes[name]), declared.get(name, 0), problems.get(name))
            for name in msgtypes
        }

    def _match(self, con: Any, msgtypes: dict[str, str], declared: dict[str, int]) -> str | None:
        """Check a stored rosbag2 connection against the topic metadata.yaml declares for it: a
        serialization format other than cdr is an error; a type that differs, the topic's problem."""
        fmt = getattr(con.ext, "serialization_format", "cdr")
        if fmt != "cdr":
            raise LogError(self.path, f"{con.topic}: serialization format {fmt!r} is not supported (only cdr)")
        have = msgtypes.get(con.topic)
        if have is None:  # stored but not in metadata.yaml: read it, declared 0 (the counts then differ)
            msgtypes[con.topic] = con.msgtype
            declared.setdefault(con.topic, 0)
        elif normalize_msgtype(have) != normalize_msgtype(con.msgtype):
            return f"stored as {con.msgtype}, but metadata.yaml says {have}"
        return None

    def _messages(self, wanted: set[str]) -> Iterator[tuple[str, int, bytes]]:
        if self._ros1:
            cons = [c for c in self._reader.connections if c.topic in wanted]
            if cons:
                for con, log_ns, raw in self._reader.messages(connections=cons):
                    yield con.topic, log_ns, raw
            return
        streams = []
        for st, ids in self._sources:
            cons = [c for c in st.connections if ids[c.id] in wanted]
            if cons:
                streams.append(self._storage_messages(st, cons, ids))
        if len(streams) == 1:
            yield from streams[0]
        elif streams:  # split bags: files in time order, merged in case they overlap
            yield from heapq.merge(*streams, key=itemgetter(1))

    def _storage_messages(self, st: Any, cons: list[Any], ids: dict[int, str]) -> Iterator[tuple[str, int, bytes]]:
        decompress = self._decompress
        if decompress is None:
            for con, log_ns, raw in st.messages(cons):
                yield ids[con.id], log_ns, raw
        else:
            for con, log_ns, raw in st.messages(cons):
                yield ids[con.id], log_ns, decompress(raw)

    def raw_messages(self, topics: Iterable[str]) -> Iterator[tuple[str, int, bytes]]:
        return self._messages(set(topics))

    def deserialize(self, topic: str, raw: bytes) -> Any:
        msgtype = self._typename(topic)
        if self._ros1:
            return self._typestore.deserialize_ros1(raw, msgtype)
        return self._typestore.deserialize_cdr(raw, msgtype)

    def header_decoder(self, topic: str) -> Callable[[bytes], int] | None:
        return _header_decoder(self._typestore, self._typename(topic), self._ros1)


class McapLog(_TypedLog):
    """MCAP files of a non-ROS2 profile, via ``mcap`` and a typestore built from the file's schemas."""

    def __init__(self, path: Path, stack: ExitStack) -> None:
        from mcap.reader import make_reader

        self.path = path
        self.storage = MCAP_ROS1
        stream: BinaryIO = stack.enter_context(path.open("rb"))
        self._reader = make_reader(stream)
        summary = self._reader.get_summary()
        if summary is None or summary.statistics is None:
            raise LogError(path, "MCAP file has no summary section (unfinished recording?)")
        self._encodings: dict[str, str] = {}
        counts = summary.statistics.channel_message_counts
        ros1 = False
        definitions: list[Definition] = []
        unusable: dict[str, str] = {}
        declared: dict[str, int] = {}
        msgtypes: dict[str, str] = {}
        for channel in summary.channels.values():
            schema = summary.schemas.get(channel.schema_id)
            name = schema.name if schema else "?"
            topic = channel.topic
            declared[topic] = declared.get(topic, 0) + counts.get(channel.id, 0)
            if topic in msgtypes:
                continue
            msgtypes[topic] = name
            self._encodings[topic] = channel.message_encoding
            ros1 = ros1 or channel.message_encoding == "ros1"
            fmt = {"ros1msg": "msg", "ros2msg": "msg", "ros2idl": "idl"}.get(schema.encoding if schema else "")
            if channel.message_encoding not in ("ros1", "cdr"):
                unusable[topic] = f"message encoding {channel.message_encoding!r} is not supported (ros1, cdr)"
            elif schema is None or fmt is None:
                unusable[topic] = f"schema encoding {schema.encoding if schema else 'none'!r} is not supported"
            else:
                definitions.append(Definition(topic, name, fmt, schema.data.decode(errors="replace")))
        self._ros1 = ros1
        self._typestore, self._typenames, problems = build_typestore(definitions, ros1)
        problems.update(unusable)
        self.topics: dict[str, Topic] = {
            topic: Topic(topic, normalize_msgtype(msgtypes[topic]), declared[topic], problems.get(topic))
            for topic in msgtypes
        }

    def raw_messages(self, topics: Iterable[str]) -> Iterator[tuple[str, int, bytes]]:
        for _schema, channel, message in self._reader.iter_messages(topics=list(topics), log_time_order=True):
            yield channel.topic, message.log_time, message.data

    def deserialize(self, topic: str, raw: bytes) -> Any:
        msgtype = self._typename(topic)
        if self._encodings[topic] == "ros1":
            return self._typestore.deserialize_ros1(raw, msgtype)
        return self._typestore.deserialize_cdr(raw, msgtype)

    def header_decoder(self, topic: str) -> Callable[[bytes], int] | None:
        return _header_decoder(self._typestore, self._typename(topic), self._encodings[topic] == "ros1")


def open_message_log(log: LogFile, stack: ExitStack) -> MessageLog:
    """Open a bag-like log; the ``stack`` closes it. Library errors become :class:`LogError`."""
    if log.path.is_file() and log.path.stat().st_size == 0:
        raise LogError(log.path, "empty file")
    try:
        return RosbagsLog(log.path, log.storage, stack)
    except LogError:
        raise
    except Exception as err:
        if log.storage == ROS2_MCAP and "Profile is not ros2" in str(err):
            try:
                return McapLog(log.path, stack)
            except LogError:
                raise
            except Exception as inner:
                raise LogError(log.path, f"cannot read MCAP file: {describe(inner)}") from inner
        raise LogError(log.path, f"cannot read {log.storage} log: {describe(err)}") from err


def describe(err: BaseException) -> str:
    """One line for a library exception: its message, else its type name."""
    text = " ".join(str(err).split())
    return text or type(err).__name__
