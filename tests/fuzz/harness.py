"""Mutation fuzzing of every file forgevla reads, through the real commands.

Each input is a real seed file (see :mod:`tests.fuzz.corpus`) mutated one way (truncated, bits flipped,
a run of bytes overwritten, a likely length field set to 0xFFFFFFFF; for JSON, TOML and torch files
also a field deleted, swapped with another or given another type; for a LeRobot dataset an info.json
value the data must bear out, a parquet column or cell, the frame times, or the file left out; for a
site's optimiser state its round, client, AdamW hyper-parameters, steps and moments), copied with what
its command needs into a fresh working folder and run through ``forgevla -q COMMAND ...`` in a forked child (the library
is imported once, in the parent, so a child costs only its command). The child has a time limit (a
hang in C code is caught too) and a memory limit. Outcomes:

  ok           exit 0
  clean-error  exit 1 or 2 with exactly one stderr line, ``ERROR: ...``
  messy-error  exit 1 or 2 with more on stderr than that line (library chatter, a warning)
  traceback    an exception escaped (or a traceback was printed)
  hang         killed at the time limit
  crash        killed by a signal (a segfault in C code, an abort)
  stray-write  a file outside the command's outputs appeared, changed or vanished
  known        a bad outcome listed in :data:`KNOWN` (a fix under way elsewhere), reported apart

Only ``ok`` and ``clean-error`` are good.
"""

from __future__ import annotations

import io
import json
import os
import random
import re
import resource
import shutil
import signal
import sys
import time
import tomllib
import traceback
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tests.fuzz import corpus

GOOD = ("ok", "clean-error")
CLASSES = ("ok", "clean-error", "messy-error", "traceback", "hang", "crash", "stray-write", "known")
LIBJPEG = re.compile(r"^(Corrupt JPEG data|Premature end of JPEG file|Invalid SOS parameters|Unsupported marker|Bogus)")
KNOWN: list[tuple[str, Callable[[str, str], bool]]] = []
"""Bad outcomes whose fix is under way (a description and a matcher of the outcome and stderr): classed
``known``, listed by the bench and allowed by the short test until the fix lands; none at present."""
MEMORY_HEADROOM = 3 << 30
"""A child may map this much beyond the parent's address space (a 4 GiB allocation from a forged length
field fails as MemoryError, which counts as a traceback, rather than taking the machine)."""

Mutator = Callable[[bytes, random.Random], bytes | None]
"""A seed file's bytes -> the mutated bytes, or None for the file left out (a missing file)."""


# -- byte-level mutations ---------------------------------------------------------------------------------
def truncate(data: bytes, rng: random.Random) -> bytes:
    """Cut the file at a random point (a copy interrupted, a disk full)."""
    return data[: rng.randrange(0, max(1, len(data)))]


def bit_flips(data: bytes, rng: random.Random) -> bytes:
    """Flip one to eight random bits (bad memory, a bad sector)."""
    out = bytearray(data)
    for _ in range(rng.randint(1, 8)):
        if out:
            out[rng.randrange(len(out))] ^= 1 << rng.randrange(8)
    return bytes(out)


def byte_run(data: bytes, rng: random.Random) -> bytes:
    """Overwrite a run of 1-64 bytes with zeros, 0xFF or noise."""
    if not data:
        return data
    start = rng.randrange(len(data))
    n = min(rng.randint(1, 64), len(data) - start)
    fill = rng.choice([b"\0" * n, b"\xff" * n, rng.randbytes(n)])
    return data[:start] + fill + data[start + n :]


def huge_length(data: bytes, rng: random.Random) -> bytes:
    """Set a likely 4-byte length field (little-endian, a value between 1 and the file's size) to
    0xFFFFFFFF or 0x7FFFFFFF: formats with length prefixes must not trust them."""
    size = len(data)
    spots = [i for i in range(0, size - 3) if 0 < int.from_bytes(data[i : i + 4], "little") <= size]
    if not spots:
        return bit_flips(data, rng)
    i = rng.choice(spots)
    return data[:i] + rng.choice([b"\xff\xff\xff\xff", b"\xff\xff\xff\x7f"]) + data[i + 4 :]


BYTES: dict[str, Mutator] = {
    "truncate": truncate,
    "bit-flips": bit_flips,
    "byte-run": byte_run,
    "huge-length": huge_length,
}


