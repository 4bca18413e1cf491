"""Append episodes to a dataset folder (a LeRobot v3.0 dataset, see :mod:`forgevla_cli.dataset.format`),
each source atomically, resumable after a crash.

Workers stage an episode's frames before its index is known; the commit writes its data file (with
LeRobot's index columns) under a temp name and renames it into place, then rewrites the manifest (the
episodes table), which is the commit; ``stats.json`` and the totals in ``info.json`` follow, and are
repaired from the manifest when a writer opens a dataset a crash left behind. A re-run skips every
source whose checksum the manifest already holds.
"""

from __future__ import annotations

import fcntl
import os
import shutil
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt
import pyarrow as pa
import pyarrow.parquet as pq

from forgevla_cli.dataset import format as fmt
from forgevla_cli.dataset.episode import Episode
from forgevla_cli.dataset.meta import holds_data, read_info, read_manifest, read_tasks
from forgevla_cli.dataset.verify import finite_problem, timestamps_problem
from forgevla_cli.errors import DatasetError, ForgevlaError
from forgevla_cli.fsutil import (
    atomic_write_json,
    file_mode,
    fsync_dir,
    missing_top,
    open_lock,
    remove_empty_folders,
    remove_leftovers,
    temp_beside,
    write_failure,
)

if TYPE_CHECKING:
    from forgevla_cli.dataset.reader import Dataset, EpisodeRecord


@dataclass(frozen=True)
class StagedEpisode:
    """An episode's frames written under a staging name, with what the manifest and checks need."""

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
    stats: dict[str, dict[str, Any]] = field(default_factory=dict)


FPS_TOLERANCE = 0.05
"""How far an episode's median frame rate may be from the dataset's fps (a log's jitter)."""
IMAGE_STAT_FRAMES = 8
"""Frames per episode and camera whose pixels go into the image statistics (evenly spaced; LeRobot too
samples an episode's frames for them)."""


def vector_stats(values: npt.NDArray[Any]) -> dict[str, Any]:
    """LeRobot's per-feature statistics of a T x D array: min, max, mean, std (each D), count ([T])."""
    v = np.asarray(values, dtype=np.float64)
    return {
        "min": v.min(0).tolist(),
        "max": v.max(0).tolist(),
        "mean": v.mean(0).tolist(),
        "std": v.std(0).tolist(),
        "count": [int(v.shape[0])],
    }


def image_stats(frames: list[bytes]) -> dict[str, Any]:
    """Per-channel statistics of a few of the frames, in [0, 1] and shaped 3 x 1 x 1 as LeRobot's (a frame
    that does not decode cleanly is a :class:`DatasetError` naming it; libjpeg's warnings are captured)."""
    from forgevla_cli.imaging import DecodeError, decode_image, strictly

    picks = np.unique(np.linspace(0, len(frames) - 1, min(IMAGE_STAT_FRAMES, len(frames))).round().astype(int))
    decoded = []
    for i in picks:
        try:
            decoded.append(strictly(decode_image, frames[i]).reshape(-1, 3))
        except DecodeError as err:
            raise DatasetError(f"frame {i}: {err}") from err
    pixels = np.concatenate(decoded).astype(np.float64) / 255.0
    out = vector_stats(pixels)
    shaped = {k: [[[x]] for x in out[k]] for k in ("min", "max", "mean", "std")}
    return {**shaped, "count": [len(picks)]}


def episode_problem(ep: Episode) -> str | None:
    """What no file may hold, whatever the episode came from: frame times that go back, non-finite states
    or actions, arrays of other lengths than the episode."""
    n = int(ep.timestamps.size)
    lengths = [ep.actions.shape[0], *(() if ep.states is None else (ep.states.shape[0],))]
    lengths += [len(frames) for frames in ep.images.values()]
    if n == 0 or any(k != n for k in lengths):
        return f"{n} frame times but {lengths} actions, states and frames"
    return (
        timestamps_problem(ep.timestamps)
        or finite_problem(fmt.ACTION, ep.actions)
        or (None if ep.states is None else finite_problem(fmt.STATE, ep.states))
    )


