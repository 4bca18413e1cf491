"""Append episodes to a dataset folder, each atomically, resumable after a crash.

Data files are written to a temp name and renamed into place; the manifest (``meta/episodes.parquet``)
is rewritten last, so a crash leaves the dataset exactly as it was before the interrupted source. A
re-run skips every source whose checksum the manifest already holds.
"""

from __future__ import annotations

import fcntl
import os
import shutil
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, Protocol

import numpy as np
import numpy.typing as npt
import pyarrow as pa
import pyarrow.parquet as pq

from forgevla_cli.dataset import format as fmt
from forgevla_cli.dataset.meta import holds_data, read_info, read_manifest
from forgevla_cli.errors import DatasetError, ForgevlaError
from forgevla_cli.fsutil import (
    atomic_write_json,
    file_mode,
    fsync_dir,
    link_or_copy,
    missing_top,
    open_lock,
    remove_empty_folders,
    remove_leftovers,
    temp_beside,
)

if TYPE_CHECKING:
    from forgevla_cli.dataset.reader import Dataset


class EpisodeLike(Protocol):
    """What the writer needs of an episode (``forgevla_cli.logs.episode.Episode`` has it)."""

    images: dict[str, list[bytes]]
    codecs: dict[str, str]
    image_shapes: dict[str, tuple[int, int]]
    actions: npt.NDArray[np.float32]
    states: npt.NDArray[np.float32] | None
    timestamps: npt.NDArray[np.int64]
    segment: str
    task: str | None


@dataclass(frozen=True)
class StagedEpisode:
    """An episode's data file written under a staging name, with what the manifest and checks need."""

    path: Path
    length: int
    segment: str
    start_ns: int
    end_ns: int
    task: str | None
    cameras: dict[str, dict[str, Any]]
    action_dim: int
    state_dim: int | None
    fps: float
    task_confidence: float | None = None


def stage_episode(staging: Path, ep: EpisodeLike) -> StagedEpisode:
    """Write one episode's data file into ``staging`` (any process may do this; the writer commits it).

    Data files hold no episode index: the manifest row that points at a file says which episode it is.
    """
    n = int(ep.timestamps.size)
    cameras = list(ep.images)
    state_dim = None if ep.states is None else int(ep.states.shape[1])
    schema = fmt.sample_schema(cameras, int(ep.actions.shape[1]), state_dim)
    columns: list[Any] = [pa.array(np.arange(n, dtype=np.int64)), pa.array(ep.timestamps.astype(np.int64))]
    columns += [pa.array(ep.images[cam], type=pa.binary()) for cam in cameras]
    if ep.states is not None:
        columns.append(_fixed_list(ep.states))
    columns.append(_fixed_list(ep.actions))
    staging.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix="episode-", suffix=".parquet", dir=staging)
    os.fchmod(fd, file_mode())
    os.close(fd)
    path = Path(tmp)
    try:
        write_parquet(path, pa.Table.from_arrays(columns, schema=schema))
    except BaseException:
        path.unlink(missing_ok=True)
        raise
    stamps = ep.timestamps
    fps = float(1e9 / np.median(np.diff(stamps))) if stamps.size > 1 else 0.0
    return StagedEpisode(
        path=path,
        length=n,
        segment=ep.segment,
        start_ns=int(stamps[0]),
        end_ns=int(stamps[-1]),
        task=ep.task,
        cameras={
            c: {"height": ep.image_shapes[c][0], "width": ep.image_shapes[c][1], "codec": ep.codecs[c]} for c in cameras
        },
        action_dim=int(ep.actions.shape[1]),
        state_dim=state_dim,
        fps=round(fps, 3),
    )


def _fixed_list(values: npt.NDArray[np.float32]) -> pa.FixedSizeListArray:
    flat = pa.array(np.ascontiguousarray(values, dtype=np.float32).ravel(), type=pa.float32())
    return pa.FixedSizeListArray.from_arrays(flat, values.shape[1])


def stage_existing(ds: Dataset, row: dict[str, Any], staging: Path) -> StagedEpisode:
    """An episode of another dataset (its manifest row), staged for this one without rewriting its data file."""
    info = ds.info
    staging.mkdir(parents=True, exist_ok=True)
    return StagedEpisode(
        path=link_or_copy(ds.data_path(row), staging),
        length=int(row["length"]),
        segment=row["segment"],
        start_ns=int(row["start_ns"]),
        end_ns=int(row["end_ns"]),
        task=None,
        cameras=info["cameras"],
        action_dim=int(info["action_dim"]),
        state_dim=info["state_dim"],
        fps=float(info.get("fps") or 0.0),
    )


def write_parquet(path: Path, table: pa.Table, row_group: int = fmt.ROW_GROUP) -> None:
    """Write ``table`` to ``path`` and fsync it (images uncompressed: they are JPEG/PNG already)."""
    codecs = {n: "none" if n.startswith(fmt.IMAGE_PREFIX) else "zstd" for n in table.column_names}
    pq.write_table(table, path, row_group_size=row_group, compression=codecs, use_dictionary=False)
    with open(path, "rb") as f:
        os.fsync(f.fileno())


