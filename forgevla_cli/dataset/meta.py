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
    """A frame rate in a sane range; 0 (unknown) only in forgevla's own layouts, whose frame times are the
    log's, never in another writer's, where every timestamp is frame_index / fps."""
    fps = info.get("fps")
    own = info.get("format") == fmt.FORMAT_NAME
    if (
        isinstance(fps, int | float)
        and not isinstance(fps, bool)
        and math.isfinite(fps)
        and ((fps == 0 and own) or fmt.MIN_FPS <= fps <= fmt.MAX_FPS)
    ):
        return None
    unknown = " (or 0: not known)" if own else ""
    return f"'fps' must be a number of frames/s in {fmt.MIN_FPS:g}..{fmt.MAX_FPS:g}{unknown}, not {fps!r}"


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


def _load_json(path: Path, what: str) -> Any:
    try:
        if path.stat().st_size > fmt.MAX_INFO_BYTES:
            raise DatasetError(f"{path}: larger than {fmt.MAX_INFO_BYTES} bytes")
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as err:
        raise DatasetError(f"{path.parent.parent}: not a forgevla dataset (no {what})") from err
    except (OSError, ValueError) as err:
        raise DatasetError(f"{path}: cannot read: {err}") from err


def read_info(root: Path) -> dict[str, Any]:
    """``meta/info.json`` of a dataset, validated: forgevla's own (format 2, a LeRobot v3.0 dataset with
    forgevla's fields; or format 1), or a LeRobot v3.0 dataset another tool wrote, whose forgevla fields
    (cameras, dims, instructions) are derived from its features and tasks. The result's ``layout`` says
    which: "v3" (forgevla's), "lerobot" (another writer's) or "legacy" (format 1)."""
    path = root / fmt.INFO
    info = _load_json(path, fmt.INFO)
    if not isinstance(info, dict):
        raise DatasetError(f"{path}: not a forgevla or LeRobot dataset")
    if info.get("format") != fmt.FORMAT_NAME:
        version = info.get("codebase_version")
        if version == fmt.CODEBASE_VERSION:
            return lerobot_info(root, info)
        if isinstance(version, str) and version.startswith("v2"):
            raise DatasetError(
                f"{path}: a LeRobot {version} dataset; forgevla reads v3.0 (convert it with LeRobot's "
                "lerobot.datasets.v30.convert_dataset_v21_to_v30)"
            )
        raise DatasetError(f"{path}: not a forgevla or LeRobot dataset")
    version = info.get("format_version")
    if version not in (fmt.FORMAT_VERSION, fmt.LEGACY_VERSION):
        raise DatasetError(
            f"{path}: dataset format version {version} is not supported "
            f"(this forgevla reads versions {fmt.LEGACY_VERSION} and {fmt.FORMAT_VERSION})"
        )
    check_info(path, info)
    if version == fmt.FORMAT_VERSION:
        problem = _lerobot_fields_problem(info)
        if problem:
            raise DatasetError(f"{path}: {problem}")
    return {**info, "layout": "v3" if version == fmt.FORMAT_VERSION else "legacy"}


TEMPLATE_FIELD = re.compile(r"\{(chunk_index|file_index|video_key)(:0?[1-9]d)?\}")


def _template_problem(template: Any, key: str = "data_path", suffix: str = ".parquet") -> str | None:
    """A path template may name only chunk_index and file_index (and, for videos, video_key): it is
    formatted, then kept inside the dataset by :func:`data_path`."""
    if not isinstance(template, str) or not template.endswith(suffix):
        return f"'{key}' must be a template ending in {suffix}, not {template!r}"
    rest = TEMPLATE_FIELD.sub("", template)
    needed = ("chunk_index", "file_index") + (("video_key",) if key == "video_path" else ())
    if (
        "{" in rest
        or "}" in rest
        or not all(n in template for n in needed)
        or (key == "data_path" and "video_key" in template)
    ):
        return f"'{key}' {template!r} may use only {{{'}, {'.join(needed)}}}"
    return None


def _lerobot_fields_problem(info: dict[str, Any]) -> str | None:
    if info.get("codebase_version") != fmt.CODEBASE_VERSION:
        return f"'codebase_version' must be {fmt.CODEBASE_VERSION!r}, not {info.get('codebase_version')!r}"
    if not _positive_int(info.get("chunks_size")):
        return f"'chunks_size' must be a positive integer, not {info.get('chunks_size')!r}"
    return _template_problem(info.get("data_path"))