# -- structured mutations (JSON, TOML, torch files) --------------------------------------------------------
ODD_VALUES: list[Any] = [None, "", "x" * 300, -1, 0, 2**63, 1e308, True, [], {}, [1, "a"], "../../etc/passwd"]


def _paths(value: Any, prefix: tuple[Any, ...] = ()) -> Iterator[tuple[Any, ...]]:
    """Every key path into nested dicts and lists."""
    if isinstance(value, dict):
        items: Any = value.items()
    elif isinstance(value, list):
        items = enumerate(value)
    else:
        return
    for k, v in items:
        yield (*prefix, k)
        yield from _paths(v, (*prefix, k))


def _get(value: Any, path: tuple[Any, ...]) -> Any:
    for k in path:
        value = value[k]
    return value


def mutate_tree(value: Any, rng: random.Random, odd: list[Any]) -> Any:
    """Delete a field, swap two fields' values, or give one an odd value (in place; returns ``value``)."""
    paths = list(_paths(value))
    if not paths:
        return rng.choice(odd)
    path = rng.choice(paths)
    parent, key = _get(value, path[:-1]), path[-1]
    how = rng.choice(["delete", "swap", "odd"])
    if how == "delete":
        del parent[key]
    elif how == "swap":
        other = rng.choice(paths)
        if other[: len(path)] == path or path[: len(other)] == other:
            parent[key] = rng.choice(odd)  # one holds the other: a swap would make a cycle
        else:
            holder = _get(value, other[:-1])
            parent[key], holder[other[-1]] = holder[other[-1]], parent[key]
    else:
        parent[key] = rng.choice(odd)
    return value


def json_fields(data: bytes, rng: random.Random) -> bytes:
    """A field of a JSON file deleted, swapped with another, or given an odd value."""
    return json.dumps(mutate_tree(json.loads(data), rng, ODD_VALUES)).encode()


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(v)}" for k, v in value.items()) + "}"
    if isinstance(value, float):
        return repr(value) if value == value and abs(value) != float("inf") else ("nan" if value != value else "inf")
    return str(value)


def toml_fields(data: bytes, rng: random.Random) -> bytes:
    """A key of a TOML file deleted, swapped or given an odd value (NaN and infinity included), or an
    unknown key added."""
    doc = tomllib.loads(data.decode())
    odd = [v for v in ODD_VALUES if v is not None] + [float("nan"), float("inf"), -0.5, 1e9]
    if rng.random() < 0.15:
        table = rng.choice(list(doc))
        doc[table][rng.choice(["rate", "classifier", "unknown", "global", "client"])] = rng.choice(odd)
    else:
        doc = mutate_tree(doc, rng, odd)
    lines = []
    for table, body in doc.items():
        if not isinstance(body, dict):
            lines.append(f"{table} = {_toml_value(body)}")
            continue
        lines.append(f"[{table}]")
        lines += [f"{json.dumps(k)} = {_toml_value(v)}" for k, v in body.items() if v is not None]
    return ("\n".join(lines) + "\n").encode()


def torch_fields(data: bytes, rng: random.Random) -> bytes:
    """A field of a torch file (checkpoint, update, classifier) deleted, swapped or replaced by an odd
    value or tensor (wrong shape, wrong dtype, NaN), saved again: the file stays loadable, the
    contents are wrong."""
    import torch

    payload = torch.load(io.BytesIO(data), weights_only=True)
    odd = [*ODD_VALUES, torch.zeros(0), torch.full((3,), float("nan")), torch.zeros(2, 2, dtype=torch.int64)]
    paths = [p for p in _paths(payload) if len(p) <= 4]
    path = rng.choice(paths)
    parent, key = _get(payload, path[:-1]), path[-1]
    value = parent[key]
    if isinstance(value, torch.Tensor) and value.numel() and rng.random() < 0.5:
        empty = value[:0] if value.dim() else torch.zeros(0)  # a 0-d tensor (a step count) has no slice
        parent[key] = rng.choice([value.flatten()[:-1], value.to(torch.float64), value * float("nan"), empty])
    else:
        mutate_tree(payload, rng, odd)
    out = io.BytesIO()
    torch.save(payload, out)
    return out.getvalue()


def missing(data: bytes, rng: random.Random) -> None:
    """The file left out (a copy that lost it, a folder put together by hand)."""
    return None


