"""A dataset's metadata, read and verified before anything trusts it: ``meta/info.json`` (format, frame
sizes, dimensions, instructions) and the episodes manifest (column types, rows, data file paths).

Every reader and the writer go through :func:`read_info` and :func:`read_manifest`, so a hand-edited,
truncated or hostile metadata file is one :class:`DatasetError` naming the file and the field, never a
``KeyError`` later, and a manifest's ``data_file`` never opens a file outside the dataset folder.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable
from pathlib import Path, PurePosixPath
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from forgevla_cli.dataset import format as fmt
from forgevla_cli.errors import DatasetError

NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}")
"""A camera name: it becomes a column name and a key in every report, so a plain word."""
CODECS = ("jpeg", "png")
MAX_SIDE = 1 << 16


def _positive_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value > 0


def _cameras_problem(info: dict[str, Any]) -> str | None:
    cams = info.get("cameras")
    if not isinstance(cams, dict) or not cams:
        return "'cameras' must map camera names to their frame size and codec"
    for name, cam in cams.items():
        if not NAME.fullmatch(name):
            return f"camera name {name!r} is not a plain name (letters, digits, _ . -)"
        if not isinstance(cam, dict):
            return f"camera {name}: expected {{height, width, codec}}"
        for side in ("height", "width"):
            if not (_positive_int(cam.get(side)) and cam[side] <= MAX_SIDE):
                return f"camera {name}: '{side}' must be an integer in 1..{MAX_SIDE}, not {cam.get(side)!r}"
        if cam.get("codec") not in CODECS:
            return f"camera {name}: 'codec' must be one of {', '.join(CODECS)}, not {cam.get('codec')!r}"
    return None


def _dims_problem(info: dict[str, Any]) -> str | None:
    if not _positive_int(info.get("action_dim")):
        return f"'action_dim' must be a positive integer, not {info.get('action_dim')!r}"
    state = info.get("state_dim")
    if state is not None and not _positive_int(state):
        return f"'state_dim' must be a positive integer or null, not {state!r}"
    return None


def _fps_problem(info: dict[str, Any]) -> str | None:
    fps = info.get("fps")
    ok = isinstance(fps, int | float) and not isinstance(fps, bool) and math.isfinite(fps) and fps >= 0
    return None if ok else f"'fps' must be a finite number >= 0, not {fps!r}"


def _instructions_problem(info: dict[str, Any]) -> str | None:
    names = info.get("instructions")
    if names is None:
        return None
    if not isinstance(names, list) or not all(isinstance(s, str) and s for s in names):
        return "'instructions' must be a list of non-empty strings or null"
    if len(set(names)) != len(names):
        return "'instructions' lists an instruction twice"
    return None


def _features_problem(info: dict[str, Any]) -> str | None:
    """The LeRobot-style feature shapes, where stored, must say what ``cameras`` and the dims say."""
    features = info.get("features")
    if features is None:
        return None
    if not isinstance(features, dict) or not all(isinstance(v, dict) for v in features.values()):
        return "'features' must map column names to {dtype, shape}"
    wanted = {fmt.IMAGE_PREFIX + n: [c["height"], c["width"], 3] for n, c in info["cameras"].items()}
    wanted[fmt.ACTION] = [info["action_dim"]]
    if info.get("state_dim") is not None:
        wanted[fmt.STATE] = [info["state_dim"]]
    for name, shape in wanted.items():
        if name in features and features[name].get("shape") != shape:
            return f"features[{name!r}] has shape {features[name].get('shape')!r}, the metadata says {shape}"
    return None


INFO_CHECKS: tuple[Callable[[dict[str, Any]], str | None], ...] = (
    _cameras_problem,
    _dims_problem,
    _fps_problem,
    _instructions_problem,
    _features_problem,
)
"""In order: a later check may rely on the fields an earlier one verified."""


def check_info(path: Path, info: dict[str, Any]) -> None:
    """Every field a reader or the writer uses, with its type and range; the first problem is the error."""
    for check in INFO_CHECKS:
        problem = check(info)
        if problem:
            raise DatasetError(f"{path}: {problem}")
    ingest = info.get("ingest")
    if ingest is not None and not isinstance(ingest, dict):
        raise DatasetError(f"{path}: 'ingest' must be an object or null")


def read_info(root: Path) -> dict[str, Any]:
    """``meta/info.json`` of a dataset, validated: format name and version, then every field."""
    path = root / fmt.INFO
    try:
        if path.stat().st_size > fmt.MAX_INFO_BYTES:
            raise DatasetError(f"{path}: larger than {fmt.MAX_INFO_BYTES} bytes")
        info = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as err:
        raise DatasetError(f"{root}: not a forgevla dataset (no {fmt.INFO})") from err
    except (OSError, ValueError) as err:
        raise DatasetError(f"{path}: cannot read: {err}") from err
    if not isinstance(info, dict) or info.get("format") != fmt.FORMAT_NAME:
        raise DatasetError(f"{path}: not a forgevla dataset")
    if info.get("format_version") != fmt.FORMAT_VERSION:
        raise DatasetError(
            f"{path}: dataset format version {info.get('format_version')} is not supported "
            f"(this forgevla reads version {fmt.FORMAT_VERSION})"
        )
    check_info(path, info)
    return info


def holds_data(root: Path) -> bool:
    """Whether ``root`` holds a dataset's files (a ``data/`` folder, a manifest, any parquet file outside the
    staging folder): such a folder without a valid ``info.json`` is refused, never described anew, since
    a fresh description would come from the next episode and not from the data already there."""
    if (root / "data").exists() or (root / fmt.EPISODES).exists():
        return True
    return any(fmt.STAGING not in p.relative_to(root).parts for p in root.rglob("*.parquet"))


def looks_like_dataset(root: Path) -> bool:
    """Whether ``root`` is meant as a dataset (has ``meta/info.json``, a manifest or a ``data/`` folder):
    such an input is opened as one, so that a damaged dataset fails as a dataset, not as 'no logs'."""
    return root.is_dir() and any((root / p).exists() for p in (fmt.INFO, fmt.EPISODES, "data"))


def data_path(root: Path, rel: Any) -> Path:
    """The data file a manifest row names, refused unless it is a relative path that stays inside ``root``
    once symlinks are resolved: the manifest is input like any other file, and must not open others."""
    if not isinstance(rel, str) or not rel:
        raise ValueError("is not a path")
    pure = PurePosixPath(rel)
    if pure.is_absolute() or "\\" in rel or ".." in pure.parts:
        raise ValueError(f"{rel!r} is not a plain relative path")
    path = root / rel
    try:
        escapes = not path.resolve().is_relative_to(root.resolve())
    except (OSError, RuntimeError) as err:  # a symlink loop (RuntimeError before Python 3.13)
        raise ValueError(f"{rel!r} cannot be resolved ({err})") from err
    if escapes:
        raise ValueError(f"{rel!r} resolves outside the dataset folder")
    return path


def _row_problem(root: Path, i: int, row: dict[str, Any]) -> str | None:
    if row["episode_index"] != i:
        return f"'episode_index' is {row['episode_index']!r}, expected {i} (the row's position)"
    if not (isinstance(row["length"], int) and row["length"] > 0):
        return f"'length' must be a positive integer, not {row['length']!r}"
    for key in ("source", "source_sha256"):
        if not isinstance(row[key], str):
            return f"'{key}' is missing"
    start, end = row["start_ns"], row["end_ns"]
    if start is None or end is None or end < start:
        return f"'start_ns'..'end_ns' ({start!r}..{end!r}) is not a time span"
    if row["task_index"] is not None and row["task_index"] < -1:
        return f"'task_index' {row['task_index']} is below -1"
    conf = row["task_confidence"]
    if conf is not None and not (math.isfinite(conf) and 0.0 <= conf <= 1.0):
        return f"'task_confidence' {conf!r} is not in [0, 1]"
    try:
        data_path(root, row["data_file"])
    except ValueError as err:
        return f"'data_file' {err}"
    return None


def check_manifest(root: Path, table: pa.Table) -> None:
    """Columns of the stored types, and every row usable as it stands (see :func:`_row_problem`)."""
    path = root / fmt.EPISODES
    missing = set(fmt.EPISODES_SCHEMA.names) - set(table.column_names)
    if missing:
        raise DatasetError(f"{path}: manifest lacks columns {sorted(missing)}")
    for field in fmt.EPISODES_SCHEMA:
        found = table.schema.field(field.name).type
        if found != field.type:
            raise DatasetError(f"{path}: manifest column {field.name!r} is {found}, expected {field.type}")
    for i, row in enumerate(table.select(fmt.EPISODES_SCHEMA.names).to_pylist()):
        problem = _row_problem(root, i, row)
        if problem:
            raise DatasetError(f"{path}: row {i}: {problem}")


def read_manifest(root: Path) -> pa.Table:
    """The episodes table, verified (empty when no episode has been committed)."""
    path = root / fmt.EPISODES
    if not path.exists():
        return fmt.EPISODES_SCHEMA.empty_table()
    try:
        table = pq.read_table(path)
    except (OSError, pa.ArrowException) as err:
        raise DatasetError(f"{path}: cannot read manifest: {err}") from err
    check_manifest(root, table)
    return table