def fill_data_path(template: str, chunk: int, file: int) -> str:
    """A data file's relative path from a checked template (:func:`_template_problem`)."""
    return template.format(chunk_index=chunk, file_index=file)


def lerobot_info(root: Path, info: dict[str, Any]) -> dict[str, Any]:
    """forgevla's view of a LeRobot v3.0 dataset another tool wrote: cameras from its image features,
    dimensions from ``action`` and ``observation.state``, instructions from ``meta/tasks.parquet``."""
    path = root / fmt.INFO
    feats = info.get("features")
    if not isinstance(feats, dict) or not all(isinstance(v, dict) for v in feats.values()):
        raise DatasetError(f"{path}: 'features' must map column names to {{dtype, shape}}")
    problem = _lerobot_fields_problem(info) or _fps_problem(info)
    if problem:
        raise DatasetError(f"{path}: {problem}")
    cameras: dict[str, Any] = {}
    for name, ft in feats.items():
        if not name.startswith(fmt.IMAGE_PREFIX) and ft.get("dtype") not in ("image", "video"):
            continue
        cam = name.removeprefix(fmt.IMAGE_PREFIX)
        if ft.get("dtype") == "video" and (problem := _template_problem(info.get("video_path"), "video_path", ".mp4")):
            raise DatasetError(f"{path}: {problem}")
        if not name.startswith(fmt.IMAGE_PREFIX) or ft.get("dtype") not in ("image", "video"):
            raise DatasetError(f"{path}: feature {name!r} is not an observation.images.* image feature")
        shape = ft.get("shape")
        if not (isinstance(shape, list) and len(shape) == 3 and shape[2] == 3 and all(map(_positive_int, shape))):
            raise DatasetError(f"{path}: feature {name!r} should have shape [height, width, 3], not {shape!r}")
        cameras[cam] = {"height": shape[0], "width": shape[1], "codec": "png", "video": ft["dtype"] == "video"}
    if fmt.ACTION not in feats:
        raise DatasetError(f"{path}: has no 'action' feature; forgevla trains on actions")
    dims: dict[str, int | None] = {}
    for key, name in (("action_dim", fmt.ACTION), ("state_dim", fmt.STATE)):
        ft = feats.get(name)
        if ft is None:
            dims[key] = None
            continue
        shape = ft.get("shape")
        if ft.get("dtype") not in ("float32", "float64") or not (
            isinstance(shape, list) and len(shape) == 1 and _positive_int(shape[0])
        ):
            raise DatasetError(f"{path}: feature {name!r} should be a float32 vector, not {ft!r}")
        dims[key] = int(shape[0])
    derived = {
        **info,
        "layout": "lerobot",
        "format": None,
        "cameras": cameras,
        "action_dim": dims["action_dim"],
        "state_dim": dims["state_dim"],
        "instructions": [t for t in read_tasks(root) if t != fmt.NO_TASK] or None,
        "ingest": None,
    }
    derived.pop("features")
    check_info(path, derived)
    return {**derived, "features": feats}


def read_tasks(root: Path) -> list[str]:
    """``meta/tasks.parquet`` as a list indexed by task_index (empty when the file is absent)."""
    path = root / fmt.TASKS
    if not path.exists():
        return []
    try:
        table = pq.read_table(path)
    except (OSError, pa.ArrowException) as err:
        raise DatasetError(f"{path}: cannot read: {err}") from err
    names = table.column_names
    if "task" not in names:  # pandas keeps an unnamed index as __index_level_0__ (LeRobot's task strings)
        index = (table.schema.pandas_metadata or {}).get("index_columns") or []
        if index and isinstance(index[0], str) and index[0] in names:
            table = table.rename_columns(["task" if n == index[0] else n for n in names])
            names = table.column_names
    if "task_index" not in names or "task" not in names:
        raise DatasetError(f"{path}: needs columns 'task' and 'task_index' (it has {', '.join(names)})")
    rows = table.select(["task", "task_index"]).to_pylist()
    out: list[str | None] = [None] * len(rows)
    for row in rows:
        i, task = row["task_index"], row["task"]
        if not (isinstance(i, int) and 0 <= i < len(rows)) or not isinstance(task, str) or out[i] is not None:
            raise DatasetError(f"{path}: task_index must number the tasks 0..{len(rows) - 1}, each once")
        out[i] = task
    return [t for t in out if t is not None]