# -- LeRobot datasets: info.json values, parquet columns and cells ---------------------------------------
ODD_FPS: list[Any] = [0, -10, 1e300, 1e-9, float("nan"), "10", None, True, 10_001, 0.5, 29.97]
ODD_SHAPES: list[Any] = [[20], [1], [0], [], [16, 16, 3], [64, 64, 3], [32, 32, 4], [32, 32, 1], [-1], "x", None]


def lerobot_info_values(data: bytes, rng: random.Random) -> bytes:
    """A value of a LeRobot info.json that a reader must check against the data: the frame rate, a
    feature's shape or dtype, a feature added or removed, the version, the data path template."""
    info = json.loads(data)
    feats = info.setdefault("features", {})
    names = sorted(feats)
    how = rng.choice(["fps", "shape", "dtype", "add", "remove", "version", "data_path", "video"])
    if how == "fps":
        info["fps"] = rng.choice(ODD_FPS)
    elif how == "shape" and names:
        feats[rng.choice(names)]["shape"] = rng.choice(ODD_SHAPES)
    elif how == "dtype" and names:
        feats[rng.choice(names)]["dtype"] = rng.choice(["float64", "int64", "string", "image", "video", "bool", 3])
    elif how == "add":
        name = rng.choice(["observation.velocity", "observation.images.wrist", "action", "observation.state"])
        feats[name] = {"dtype": rng.choice(["float32", "image"]), "shape": rng.choice(ODD_SHAPES[:7]), "names": None}
    elif how == "remove" and names:
        del feats[rng.choice(names)]
    elif how == "version":
        info["codebase_version"] = rng.choice(["v2.1", "v3.1", "v30", "", None])
    elif how == "data_path":
        info["data_path"] = rng.choice(["../{chunk_index}/{file_index}.parquet", "data/{episode_index}.parquet",
                                        "/etc/{chunk_index}{file_index}.parquet", "data/x.parquet"])  # fmt: skip
    else:  # a camera said to be a video, with no video file
        cams = [n for n in names if n.startswith("observation.images.")]
        if cams:
            feats[rng.choice(cams)]["dtype"] = "video"
        info["video_path"] = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    return json.dumps(info).encode()


def _odd_cell(kind: Any, rng: random.Random, pa: Any) -> Any:
    """A value of an Arrow type that a reader must not trust: out of range, non-finite, empty, null."""
    if pa.types.is_integer(kind):
        return rng.choice([-1, 0, 2**62, 7, 999_999, None])
    if pa.types.is_floating(kind):
        return rng.choice([float("nan"), float("inf"), -float("inf"), -1.0, 1e30, None])
    if pa.types.is_fixed_size_list(kind) or pa.types.is_list(kind):
        width = kind.list_size if pa.types.is_fixed_size_list(kind) else 2
        if pa.types.is_string(kind.value_type):
            return rng.choice([[], ["not a task"], None, ["(no instruction)"] * 2])
        return [rng.choice([float("nan"), float("inf"), 0.0, 1e38]) for _ in range(width)]
    if pa.types.is_struct(kind):  # an image: {bytes, path}
        return {"bytes": rng.choice(_ODD_FRAMES)(rng), "path": rng.choice([None, "/etc/passwd"])}
    if pa.types.is_string(kind):
        return rng.choice(["", "x" * 300, "../../etc/passwd", None])
    if pa.types.is_binary(kind):
        return rng.choice(_ODD_FRAMES)(rng)
    return None


def _image(codec: str, size: int, channels: int = 3) -> bytes:
    import cv2
    import numpy as np

    ok, buf = cv2.imencode(codec, np.full((size, size, channels) if channels > 1 else (size, size), 90, np.uint8))
    assert ok
    return bytes(buf.tobytes())


_ODD_FRAMES: list[Callable[[random.Random], bytes | None]] = [
    lambda rng: b"",
    lambda rng: None,
    lambda rng: rng.randbytes(64),
    lambda rng: _image(".png", 32),  # the other codec
    lambda rng: _image(".jpg", 64),  # another size
    lambda rng: _image(".png", 32, 4),  # RGBA
    lambda rng: _image(".jpg", 32, 1),  # grey
    lambda rng: _image(".jpg", 32)[:-40],  # cut short
    lambda rng: b"\xff\xd8\xff\xc0\x00\x11\x08\xff\xff\xff\xff\x03" + rng.randbytes(40),  # a forged header
]
"""Frames a data file may hold in place of the camera's: empty, absent, noise, another codec, size or
channel count, truncated, a header that claims 65535 x 65535."""