def write_parquet_atomic(path: Path, table: pa.Table, row_group: int = fmt.ROW_GROUP) -> None:
    """Write ``table`` beside ``path`` under a temp name, fsync, and rename it into place."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = temp_beside(path)  # locked until renamed: no cleaner takes it meanwhile
    try:
        write_parquet(tmp, table, row_group)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    finally:
        os.close(fd)
    fsync_dir(path.parent)


class DatasetWriter:
    """Adds episodes to ``root`` (created when missing); holds an exclusive lock while open, and leaves
    neither the lock file nor the staging folder behind when closed.

    Episodes are staged (:func:`stage_episode`, in any process) under :attr:`staging`, then committed
    per source with :meth:`commit`: files are renamed into place and the manifest is rewritten last.
    """

    def __init__(
        self, root: Path, fingerprint: dict[str, Any], fps: float | None = None, instructions: list[str] | None = None
    ) -> None:
        """``fingerprint``: the job's options that shape the data (kept as ``ingest`` in info.json; an existing
        dataset must have the same). ``instructions`` fixes the instruction list (triplets: the
        classifier's), else tasks are added as seen."""
        self.root = root
        self.staging = root / fmt.STAGING
        self._created = _missing_top(root / "meta")
        try:
            self._lock = _acquire_lock(root)
        except BaseException:
            if self._created is not None:
                remove_empty_folders(self._created)
            raise
        try:
            self.info: dict[str, Any] | None = _existing_info(root)
            _check_compatible(root, self.info, fingerprint, instructions)
            self._rows: list[dict[str, Any]] = read_manifest(root).to_pylist()
        except BaseException:
            self.close()
            raise
        self.fingerprint = fingerprint
        self.fps = fps
        self.fixed_instructions = list(instructions) if instructions is not None else None
        # leftovers of a killed run: staged episodes and half-written metadata and report temp files
        shutil.rmtree(self.staging, ignore_errors=True)
        remove_leftovers(root / "meta")
        remove_leftovers(root)
        self._sources = {r["source_sha256"] for r in self._rows}

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Release the lock and remove what this run leaves no use for: the staging folder, the lock file, and
        the folders it created when nothing was committed into them (a refused run leaves no trace)."""
        if self._lock.closed:
            return
        shutil.rmtree(self.staging, ignore_errors=True)
        (self.root / fmt.LOCK).unlink(missing_ok=True)  # still ours: the lock is held until the next line
        fcntl.flock(self._lock, fcntl.LOCK_UN)
        self._lock.close()
        if self._created is not None:
            remove_empty_folders(self._created)

    @property
    def sources(self) -> frozenset[str]:
        """Checksums of every committed source."""
        return frozenset(self._sources)

    def has_source(self, sha256: str) -> bool:
        """Whether a source with this checksum is already committed (so a re-run skips it)."""
        return sha256 in self._sources

    def _new_info(self, ep: StagedEpisode) -> dict[str, Any]:
        features: dict[str, Any] = {"timestamp": {"dtype": "int64", "shape": [1], "unit": "ns"}}
        for cam, c in ep.cameras.items():
            features[fmt.IMAGE_PREFIX + cam] = {
                "dtype": "image",
                "shape": [c["height"], c["width"], 3],
                "codec": c["codec"],
            }
        if ep.state_dim is not None:
            features[fmt.STATE] = {"dtype": "float32", "shape": [ep.state_dim]}
        features[fmt.ACTION] = {"dtype": "float32", "shape": [ep.action_dim]}
        return {
            "format": fmt.FORMAT_NAME,
            "format_version": fmt.FORMAT_VERSION,
            "codebase_version": "v3.0",
            "fps": self.fps or ep.fps,
            "cameras": ep.cameras,
            "action_dim": ep.action_dim,
            "state_dim": ep.state_dim,
            "features": features,
            "chunks_size": fmt.CHUNK_SIZE,
            "data_path": fmt.DATA_PATH,
            "instructions": self.fixed_instructions,
            "ingest": self.fingerprint,
        }

    @staticmethod
    def _check(info: dict[str, Any], source: str, ep: StagedEpisode) -> None:
        cams = info["cameras"]
        if sorted(ep.cameras) != sorted(cams):
            raise DatasetError(f"{source}: cameras {sorted(ep.cameras)} differ from the dataset's {sorted(cams)}")
        for cam, c in cams.items():
            mine = ep.cameras[cam]
            if (mine["height"], mine["width"]) != (c["height"], c["width"]):
                raise DatasetError(
                    f"{source}: camera {cam} is {mine['width']}x{mine['height']}, the dataset's is "
                    f"{c['width']}x{c['height']} (use --image-size)"
                )
        if ep.action_dim != info["action_dim"]:
            raise DatasetError(
                f"{source}: action dimension {ep.action_dim} differs from the dataset's {info['action_dim']}"
            )
        if ep.state_dim != info["state_dim"]:
            raise DatasetError(
                f"{source}: state dimension {ep.state_dim} differs from the dataset's {info['state_dim']}"
            )

    def commit(self, source: str, sha256: str, staged: Sequence[StagedEpisode]) -> list[int]:
        """Move one source's staged episodes into place and record them in the manifest (all or none)."""
        (result,) = self.commit_many([(source, sha256, staged)])
        if isinstance(result, DatasetError):
            raise result
        return result

    def commit_many(self, batch: Sequence[tuple[str, str, Sequence[StagedEpisode]]]) -> list[list[int] | DatasetError]:
        """Commit several sources with one manifest write; each source is all or none.

        Returns, per source, its episode indices or the :class:`DatasetError` that kept it out (its
        staged files are removed).
        """
        info = self.info
        info_changed = False
        instructions: list[str] = list((info or {}).get("instructions") or [])
        rows = list(self._rows)
        shas: list[str] = []
        folders: set[Path] = set()
        results: list[list[int] | DatasetError] = []
        for source, sha256, staged in batch:
            candidate = info if info is not None or not staged else self._new_info(staged[0])
            try:
                for ep in staged:
                    assert candidate is not None
                    self._check(candidate, source, ep)
                    if self.fixed_instructions is not None and ep.task not in self.fixed_instructions:
                        raise DatasetError(f"{source}: task {ep.task!r} is not in the dataset's instruction list")
            except DatasetError as err:
                for ep in staged:
                    ep.path.unlink(missing_ok=True)
                results.append(err)
                continue
            if candidate is not info:
                assert candidate is not None
                info, info_changed = candidate, True
                instructions = list(candidate.get("instructions") or [])
                # described before any data file lands: a crash in between leaves an empty dataset, never
                # data files without the info.json that describes them (which is refused)
                atomic_write_json(self.root / fmt.INFO, candidate)
            indices = []
            for ep in staged:
                index = len(rows)
                rel = fmt.data_file(index)
                target = self.root / rel
                target.parent.mkdir(parents=True, exist_ok=True)
                os.replace(ep.path, target)
                folders.add(target.parent)
                task_index = -1
                if ep.task is not None:
                    if ep.task not in instructions:
                        instructions.append(ep.task)
                        info_changed = True
                    task_index = instructions.index(ep.task)
                rows.append(
                    {
                        "episode_index": index,
                        "length": ep.length,
                        "data_file": rel,
                        "source": source,
                        "source_sha256": sha256,
                        "segment": ep.segment,
                        "start_ns": ep.start_ns,
                        "end_ns": ep.end_ns,
                        "task": ep.task,
                        "task_index": task_index,
                        "task_confidence": (
                            ep.task_confidence if ep.task_confidence is not None else 1.0 if ep.task else None
                        ),
                    }
                )
                indices.append(index)
            results.append(indices)
            shas.append(sha256)
        if len(rows) == len(self._rows):
            return results
        for folder in folders:
            fsync_dir(folder)
        assert info is not None
        if info_changed:
            info["instructions"] = instructions or None
            atomic_write_json(self.root / fmt.INFO, info)
        write_parquet_atomic(self.root / fmt.EPISODES, pa.Table.from_pylist(rows, schema=fmt.EPISODES_SCHEMA))
        self.info = info
        self._rows = rows
        self._sources.update(shas)
        return results


def _diff(old: dict[str, Any], new: dict[str, Any]) -> str:
    keys = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
    return ", ".join(f"{k}: {old.get(k)!r} vs {new.get(k)!r}" for k in keys) or "format"


def _missing_top(folder: Path) -> Path | None:
    try:
        return missing_top(folder)
    except ForgevlaError as err:
        raise DatasetError(str(err)) from err


def _acquire_lock(root: Path) -> IO[str]:
    """An exclusive flock on ``meta/.lock`` (released by the kernel if the process dies; removed by
    :meth:`DatasetWriter.close` while still held, see :func:`~forgevla_cli.fsutil.open_lock`)."""
    try:
        (root / "meta").mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise DatasetError(f"{root}: cannot create the dataset folder: {err.strerror or err}") from err
    lock = open_lock(root / fmt.LOCK)
    if lock is None:
        raise DatasetError(f"{root}: another forgevla process is writing this dataset")
    return lock


def _existing_info(root: Path) -> dict[str, Any] | None:
    """The dataset's verified info.json; None for a folder that holds no data yet.

    A folder with data but no info.json is refused: writing a fresh one would describe the next episode,
    not the frames and dimensions already stored."""
    if (root / fmt.INFO).exists():
        return read_info(root)
    if holds_data(root):
        raise DatasetError(
            f"{root}: holds dataset files but no {fmt.INFO}; refused (restore it, or write to another folder)"
        )
    return None


def _check_compatible(
    root: Path, info: dict[str, Any] | None, fingerprint: dict[str, Any], instructions: list[str] | None
) -> None:
    """An existing dataset takes only episodes made the same way (same options, same instruction list)."""
    if info is None:
        return
    if info.get("ingest") != fingerprint:
        raise DatasetError(
            f"{root}: was written with other ingest options "
            f"({_diff(info.get('ingest') or {}, fingerprint)}); use another --out"
        )
    if instructions is not None and info.get("instructions") != instructions:
        raise DatasetError(f"{root}: holds another instruction list than this job's; use another --out")