def holds_data(root: Path) -> bool:
    """Whether ``root`` holds a dataset's files (a ``data/`` folder, a manifest, any parquet file outside the
    staging folder): such a folder without a valid ``info.json`` is refused, never described anew, since
    a fresh description would come from the next episode and not from the data already there."""
    if any((root / p).exists() for p in ("data", fmt.EPISODES_DIR, fmt.LEGACY_EPISODES)):
        return True
    return any(fmt.STAGING not in p.relative_to(root).parts for p in root.rglob("*.parquet"))


def looks_like_dataset(root: Path) -> bool:
    """Whether ``root`` is meant as a dataset (has ``meta/info.json``, a manifest or a ``data/`` folder):
    such an input is opened as one, so that a damaged dataset fails as a dataset, not as 'no logs'."""
    return root.is_dir() and any((root / p).exists() for p in (fmt.INFO, fmt.EPISODES_DIR, fmt.LEGACY_EPISODES, "data"))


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
    """A normalised manifest row (:func:`read_manifest`), in any layout."""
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


def _span_problem(i: int, row: dict[str, Any], previous_end: int) -> str | None:
    """LeRobot's episode span: contiguous global frame indices, as long as the episode."""
    lo, hi = row.get("dataset_from_index"), row.get("dataset_to_index")
    if not (isinstance(lo, int) and isinstance(hi, int)) or lo != previous_end or hi - lo != row["length"]:
        return (
            f"'dataset_from_index'..'dataset_to_index' ({lo!r}..{hi!r}) should be {previous_end}.."
            f"{previous_end + row['length'] if isinstance(row['length'], int) else '?'} (contiguous, as long as "
            "the episode)"
        )
    for key in ("data/chunk_index", "data/file_index"):
        if not (isinstance(row.get(key), int) and row[key] >= 0):
            return f"'{key}' must be an integer >= 0, not {row.get(key)!r}"
    return None


def _check_columns(path: Path, table: pa.Table, schema: pa.Schema) -> None:
    missing = set(schema.names) - set(table.column_names)
    if missing:
        raise DatasetError(f"{path}: manifest lacks columns {sorted(missing)}")
    for field in schema:
        found = table.schema.field(field.name).type
        if found != field.type and not (pa.types.is_list(found) and pa.types.is_list(field.type)):
            raise DatasetError(f"{path}: manifest column {field.name!r} is {found}, expected {field.type}")


def check_manifest(root: Path, table: pa.Table) -> None:
    """A format-1 manifest: columns of the stored types, every row usable (see :func:`_row_problem`)."""
    path = root / fmt.LEGACY_EPISODES
    _check_columns(path, table, fmt.LEGACY_EPISODES_SCHEMA)
    for i, row in enumerate(table.select(fmt.LEGACY_EPISODES_SCHEMA.names).to_pylist()):
        problem = _row_problem(root, i, row)
        if problem:
            raise DatasetError(f"{path}: row {i}: {problem}")


LEROBOT_COLUMNS = (
    "episode_index", "tasks", "length", "data/chunk_index", "data/file_index", "dataset_from_index",
    "dataset_to_index",
)  # fmt: skip
"""What a LeRobot v3.0 episodes table must have for forgevla to read it."""


def episode_files(root: Path) -> list[Path]:
    """The episodes table's files, in LeRobot's order."""
    return sorted((root / fmt.EPISODES_DIR).glob("*/*.parquet"))