def stage_episode(staging: Path, ep: Episode, where: str | None = None) -> StagedEpisode:
    """Write one episode's frames into ``staging`` (any process may do this; the writer commits it), and
    its statistics (the decoding for the image statistics runs here, in the worker). An episode that fails
    :func:`episode_problem` is a :class:`DatasetError` beginning with ``where`` (the file and the episode;
    its segment when not given), and nothing is written."""
    where = where or f"episode {ep.segment or '0'}"
    problem = episode_problem(ep)
    if problem:
        raise DatasetError(f"{where}: {problem}")
    n = int(ep.timestamps.size)
    cameras = list(ep.images)
    state_dim = None if ep.states is None else int(ep.states.shape[1])
    schema = fmt.staged_schema(cameras, int(ep.actions.shape[1]), state_dim)
    columns: list[Any] = [pa.array(np.arange(n, dtype=np.int64)), pa.array(ep.timestamps.astype(np.int64))]
    columns += [pa.array(ep.images[cam], type=pa.binary()) for cam in cameras]
    try:
        stats = {fmt.IMAGE_PREFIX + cam: image_stats(ep.images[cam]) for cam in cameras}
    except DatasetError as err:
        raise DatasetError(f"{where}: {err}") from err
    if ep.states is not None:
        columns.append(_fixed_list(ep.states))
        stats[fmt.STATE] = vector_stats(ep.states)
    columns.append(_fixed_list(ep.actions))
    stats[fmt.ACTION] = vector_stats(ep.actions)
    staging.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix="episode-", suffix=".parquet", dir=staging)
    os.fchmod(fd, file_mode())
    os.close(fd)
    path = Path(tmp)
    try:  # no fsync: a staged file a crash cuts short is thrown away; the commit's copy is synced
        write_parquet(path, pa.Table.from_arrays(columns, schema=schema), fsync=False)
    except BaseException:
        path.unlink(missing_ok=True)
        raise
    stamps = ep.timestamps
    step = float(np.median(np.diff(stamps))) if stamps.size > 1 else 0.0
    fps = 1e9 / step if step > 0 else 0.0  # frames of one instant say nothing of the rate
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
        stats=stats,
    )


def _fixed_list(values: npt.NDArray[np.float32]) -> pa.FixedSizeListArray:
    flat = pa.array(np.ascontiguousarray(values, dtype=np.float32).ravel(), type=pa.float32())
    return pa.FixedSizeListArray.from_arrays(flat, values.shape[1])


def stage_existing(ds: Dataset, ep: EpisodeRecord, staging: Path, task: str | None = None) -> StagedEpisode:
    """An episode of another dataset staged for this one (its frames as stored, not re-encoded): its data
    file is written anew, with this dataset's episode and task indices."""
    cams = ds.info["cameras"]
    stored = Episode(
        ep.encoded_images,
        {c: ds.codec(c, frames) for c, frames in ep.encoded_images.items()},
        {c: (cams[c]["height"], cams[c]["width"]) for c in ep.encoded_images},
        ep.actions,
        ep.states,
        ep.timestamps,
        ep.segment,
        task,
    )
    staged = stage_episode(staging, stored, f"{ds.root}: episode {ep.index}")
    if ds.fps > 0 and staged.fps > 0 and abs(staged.fps / ds.fps - 1) > FPS_TOLERANCE:
        staged.path.unlink(missing_ok=True)
        raise DatasetError(
            f"{ep.path}: episode {ep.index}: its frame times say {staged.fps:g} frames/s, "
            f"{ds.root / fmt.INFO} declares fps {ds.fps:g}"
        )
    fps = ds.fps or staged.fps
    return StagedEpisode(**{**staged.__dict__, "fps": fps})


def write_parquet(path: Path, table: pa.Table, row_group: int = fmt.ROW_GROUP, fsync: bool = True) -> None:
    """Write ``table`` to ``path`` and fsync it (images uncompressed: they are JPEG/PNG already)."""
    codecs = {n: "none" if n.startswith(fmt.IMAGE_PREFIX) else "zstd" for n in table.column_names}
    try:
        pq.write_table(table, path, row_group_size=row_group, compression=codecs, use_dictionary=False)
        if fsync:
            with open(path, "rb") as f:
                os.fsync(f.fileno())
    except OSError as err:  # pyarrow's names no file: a full disk is one line naming the one written
        raise write_failure(path, err) from err