def parquet_fields(data: bytes, rng: random.Random) -> bytes:
    """A parquet table (a dataset's data file, episodes table or tasks table) with one column dropped,
    retyped or its rows reordered, one row dropped or doubled, one cell given an odd value of its type
    (NaN, infinity, out of range, null, another frame), or the frame times sent backwards."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pq.read_table(io.BytesIO(data))
    names = table.column_names
    how = rng.choice(["drop", "retype", "rows", "cell", "cell", "cell", "time", "shuffle"])
    n = table.num_rows
    if how == "drop" and names:
        table = table.drop_columns([rng.choice(names)])
    elif how == "retype" and names:
        i = rng.randrange(len(names))
        values = [None if v is None else str(v)[:20] for v in table.column(i).to_pylist()]
        table = table.set_column(i, names[i], pa.array(values, pa.string()))
    elif how == "rows" and n:
        k = rng.randrange(n)
        keep = [i for i in range(n) if i != k] if rng.random() < 0.5 else [*range(n), k]
        table = table.take(pa.array(keep, pa.int64()))
    elif how == "time" and "timestamp" in names and n > 1:
        values = table.column("timestamp").to_pylist()
        k = rng.randrange(1, n)
        values[k] = rng.choice([values[k - 1] - 1.0, -values[k], float("nan"), 1e300])
        i = names.index("timestamp")
        table = table.set_column(i, table.schema.field(i), pa.array(values, table.schema.field(i).type))
    elif how == "shuffle" and n > 1:
        order = list(range(n))
        rng.shuffle(order)
        table = table.take(pa.array(order, pa.int64()))
    elif n and names:
        i = rng.randrange(len(names))
        field_ = table.schema.field(i)
        values = table.column(i).to_pylist()
        values[rng.randrange(n)] = _odd_cell(field_.type, rng, pa)
        try:
            array = pa.array(values, field_.type)
        except (pa.ArrowException, ValueError, TypeError, OverflowError):
            array = pa.array([None] * n, field_.type)  # the odd value does not fit the type: nulls instead
        table = table.set_column(i, field_, array)
    out = io.BytesIO()
    pq.write_table(table, out)
    return out.getvalue()


# -- a site's optimiser state (``local-round --optimizer-state``) ----------------------------------------
def optimizer_fields(data: bytes, rng: random.Random) -> bytes:
    """A site optimiser-state file with one value an attacker at the site (or a mix-up) would set: the
    round, the client or federation it names, an AdamW hyper-parameter (maximize, amsgrad, lr, betas,
    ...), a step count, a moment's shape or finiteness, an entry added or removed. Keys are found by name,
    so the mutations follow the file's layout as it changes."""
    import torch

    payload = torch.load(io.BytesIO(data), weights_only=True)
    paths = list(_paths(payload))
    groups = [p for p in paths if isinstance(_get(payload, p), dict) and "lr" in _get(payload, p)]
    entries = [p for p in paths if isinstance(_get(payload, p), dict) and "exp_avg" in _get(payload, p)]
    ids = [p for p in paths if isinstance(p[-1], str) and any(w in p[-1] for w in ("client", "sha256", "federation"))]
    rounds = [p for p in paths if p[-1] == "round"]
    choices = [c for c, ok in (("group", groups), ("entry", entries), ("id", ids), ("round", rounds)) if ok]
    how = rng.choice(choices) if choices else "other"
    if how == "group":
        group = _get(payload, rng.choice(groups))
        key, value = rng.choice([
            ("maximize", True), ("amsgrad", True), ("lr", 1e30), ("lr", -1.0), ("lr", float("nan")),
            ("betas", (1.5, 0.9)), ("betas", (0.9,)), ("weight_decay", -1.0), ("eps", 0.0), ("foreach", "x"),
            ("capturable", True), ("differentiable", True), ("fused", True), ("params", [10**6]),
        ])  # fmt: skip
        group[key] = value
    elif how == "entry":
        entry = _get(payload, rng.choice(entries))
        key = rng.choice(["step", "step", "exp_avg", "exp_avg_sq", "max_exp_avg_sq", "drop"])
        if key == "step":
            entry["step"] = rng.choice([torch.tensor(-1.0), torch.tensor(float("nan")), torch.tensor(1e30), -1, "x"])
        elif key == "drop":
            del entry[rng.choice(sorted(entry))]
        else:
            moment = entry.get("exp_avg", torch.zeros(3))
            entry[key] = rng.choice([
                moment.flatten()[:-1] if moment.numel() > 1 else torch.zeros(2, 2), moment * float("nan"),
                moment + float("inf"), -moment.abs() - 1, moment.to(torch.int64), moment.to(torch.float64),
            ])  # fmt: skip
    elif how == "id":
        path = rng.choice(ids)
        _get(payload, path[:-1])[path[-1]] = rng.choice(["b", "", "../a", "0" * 64, 5, None])
    elif how == "round":
        path = rng.choice(rounds)
        old = _get(payload, path)
        step = old if isinstance(old, int) else 0
        _get(payload, path[:-1])[path[-1]] = rng.choice([step - 1, step + 1, step + 5, -1, 2**40, "0", None])
    else:
        return torch_fields(data, rng)
    out = io.BytesIO()
    torch.save(payload, out)
    return out.getvalue()