def read_manifest(root: Path, info: dict[str, Any]) -> list[dict[str, Any]]:
    """The episodes, verified, one normalised row each (empty when none is committed): forgevla's fields
    (``data_file``, source, segment, task, ...) and, in the v3.0 layouts, LeRobot's columns as stored.
    Another writer's dataset gets forgevla's fields made up: its folder as the source, a checksum of its
    metadata and episode, the first task of the episode."""
    layout = info["layout"]
    if layout == "legacy":
        path = root / fmt.LEGACY_EPISODES
        if not path.exists():
            return []
        table = _read_parquet(path)
        check_manifest(root, table)
        rows = table.to_pylist()
        return rows
    files = episode_files(root)
    if not files:
        return []
    path = files[0] if len(files) == 1 else root / fmt.EPISODES_DIR
    table = pa.concat_tables([_read_parquet(f) for f in files], promote_options="permissive")
    _check_columns(path, table, fmt.EPISODES_SCHEMA if layout == "v3" else _lerobot_schema())
    if table.num_rows and not (root / fmt.TASKS).exists():
        raise DatasetError(f"{root / fmt.TASKS}: missing, and the episodes table names the tasks of its episodes")
    tasks = read_tasks(root)
    rows = table.to_pylist()
    end = 0
    for i, row in enumerate(rows):
        named = [t for t in row.get("tasks") or [] if t not in tasks]
        if named:
            raise DatasetError(f"{path}: row {i}: episode {row.get('episode_index')!r} has task {named[0]!r}, "
                               f"which {root / fmt.TASKS} does not hold")  # fmt: skip
        if layout == "lerobot":
            row.update(_foreign_fields(root, info, row, tasks))
        try:
            row["data_file"] = fill_data_path(info["data_path"], row["data/chunk_index"], row["data/file_index"])
        except (TypeError, ValueError):
            row["data_file"] = None
        problem = _row_problem(root, i, row) or _span_problem(i, row, end) or _video_problem(root, info, row)
        if problem:
            raise DatasetError(f"{path}: row {i}: {problem}")
        end = row["dataset_to_index"]
    return rows


def _video_problem(root: Path, info: dict[str, Any], row: dict[str, Any]) -> str | None:
    """Where each video camera's frames of the episode are: its file (inside the dataset) and start time,
    kept in the row as ``video_file/<camera>`` and ``video_from/<camera>``."""
    for cam, c in info["cameras"].items():
        if not c.get("video"):
            continue
        key = fmt.IMAGE_PREFIX + cam
        chunk, file, start = (row.get(f"videos/{key}/{k}") for k in ("chunk_index", "file_index", "from_timestamp"))
        if not (isinstance(chunk, int) and isinstance(file, int) and chunk >= 0 and file >= 0):
            return f"'videos/{key}/chunk_index' and 'file_index' must be integers >= 0, not {chunk!r}, {file!r}"
        if not (isinstance(start, float | int) and math.isfinite(start) and start >= 0):
            return f"'videos/{key}/from_timestamp' must be a finite number >= 0, not {start!r}"
        rel = info["video_path"].format(video_key=key, chunk_index=chunk, file_index=file)
        try:
            data_path(root, rel)
        except ValueError as err:
            return f"video file {err}"
        row[f"video_file/{cam}"], row[f"video_from/{cam}"] = rel, float(start)
    return None


def _lerobot_schema() -> pa.Schema:
    return pa.schema([fmt.EPISODES_SCHEMA.field(n) for n in LEROBOT_COLUMNS])


def _foreign_fields(root: Path, info: dict[str, Any], row: dict[str, Any], tasks: list[str]) -> dict[str, Any]:
    """forgevla's fields of another writer's episode. Its ``source_sha256`` names the episode by its folder
    and index only, a stand-in until its content is read: ``forgevla ingest`` records the content's
    checksum (:func:`~forgevla_cli.dataset.verify.episode_sha256`) instead."""
    import hashlib

    instructions = [t for t in tasks if t != fmt.NO_TASK]
    names = row.get("tasks") or []
    task = names[0] if names and isinstance(names[0], str) and names[0] != fmt.NO_TASK else None
    fps = float(info.get("fps") or 0.0)
    stored = row.get("length")
    length = stored if isinstance(stored, int) else 1
    span = round((length - 1) / fps * 1e9) if fps > 0 else 0
    return {
        "source": str(root),
        "source_sha256": hashlib.sha256(f"lerobot-episode:{root}:{row.get('episode_index')}".encode()).hexdigest(),
        "segment": f"episode-{row.get('episode_index')}",
        "start_ns": 0,
        "end_ns": span,
        "task": task,
        "task_index": instructions.index(task) if task in instructions else -1,
        "task_confidence": None,
    }


def _read_parquet(path: Path) -> pa.Table:
    try:
        return pq.read_table(path)
    except (OSError, pa.ArrowException) as err:
        raise DatasetError(f"{path}: cannot read manifest: {err}") from err