def write_parquet_atomic(
    path: Path, table: pa.Table, row_group: int = fmt.ROW_GROUP, fsync_folder: bool = True
) -> None:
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
    if fsync_folder:
        fsync_dir(path.parent)


class DatasetWriter:
    """Adds episodes to ``root`` (created when missing); holds an exclusive lock while open, and leaves
    neither the lock file nor the staging folder behind when closed.

    Episodes are staged (:func:`stage_episode`, in any process) under :attr:`staging`, then committed
    per source with :meth:`commit`: data files are written into place and the manifest is rewritten last.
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
            self._rows: list[dict[str, Any]] = read_manifest(root, self.info) if self.info else []
            self._tasks_on_disk: list[str] = read_tasks(root) if self.info else []
            self._tasks: list[str] = self._tasks_on_disk if self.info else list(instructions or [])
        except BaseException:
            self.close()
            raise
        self.fingerprint = fingerprint
        self.fps = fps
        self.fixed_instructions = list(instructions) if instructions is not None else None
        # leftovers of a killed run: staged episodes, half-written metadata and report temp files, data
        # files no manifest row names, and metadata the manifest is ahead of
        shutil.rmtree(self.staging, ignore_errors=True)
        for folder in [root, root / "meta", *root.glob("meta/episodes/chunk-*"), *root.glob("data/chunk-*")]:
            remove_leftovers(folder)
        self._remove_orphans()
        stale = self.info is not None and (
            self.info.get("total_frames") != _total(self._rows) or not (root / fmt.STATS).exists()
        )
        if self.info is not None and self._rows and stale:
            self._write_meta(self.info)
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

    def _remove_orphans(self) -> None:
        """Data files past the manifest (renamed into place by a run killed before its commit): LeRobot
        reads every file under ``data/``, so none may stay."""
        data = self.root / "data"
        if not data.is_dir():
            return
        named = {r["data_file"] for r in self._rows}
        for path in sorted(data.glob("chunk-*/file-*.parquet")):
            if path.relative_to(self.root).as_posix() not in named:
                path.unlink()

    def _new_info(self, ep: StagedEpisode) -> dict[str, Any]:
        fps = self.fps or ep.fps
        if fps and not fmt.MIN_FPS <= fps <= fmt.MAX_FPS:
            raise DatasetError(
                f"{self.root}: a frame rate of {fps:g} per second is outside {fmt.MIN_FPS:g}..{fmt.MAX_FPS:g} "
                "(give --rate)"
            )
        return {
            "codebase_version": fmt.CODEBASE_VERSION,
            "robot_type": None,
            "total_episodes": 0,
            "total_frames": 0,
            "total_tasks": 0,
            "chunks_size": fmt.CHUNK_SIZE,
            "data_files_size_in_mb": 100,
            "video_files_size_in_mb": 500,
            "fps": int(fps) if float(fps).is_integer() else fps,
            "splits": {},
            "data_path": fmt.DATA_PATH,
            "video_path": None,
            "features": fmt.features(ep.cameras, ep.action_dim, ep.state_dim),
            "format": fmt.FORMAT_NAME,
            "format_version": fmt.FORMAT_VERSION,
            "cameras": ep.cameras,
            "action_dim": ep.action_dim,
            "state_dim": ep.state_dim,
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
        fps = float(info.get("fps") or 0.0)
        if fps > 0 and ep.fps > 0 and abs(ep.fps / fps - 1) > FPS_TOLERANCE:
            raise DatasetError(
                f"{source}: {ep.fps:g} frames/s, the dataset's are {fps:g} (LeRobot's timestamps are "
                "frame_index / fps: ingest at one --rate)"
            )

    def check(self, source: str, staged: Sequence[StagedEpisode], first: StagedEpisode | None = None) -> None:
        """The :class:`DatasetError` :meth:`commit` would raise for these episodes, raised with nothing
        written; ``first`` is the episode that will describe a dataset not yet holding any."""
        if not staged:
            return
        info = self.info if self.info is not None else self._new_info(first or staged[0])
        for ep in staged:
            self._check(info, source, ep)
            if self.fixed_instructions is not None and ep.task not in self.fixed_instructions:
                raise DatasetError(f"{source}: task {ep.task!r} is not in the dataset's instruction list")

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
        instructions: list[str] = list((info or {}).get("instructions") or [])
        tasks = list(self._tasks)
        rows = list(self._rows)
        shas: list[str] = []
        folders: set[Path] = set()
        results: list[list[int] | DatasetError] = []
        for source, sha256, staged in batch:
            try:
                candidate = info if info is not None or not staged else self._new_info(staged[0])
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
                info = candidate
                instructions = list(candidate.get("instructions") or [])
                # described before any data file lands: a crash in between leaves an empty dataset, never
                # data files without the info.json that describes them (which is refused)
                atomic_write_json(self.root / fmt.INFO, candidate)
            indices = []
            for ep in staged:
                assert info is not None
                index = len(rows)
                label = ep.task if ep.task is not None else fmt.NO_TASK
                if label not in tasks:
                    tasks.append(label)
                if tasks != self._tasks_on_disk:  # the task table before the data file that uses its index
                    write_parquet_atomic(self.root / fmt.TASKS, _tasks_table(tasks))
                    self._tasks_on_disk = list(tasks)
                task_index = -1
                if ep.task is not None:
                    if ep.task not in instructions:
                        instructions.append(ep.task)
                    task_index = instructions.index(ep.task)
                start = rows[-1]["dataset_to_index"] if rows else 0
                rel = fmt.data_file(index)
                target = self.root / rel
                frames = _data_table(ep, index, start, tasks.index(label), float(info["fps"]))
                write_parquet_atomic(target, frames, fsync_folder=False)
                ep.path.unlink(missing_ok=True)
                folders.add(target.parent)
                row = {
                    "episode_index": index,
                    "tasks": [label],
                    "length": ep.length,
                    "data/chunk_index": index // fmt.CHUNK_SIZE,
                    "data/file_index": index % fmt.CHUNK_SIZE,
                    "dataset_from_index": start,
                    "dataset_to_index": start + ep.length,
                    "meta/episodes/chunk_index": 0,
                    "meta/episodes/file_index": 0,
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
                    "data_file": rel,
                }
                row.update(_episode_stats(ep, frames))
                rows.append(row)
                indices.append(index)
            results.append(indices)
            shas.append(sha256)
        if len(rows) == len(self._rows):
            return results
        for folder in folders:
            fsync_dir(folder)
        assert info is not None
        info["instructions"] = instructions or None
        write_parquet_atomic(self.root / fmt.EPISODES, _manifest_table(rows))
        self._rows, self._tasks = rows, tasks
        self._write_meta(info)
        self._sources.update(shas)
        return results

    def _write_meta(self, info: dict[str, Any]) -> None:
        """``stats.json`` and ``info.json``'s totals, from the manifest (after it: a crash in between is
        repaired by the next writer)."""
        rows = self._rows
        atomic_write_json(self.root / fmt.STATS, aggregate_stats(rows))
        n = len(rows)
        info = {k: v for k, v in info.items() if k != "layout"}
        info.update(
            total_episodes=n, total_frames=_total(rows), total_tasks=len(self._tasks), splits={"train": f"0:{n}"}
        )
        atomic_write_json(self.root / fmt.INFO, info)
        self.info = {**info, "layout": "v3"}


def _total(rows: list[dict[str, Any]]) -> int:
    return int(rows[-1]["dataset_to_index"]) if rows else 0


PANDAS_INDEX = {
    "index_columns": ["task"],
    "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode", "numpy_type": "object",
                        "metadata": {"encoding": "UTF-8"}}],
    "columns": [
        {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64",
         "metadata": None},
        {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": None},
    ],
    "creator": {"library": "pyarrow", "version": pa.__version__},
    "pandas_version": "2.2.0",
}  # fmt: skip
"""The pandas metadata that makes ``pandas.read_parquet`` (LeRobot's ``load_tasks``) index the task table
by the task string, as the file LeRobot writes with pandas does."""


def _tasks_table(tasks: list[str]) -> pa.Table:
    """``meta/tasks.parquet`` as LeRobot writes it: task_index, and the task string as the pandas index."""
    import json

    table = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()), "task": pa.array(tasks, pa.string())})
    return table.replace_schema_metadata({b"pandas": json.dumps(PANDAS_INDEX).encode()})


def _data_table(ep: StagedEpisode, index: int, start: int, task_index: int, fps: float) -> pa.Table:
    """A staged episode's frames with LeRobot's columns: images as {bytes, path} structs, timestamp
    (frame_index / fps, float32 seconds), episode, global frame and task indices."""
    try:
        staged = pq.read_table(ep.path)
    except (OSError, pa.ArrowException) as err:
        raise DatasetError(f"{ep.path}: cannot read a staged episode: {err}") from err
    n = staged.num_rows
    frame = np.arange(n, dtype=np.int64)
    columns: dict[str, Any] = {}
    for name in staged.column_names:
        col = staged.column(name).combine_chunks()
        if name.startswith(fmt.IMAGE_PREFIX):
            col = pa.StructArray.from_arrays([col, pa.nulls(n, pa.string())], fields=list(fmt.IMAGE_STRUCT))
        if name not in ("frame_index", fmt.LOG_TIME):
            columns[name] = col
    seconds = (frame / fps if fps > 0 else np.zeros(n)).astype(np.float32)
    columns["timestamp"] = pa.array(seconds, pa.float32())
    columns["frame_index"] = pa.array(frame)
    columns["episode_index"] = pa.array(np.full(n, index, np.int64))
    columns["index"] = pa.array(start + frame)
    columns["task_index"] = pa.array(np.full(n, task_index, np.int64))
    columns[fmt.LOG_TIME] = staged.column(fmt.LOG_TIME).combine_chunks()
    return pa.table(columns)


INDEX_FEATURES = ("timestamp", "frame_index", "episode_index", "index", "task_index")


def _episode_stats(ep: StagedEpisode, frames: pa.Table) -> dict[str, Any]:
    """The manifest's ``stats/<feature>/<stat>`` columns of one episode."""
    stats = dict(ep.stats)
    for name in INDEX_FEATURES:
        stats[name] = vector_stats(frames.column(name).to_numpy()[:, None])
    return {f"stats/{feature}/{k}": v for feature, s in stats.items() for k, v in s.items()}


def aggregate_stats(rows: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """``meta/stats.json``: each feature's statistics over every episode (count-weighted mean, the pooled
    standard deviation, the extremes), as LeRobot's ``aggregate_stats``."""
    features = sorted({k.split("/")[1] for r in rows for k in r if k.startswith("stats/") and k.endswith("/mean")})
    out: dict[str, dict[str, Any]] = {}
    for feature in features:
        have = [r for r in rows if r.get(f"stats/{feature}/mean") is not None]

        def get(key: str, feature: str = feature, have: list[dict[str, Any]] = have) -> list[npt.NDArray[np.float64]]:
            return [np.asarray(r[f"stats/{feature}/{key}"], dtype=np.float64) for r in have]

        counts = np.array([c.sum() for c in get("count")])
        means, stds = np.stack(get("mean")), np.stack(get("std"))
        w = (counts / counts.sum()).reshape(-1, *([1] * (means.ndim - 1)))
        mean = (w * means).sum(0)
        var = (w * (stds**2 + (means - mean) ** 2)).sum(0)
        out[feature] = {
            "min": np.stack(get("min")).min(0).tolist(),
            "max": np.stack(get("max")).max(0).tolist(),
            "mean": mean.tolist(),
            "std": np.sqrt(var).tolist(),
            "count": [int(counts.sum())],
        }
    return out


def _manifest_table(rows: list[dict[str, Any]]) -> pa.Table:
    """The episodes table: LeRobot's and forgevla's fixed columns, then the statistics columns."""
    stats = sorted({k for r in rows for k in r if k.startswith("stats/")})
    fixed = fmt.EPISODES_SCHEMA
    columns = [pa.array([r[f.name] for r in rows], f.type) for f in fixed]
    table = pa.Table.from_arrays(columns, schema=fixed)
    for name in stats:
        table = table.append_column(name, pa.array([r.get(name) for r in rows]))
    return table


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
        info = read_info(root)
        if info["layout"] == "legacy":
            raise DatasetError(
                f"{root}: a forgevla format-1 dataset, which this forgevla reads but does not add to; write to "
                f"another --out (`forgevla ingest {root} --out NEW` converts it to LeRobot v3.0)"
            )
        if info["layout"] == "lerobot":
            raise DatasetError(f"{root}: a LeRobot dataset another tool wrote; forgevla adds only to its own")
        return info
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
