"""Write ``expected.json``: each corpus log's per-topic message counts and first/last log times, as
readers independent of forgevla's (and of rosbags) see them.

- ROS1 ``.bag``: a scan of every record in the file, decompressing each chunk (none/bz2/lz4) and
  counting its message-data records; the bag's index is not used.
- rosbag2 sqlite3 (``.db3``, ``.db3.zstd``): ``sqlite3`` on the ``messages`` table (a zstd file is
  decompressed first).
- MCAP (``.mcap``): the ``mcap`` library's ``iter_messages`` over every message.

A rosbag2 folder is every storage file it lists in metadata.yaml. ``REFUSED`` names the logs that
cannot be read at all, and why; the test expects a one-line error for them. Run from anywhere:

    python tests/logs/corpus/make_expected.py
"""

from __future__ import annotations

import bz2
import json
import sqlite3
import struct
import sys
import tempfile
from collections import Counter
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent

REFUSED = {
    "rosbag.js/empty-file.bag": "empty file",
    "rosbag2/mcap/wrong_rmw_test": "Serialization format {'wrong_format'} is not supported",
    "rosbag2/sqlite3/wrong_rmw_test": "Serialization format {'wrong_format'} is not supported",
}
"""Logs that must be refused in one line: the expected words of the error."""


class Tally:
    """Per-topic counts and the first and last log time seen."""

    def __init__(self) -> None:
        self.counts: Counter[str] = Counter()
        self.start: int | None = None
        self.end: int | None = None

    def add(self, topic: str, log_ns: int, n: int = 1) -> None:
        self.counts[topic] += n
        self.start = log_ns if self.start is None else min(self.start, log_ns)
        self.end = log_ns if self.end is None else max(self.end, log_ns)

    def span(self, topic: str, n: int, first: int | None, last: int | None) -> None:
        self.counts[topic] += n
        if n and first is not None and last is not None:
            self.start = first if self.start is None else min(self.start, first)
            self.end = last if self.end is None else max(self.end, last)


def _fields(header: bytes) -> dict[str, bytes]:
    out: dict[str, bytes] = {}
    pos = 0
    while pos < len(header):
        (size,) = struct.unpack_from("<I", header, pos)
        name, _, value = header[pos + 4 : pos + 4 + size].partition(b"=")
        out[name.decode()] = value
        pos += 4 + size
    return out


def _records(data: bytes, pos: int = 0) -> Any:
    while pos + 4 <= len(data):
        (hlen,) = struct.unpack_from("<I", data, pos)
        header = _fields(data[pos + 4 : pos + 4 + hlen])
        pos += 4 + hlen
        (dlen,) = struct.unpack_from("<I", data, pos)
        yield header, data[pos + 4 : pos + 4 + dlen]
        pos += 4 + dlen


def ros1(path: Path, tally: Tally) -> None:
    """Every message-data record of every chunk, by its connection's topic."""
    import lz4.frame

    raw = path.read_bytes()
    magic = b"#ROSBAG V2.0\n"
    assert raw.startswith(magic), path
    topics: dict[int, str] = {}
    for header, data in _records(raw, len(magic)):
        op = header["op"][0]
        if op == 0x07:
            topics[struct.unpack("<I", header["conn"])[0]] = header["topic"].decode()
        if op != 0x05:
            continue
        kind = header["compression"].decode()
        chunk = {"none": lambda b: b, "bz2": bz2.decompress, "lz4": lz4.frame.decompress}[kind](data)
        for inner, _ in _records(chunk):
            if inner["op"][0] == 0x07:
                topics[struct.unpack("<I", inner["conn"])[0]] = inner["topic"].decode()
            elif inner["op"][0] == 0x02:
                sec, nsec = struct.unpack("<II", inner["time"])
                tally.add(topics[struct.unpack("<I", inner["conn"])[0]], sec * 1_000_000_000 + nsec)
    for topic in topics.values():
        tally.counts.setdefault(topic, 0)


def db3(path: Path, tally: Tally) -> None:
    """``SELECT`` per topic on the messages table (a ``.zstd`` file decompressed to a temp file)."""
    with tempfile.TemporaryDirectory() as tmp:
        if path.suffix == ".zstd":
            from backports import zstd

            plain = Path(tmp, path.stem)
            plain.write_bytes(zstd.decompress(path.read_bytes()))
            path = plain
        con = sqlite3.connect(f"file:{path}?mode=ro&immutable=1", uri=True)  # no -wal/-shm files made
        try:
            rows = con.execute(
                "SELECT topics.name, COUNT(messages.id), MIN(messages.timestamp), MAX(messages.timestamp) "
                "FROM topics LEFT JOIN messages ON messages.topic_id = topics.id GROUP BY topics.id"
            ).fetchall()
        finally:
            con.close()
    for name, n, first, last in rows:
        tally.span(name, n, first, last)


def mcap(path: Path, tally: Tally) -> None:
    """Every message of the file through the ``mcap`` library."""
    from mcap.reader import make_reader

    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is not None:
            for channel in summary.channels.values():
                tally.counts.setdefault(channel.topic, 0)
        for _schema, channel, message in reader.iter_messages():
            tally.add(channel.topic, message.log_time)


def storage_files(folder: Path) -> list[Path]:
    """The storage files a rosbag2 folder's metadata.yaml lists."""
    import yaml

    meta = yaml.safe_load((folder / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    return [folder / Path(p).name for p in meta["relative_file_paths"]]


def logs() -> list[Path]:
    """Every log of the corpus: bag files, bare storage files, rosbag2 folders."""
    found: list[Path] = []
    for path in sorted(HERE.rglob("*")):
        folder = path.is_dir() and (path / "metadata.yaml").is_file()
        single = path.suffix in (".bag", ".db3", ".mcap") and not (path.parent / "metadata.yaml").is_file()
        if folder or single:
            found.append(path)
    return found


def expected(path: Path) -> dict[str, Any]:
    key = path.relative_to(HERE).as_posix()
    if key in REFUSED:
        return {"refused": REFUSED[key]}
    tally = Tally()
    for file in storage_files(path) if path.is_dir() else [path]:
        reader = {".bag": ros1, ".db3": db3, ".zstd": db3, ".mcap": mcap}[file.suffix]
        reader(file, tally)
    return {
        "message_count": sum(tally.counts.values()),
        "start_ns": tally.start,
        "end_ns": tally.end,
        "counts": dict(sorted(tally.counts.items())),
    }


def main() -> int:
    result = {path.relative_to(HERE).as_posix(): expected(path) for path in logs()}
    out = HERE / "expected.json"
    tmp = out.with_suffix(".tmp")
    tmp.write_text(json.dumps(result, indent=1) + "\n")
    tmp.replace(out)
    print(f"{len(result)} logs -> {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