JSON = {**BYTES, "fields": json_fields}
TOML = {"truncate": truncate, "bit-flips": bit_flips, "byte-run": byte_run, "fields": toml_fields}
TORCH = {**BYTES, "fields": torch_fields}
LEROBOT_INFO = {**JSON, "values": lerobot_info_values, "values-2": lerobot_info_values, "missing": missing}
PARQUET = {**BYTES, "fields": parquet_fields, "fields-2": parquet_fields, "fields-3": parquet_fields,
           "missing": missing}  # fmt: skip
OPTIMIZER = {**TORCH, "optimizer": optimizer_fields, "optimizer-2": optimizer_fields, "optimizer-3": optimizer_fields,
             "missing": missing}  # fmt: skip


# -- cases: which file, which command --------------------------------------------------------------------
@dataclass(frozen=True)
class Case:
    """One seed file mutated and read by one command, in a working folder holding ``files``.
    ``outs`` are the paths the command may write (everything else must stay as it was)."""

    kind: str
    target: str
    mutators: dict[str, Mutator]
    args: tuple[str, ...]
    files: tuple[str, ...] = ()
    outs: tuple[str, ...] = ("out",)


TOML_FILE = ("forgevla.toml",)
SERVER_OUTS = ("global/global-0001.pt", "global/global-0001.pt.sha256", "global/global-0001.json",
               "global/global-0000.pt.sha256", "global/.forgevla-server.lock")  # fmt: skip
HDF5 = "put_the_bowl_on_the_plate_demo.hdf5"
HDF5_MAP = ("--camera", "agentview_rgb", "--state", "joint_states")
TRIPLETS = ("triplets/meta/info.json", "triplets/meta/episodes/chunk-000/file-000.parquet", *(
    f"triplets/data/chunk-000/file-{i:03d}.parquet" for i in range(4)), "triplets/meta/tasks.parquet")  # fmt: skip
ROUND = ("local-round", "triplets", "--global", "global", "--out", "out/u.pt", "--client", "a", *corpus.QUICK_ROUND)
LEROBOT = ("lerobot/meta/info.json", "lerobot/meta/tasks.parquet", "lerobot/meta/episodes/chunk-000/file-000.parquet",
           *(f"lerobot/data/chunk-000/file-{i:03d}.parquet" for i in range(4)))  # fmt: skip
LEROBOT_INGEST = ("ingest", "lerobot", "--out", "out")
CARRIED = ("local-round", "triplets", "--global", "global", "--out", "out/u.pt", "--client", "a",
           "--optimizer-state", "optimizer.pt", *corpus.QUICK_ROUND)  # fmt: skip


def _lerobot(target: str, mutators: dict[str, Mutator], kind: str) -> Case:
    """The LeRobot dataset with ``target`` mutated, ingested."""
    return Case(kind, target, mutators, LEROBOT_INGEST, tuple(f for f in LEROBOT if f != target))


