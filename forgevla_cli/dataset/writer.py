"""Append episodes to a dataset folder, each atomically, resumable after a crash.

Data files are written to a temp name and renamed into place; the manifest (``meta/episodes.parquet``)
is rewritten last, so a crash leaves the dataset exactly as it was before the interrupted source. A
re-run skips every source whose checksum the manifest already holds.
"""

from __future__ import annotations

import fcntl
import json
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pyarrow as pa
import pyarrow.parquet as pq

from forgevla_cli.dataset import format as fmt
from forgevla_cli.errors import DatasetError


class EpisodeLike:
    """What the writer needs of an episode (``forgevla_cli.logs.episode.Episode`` has it)."""

    images: dict[str, list[bytes]]
    codecs: dict[str, str]
    image_shapes: dict[str, tuple[int, int]]
    actions: npt.NDArray[np.float32]
    states: npt.NDArray[np.float32] | None
    timestamps: npt.NDArray[np.int64]
    segment: str
    task: str | None


def _fixed_list(values: npt.NDArray[np.float32]) -> pa.FixedSizeListArray:
    flat = pa.array(np.ascontiguousarray(values, dtype=np.float32).ravel(), type=pa.float32())
    return pa.FixedSizeListArray.from_arrays(flat, values.shape[1])


def write_parquet_atomic(path: Path, table: pa.Table, row_group: int = fmt.ROW_GROUP) -> None:
    """Write ``table`` beside ``path`` under a temp name, fsync, and rename it into place."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        codecs = {n: "none" if n.startswith(fmt.IMAGE_PREFIX) else "zstd" for n in table.column_names}
        pq.write_table(table, tmp, row_group_size=row_group, compression=codecs, use_dictionary=False)
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    fmt.fsync_dir(path.parent)


def read_info(root: Path) -> dict[str, Any]:
    """``meta/info.json`` of a dataset, validated for format name and version."""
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
    return info


def read_manifest(root: Path) -> pa.Table:
    """The episodes table (empty when no episode has been committed)."""
    path = root / fmt.EPISODES
    if not path.exists():
        return fmt.EPISODES_SCHEMA.empty_table()
    try:
        table = pq.read_table(path)
    except (OSError, pa.ArrowException) as err:
        raise DatasetError(f"{path}: cannot read manifest: {err}") from err
    missing = set(fmt.EPISODES_SCHEMA.names) - set(table.column_names)
    if missing:
        raise DatasetError(f"{path}: manifest lacks columns {sorted(missing)}")
    return table


class DatasetWriter:
    """Adds episodes to ``root`` (created when missing); holds an exclusive lock while open."""

    def __init__(self, root: Path, options: dict[str, Any], fps: float | None = None) -> None:
        self.root = root
        if root.exists() and not root.is_dir():
            raise DatasetError(f"{root}: exists and is not a folder")
        (root / "meta").mkdir(parents=True, exist_ok=True)
        self._lock = open(root / fmt.LOCK, "a+")  # noqa: SIM115 - held for the writer's lifetime
        try:
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError as err:
            self._lock.close()
            raise DatasetError(f"{root}: another forgevla process is writing this dataset") from err
        self.info: dict[str, Any] | None = read_info(root) if (root / fmt.INFO).exists() else None
        if self.info is not None and self.info.get("ingest") != options:
            self.close()
            raise DatasetError(
                f"{root}: was written with other ingest options "
                f"({_diff(self.info.get('ingest') or {}, options)}); use another --out"
            )
        self.options = options
        self.fps = fps
        self._rows: list[dict[str, Any]] = read_manifest(root).to_pylist()
        self._sources = {(r["source_sha256"]) for r in self._rows}

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if not self._lock.closed:
            fcntl.flock(self._lock, fcntl.LOCK_UN)
            self._lock.close()

    @property
    def num_episodes(self) -> int:
        return len(self._rows)

    @property
    def sources(self) -> frozenset[str]:
        """Checksums of every committed source."""
        return frozenset(self._sources)

    def has_source(self, sha256: str) -> bool:
        """Whether a source with this checksum is already committed (so a re-run skips it)."""
        return sha256 in self._sources

    def _features(self, ep: EpisodeLike, fps: float) -> dict[str, Any]:
        cameras = {
            cam: {"height": ep.image_shapes[cam][0], "width": ep.image_shapes[cam][1], "codec": ep.codecs[cam]}
            for cam in ep.images
        }
        state_dim = None if ep.states is None else int(ep.states.shape[1])
        features: dict[str, Any] = {
            "timestamp": {"dtype": "int64", "shape": [1], "unit": "ns"},
        }
        for cam, c in cameras.items():
            features[fmt.IMAGE_PREFIX + cam] = {
                "dtype": "image",
                "shape": [c["height"], c["width"], 3],
                "codec": c["codec"],
            }
        if state_dim is not None:
            features[fmt.STATE] = {"dtype": "float32", "shape": [state_dim]}
        features[fmt.ACTION] = {"dtype": "float32", "shape": [int(ep.actions.shape[1])]}
        return {
            "format": fmt.FORMAT_NAME,
            "format_version": fmt.FORMAT_VERSION,
            "codebase_version": "v3.0",
            "fps": fps,
            "cameras": cameras,
            "action_dim": int(ep.actions.shape[1]),
            "state_dim": state_dim,
            "features": features,
            "chunks_size": fmt.CHUNK_SIZE,
            "data_path": fmt.DATA_PATH,
            "instructions": None,
            "ingest": self.options,
        }

    def _check(self, source: str, ep: EpisodeLike) -> None:
        assert self.info is not None
        cams = self.info["cameras"]
        if sorted(ep.images) != sorted(cams):
            raise DatasetError(f"{source}: cameras {sorted(ep.images)} differ from the dataset's {sorted(cams)}")
        for cam, c in cams.items():
            h, w = ep.image_shapes[cam]
            if (h, w) != (c["height"], c["width"]):
                raise DatasetError(
                    f"{source}: camera {cam} is {w}x{h}, the dataset's is {c['width']}x{c['height']} (use --image-size)"
                )
        if ep.actions.shape[1] != self.info["action_dim"]:
            raise DatasetError(
                f"{source}: action dimension {ep.actions.shape[1]} differs from the dataset's {self.info['action_dim']}"
            )
        state_dim = None if ep.states is None else ep.states.shape[1]
        if state_dim != self.info["state_dim"]:
            raise DatasetError(
                f"{source}: state dimension {state_dim} differs from the dataset's {self.info['state_dim']}"
            )

    def add_source(self, source: str, sha256: str, episodes: Sequence[EpisodeLike]) -> list[int]:
        """Commit every episode of one source (all or none); returns their indices."""
        if not episodes:
            return []
        info_changed = False
        if self.info is None:
            stamps = episodes[0].timestamps
            fps = self.fps or (float(1e9 / np.median(np.diff(stamps))) if stamps.size > 1 else 0.0)
            self.info = self._features(episodes[0], round(fps, 3))
            info_changed = True
        for ep in episodes:
            self._check(source, ep)
        instructions: list[str] = list(self.info.get("instructions") or [])
        new_rows = []
        for k, ep in enumerate(episodes):
            index = len(self._rows) + k
            rel = fmt.data_file(index)
            write_parquet_atomic(self.root / rel, self._table(index, ep))
            task_index = -1
            if ep.task is not None:
                if ep.task not in instructions:
                    instructions.append(ep.task)
                    info_changed = True
                task_index = instructions.index(ep.task)
            new_rows.append(
                {
                    "episode_index": index,
                    "length": int(ep.timestamps.size),
                    "data_file": rel,
                    "source": source,
                    "source_sha256": sha256,
                    "segment": ep.segment,
                    "start_ns": int(ep.timestamps[0]),
                    "end_ns": int(ep.timestamps[-1]),
                    "task": ep.task,
                    "task_index": task_index,
                    "task_confidence": 1.0 if ep.task is not None else None,
                }
            )
        if info_changed:
            self.info["instructions"] = instructions or None
            fmt.atomic_write_json(self.root / fmt.INFO, self.info)
        rows = self._rows + new_rows
        write_parquet_atomic(self.root / fmt.EPISODES, pa.Table.from_pylist(rows, schema=fmt.EPISODES_SCHEMA))
        self._rows = rows
        self._sources.add(sha256)
        return [r["episode_index"] for r in new_rows]

    def _table(self, index: int, ep: EpisodeLike) -> pa.Table:
        assert self.info is not None
        n = int(ep.timestamps.size)
        cameras = list(self.info["cameras"])
        schema = fmt.sample_schema(cameras, self.info["action_dim"], self.info["state_dim"])
        columns: list[Any] = [
            pa.array(np.full(n, index, dtype=np.int64)),
            pa.array(np.arange(n, dtype=np.int64)),
            pa.array(ep.timestamps.astype(np.int64)),
        ]
        columns += [pa.array(ep.images[cam], type=pa.binary()) for cam in cameras]
        if ep.states is not None:
            columns.append(_fixed_list(ep.states))
        columns.append(_fixed_list(ep.actions))
        return pa.Table.from_arrays(columns, schema=schema)


def _diff(old: dict[str, Any], new: dict[str, Any]) -> str:
    keys = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
    return ", ".join(f"{k}: {old.get(k)!r} vs {new.get(k)!r}" for k in keys) or "format"