# fmt: off
CASES: list[Case] = [
    Case("ros1-bag", "one.bag", BYTES, ("inspect", "one.bag"), outs=()),
    Case("ros1-bag", "one.bag", BYTES, ("ingest", "one.bag", "--out", "out"), TOML_FILE),
    Case("mcap", "one.mcap", BYTES, ("inspect", "one.mcap"), outs=()),
    Case("mcap", "one.mcap", BYTES, ("ingest", "one.mcap", "--out", "out"), TOML_FILE),
    Case("ros2-db3", "db3/db3.db3", BYTES, ("inspect", "db3"), ("db3/metadata.yaml",), outs=()),
    Case("ros2-db3", "db3/db3.db3", BYTES, ("ingest", "db3", "--out", "out"), ("db3/metadata.yaml", *TOML_FILE)),
    Case("ros2-db3-yaml", "db3/metadata.yaml", BYTES, ("ingest", "db3", "--out", "out"), ("db3/db3.db3", *TOML_FILE)),
    Case("hdf5", HDF5, BYTES, ("inspect", HDF5), outs=()),
    Case("hdf5", HDF5, BYTES, ("ingest", HDF5, "--out", "out", *HDF5_MAP)),
    Case("dataset-info", TRIPLETS[0], JSON, ("inspect", "triplets"), TRIPLETS[1:], outs=()),
    Case("dataset-info", TRIPLETS[0], JSON, ROUND, (*TRIPLETS[1:], "global/global-0000.pt"),
         ("out", "global/global-0000.pt.sha256")),
    Case("dataset-manifest", TRIPLETS[1], BYTES, ("inspect", "triplets"), (TRIPLETS[0], *TRIPLETS[2:]), outs=()),
    Case("dataset-manifest", TRIPLETS[1], BYTES, ROUND, (TRIPLETS[0], *TRIPLETS[2:], "global/global-0000.pt"),
         ("out", "global/global-0000.pt.sha256")),
    Case("dataset-data", TRIPLETS[2], BYTES, ROUND, (*TRIPLETS[:2], *TRIPLETS[3:], "global/global-0000.pt"),
         ("out", "global/global-0000.pt.sha256")),
    Case("dataset-data", TRIPLETS[2], BYTES, ("annotate", "triplets", "--classifier", "c.pt", "--out", "out", "-j",
         "1"), (*TRIPLETS[:2], *TRIPLETS[3:], "c.pt")),
    Case("update", "update.pt", TORCH, ("aggregate", "update.pt", "--global", "global"),
         ("global/global-0000.pt", "global/global-0000.pt.sha256"), SERVER_OUTS),
    Case("checkpoint", "global/global-0000.pt", TORCH, ("aggregate", "update.pt", "--global", "global"),
         ("update.pt",), SERVER_OUTS),
    Case("checkpoint", "global/global-0000.pt", TORCH, ROUND, TRIPLETS, ("out", "global/global-0000.pt.sha256")),
    Case("classifier", "c.pt", TORCH, ("annotate", "one.mcap", "--classifier", "c.pt", "--out", "out", "-j", "1"),
         ("one.mcap", *TOML_FILE)),
    Case("labels", "logs/labels.json", JSON, ("annotate", "logs/episode_000.mcap", "logs/episode_001.mcap",
         "--classifier", "c.pt", "--labels", "logs/labels.json", "--out", "out", "-j", "1"),
         ("logs/episode_000.mcap", "logs/episode_001.mcap", "c.pt", *TOML_FILE)),
    Case("toml", "forgevla.toml", TOML, ("ingest", "one.mcap", "--out", "out"), ("one.mcap",)),
    Case("toml", "forgevla.toml", TOML, ("annotate", "one.mcap", "--out", "out", "-j", "1"), ("one.mcap", "c.pt")),
    Case("toml", "forgevla.toml", TOML, ("aggregate", "update.pt"),
         ("update.pt", "global/global-0000.pt", "global/global-0000.pt.sha256"), SERVER_OUTS),
    _lerobot(LEROBOT[0], LEROBOT_INFO, "lerobot-info"),
    _lerobot(LEROBOT[3], PARQUET, "lerobot-data"),
    _lerobot(LEROBOT[4], PARQUET, "lerobot-data"),
    _lerobot(LEROBOT[2], PARQUET, "lerobot-episodes"),
    _lerobot(LEROBOT[1], PARQUET, "lerobot-tasks"),
    Case("optimizer-state", "optimizer.pt", OPTIMIZER, CARRIED, (*TRIPLETS, "global/global-0000.pt"),
         ("out", "global/global-0000.pt.sha256")),
]
# fmt: on


# -- running one input -----------------------------------------------------------------------------------
Tree = dict[str, tuple[int, int, int]]


def snapshot(root: Path) -> Tree:
    """Every path under ``root`` with its size, mtime and mode (what a stray write would change)."""
    tree: Tree = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            st = os.lstat(os.path.join(dirpath, name))
            rel = os.path.relpath(os.path.join(dirpath, name), root)
            tree[rel] = (st.st_size if name in filenames else 0, st.st_mtime_ns if name in filenames else 0, st.st_mode)
    return tree


def stray(before: Tree, after: Tree, outs: tuple[str, ...]) -> list[str]:
    """Paths that changed, appeared or vanished outside ``outs`` (and outside the folders holding them)."""

    def allowed(rel: str) -> bool:
        return any(rel == o or rel.startswith(o + os.sep) or o.startswith(rel + os.sep) for o in outs)

    changed = {p for p in set(before) | set(after) if before.get(p) != after.get(p)}
    return sorted(p for p in changed if not allowed(p))


def _child(args: tuple[str, ...], work: Path, memory: int) -> None:
    """In the forked child: run the command with stdout/stderr to files, exit with its code (99 for an
    exception that escaped, with the traceback on stderr)."""
    work = work.absolute()  # the streams' files are named beside it, after the chdir
    os.chdir(work)
    resource.setrlimit(resource.RLIMIT_AS, (memory, memory))
    for fd, name in ((1, "stdout"), (2, "stderr")):
        out = os.open(work.parent / f"{work.name}.{name}", os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        os.dup2(out, fd)
        os.close(out)
    sys.stdout = open(1, "w", closefd=False)  # noqa: SIM115 - the child's whole life
    sys.stderr = open(2, "w", closefd=False)  # noqa: SIM115
    code = 99
    try:
        from forgevla_cli.cli import main

        main.main(["-q", *args], prog_name="forgevla", standalone_mode=True)
        code = 0
    except SystemExit as exit_:
        code = exit_.code if isinstance(exit_.code, int) else (0 if exit_.code is None else 1)
    except BaseException:
        traceback.print_exc()
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
    os._exit(code)


def _vm_size() -> int:
    """The process's address space in bytes (VmSize), the base of the child's memory limit."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmSize:"):
                return int(line.split()[1]) * 1024
    return 0


def run_command(args: tuple[str, ...], work: Path, timeout: float) -> tuple[str, int, str]:
    """Run ``forgevla -q ARGS`` in ``work`` in a forked child; (class before the file-tree check, exit
    status or -signal, stderr)."""
    memory = _vm_size() + MEMORY_HEADROOM
    sys.stdout.flush()
    sys.stderr.flush()
    pid = os.fork()
    if pid == 0:  # pragma: no cover - the child
        try:
            _child(args, work, memory)
        finally:
            os._exit(98)
    deadline = time.monotonic() + timeout
    status = None
    while status is None:
        done, raw = os.waitpid(pid, os.WNOHANG)
        if done:
            status = raw
        elif time.monotonic() > deadline:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            return "hang", -signal.SIGKILL, ""
        else:
            time.sleep(0.002)
    err_path = work.parent / f"{work.name}.stderr"
    err = err_path.read_text(errors="replace") if err_path.exists() else ""
    if os.WIFSIGNALED(status):
        return "crash", -os.WTERMSIG(status), err
    code = os.WEXITSTATUS(status)
    return classify(code, err), code, err


def classify(code: int, err: str) -> str:
    """The outcome class of an exit code and stderr (before the file-tree check)."""
    if "Traceback (most recent call last)" in err or code not in (0, 1, 2):
        outcome = "traceback"
    elif code == 0:
        return "ok"
    else:
        lines = [line for line in err.splitlines() if line.strip()]
        outcome = "clean-error" if len(lines) == 1 and lines[0].startswith("ERROR: ") else "messy-error"
    return "known" if any(match(outcome, err) for _, match in KNOWN) else outcome


# -- the fuzzer ------------------------------------------------------------------------------------------
@dataclass
class Finding:
    """A bad outcome, with what reproduces it."""

    kind: str
    mutator: str
    outcome: str
    args: tuple[str, ...]
    detail: str
    saved: str = ""


@dataclass
class Stats:
    """Outcomes of a run, by class and by input kind."""

    inputs: int = 0
    seconds: float = 0.0
    by_class: Counter[str] = field(default_factory=Counter)
    by_kind: dict[str, Counter[str]] = field(default_factory=dict)
    findings: list[Finding] = field(default_factory=list)

    def add(self, case: Case, mutator: str, outcome: str, detail: str) -> None:
        self.inputs += 1
        self.by_class[outcome] += 1
        self.by_kind.setdefault(case.kind, Counter())[outcome] += 1
        if outcome not in GOOD:
            self.findings.append(Finding(case.kind, mutator, outcome, case.args, detail))

    @property
    def bad(self) -> int:
        """Inputs with a bad outcome, the known ones aside."""
        return sum(n for c, n in self.by_class.items() if c not in (*GOOD, "known"))


def prepare(seeds: Path, work: Path, case: Case, data: bytes | None) -> None:
    """A fresh working folder: the case's files copied from the seeds, the mutated target written."""
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    for rel in case.files:
        (work / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(seeds / rel, work / rel)
    (work / case.target).parent.mkdir(parents=True, exist_ok=True)
    if data is not None:  # None: the target left out
        (work / case.target).write_bytes(data)


def fuzz(
    seeds: Path,
    scratch: Path,
    seed: int,
    inputs: int | None = None,
    seconds: float | None = None,
    timeout: float = 20.0,
    keep: Path | None = None,
    on_input: Callable[[int, Case, str, str], None] | None = None,
    cases: list[Case] | None = None,
) -> Stats:
    """Mutate and run inputs round-robin over ``cases`` (:data:`CASES` unless given) until ``inputs`` ran or
    ``seconds`` passed. Bad inputs are copied to ``keep`` (when given) with a ``.txt`` saying what
    happened."""
    cases = cases or CASES
    rng = random.Random(seed)
    stats = Stats()
    originals = {c.target: (seeds / c.target).read_bytes() for c in cases}
    started = time.monotonic()
    n = 0
    while (inputs is None or n < inputs) and (seconds is None or time.monotonic() - started < seconds):
        case = cases[n % len(cases)]
        name = rng.choice(sorted(case.mutators))
        data = case.mutators[name](originals[case.target], rng)
        work = scratch / "work"
        prepare(seeds, work, case, data)
        before = snapshot(work)
        outcome, code, err = run_command(case.args, work, timeout)
        strays = stray(before, snapshot(work), (case.target, *case.outs)) if outcome in GOOD else []
        if strays:
            outcome = "stray-write"
        detail = f"exit {code}: " + (", ".join(strays) if strays else err.strip()[-1500:])
        stats.add(case, name, outcome, detail)
        if outcome not in GOOD and keep is not None:
            keep.mkdir(parents=True, exist_ok=True)
            saved = keep / f"{n:05d}-{case.kind}-{name}-{Path(case.target).name}"
            saved.write_bytes(b"" if data is None else data)  # an empty file saved for one left out
            saved.with_suffix(saved.suffix + ".txt").write_text(f"forgevla -q {' '.join(case.args)}\n{detail}\n")
            stats.findings[-1].saved = str(saved)
        if on_input is not None:
            on_input(n, case, name, outcome)
        n += 1
    stats.seconds = time.monotonic() - started
    return stats


def preload() -> None:
    """Import every command and reader once in the parent, so forked children start warm."""
    from forgevla_cli.cli import COMMANDS, main

    for name in COMMANDS:
        if name != "flower":
            main.get_command(None, name)  # type: ignore[arg-type]
    import forgevla_cli.logs.hdf5
    import forgevla_cli.logs.readers  # noqa: F401


def baseline(seeds: Path, scratch: Path, timeout: float = 60.0) -> list[tuple[Case, str, str]]:
    """Every case run on its unmutated seed file: each must be ``ok`` (else the fuzz tests nothing but
    its own set-up). Returns (case, outcome, detail) per case."""
    results = []
    for case in CASES:
        work = scratch / "work"
        prepare(seeds, work, case, (seeds / case.target).read_bytes())
        before = snapshot(work)
        outcome, code, err = run_command(case.args, work, timeout)
        strays = stray(before, snapshot(work), (case.target, *case.outs))
        outcome = "stray-write" if strays and outcome in GOOD else outcome
        results.append((case, outcome, f"exit {code}: {strays or err}"))
    return results
