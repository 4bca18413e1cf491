"""Read a dataset folder: episodes one at a time, or samples streamed row group by row group."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from forgevla_cli.dataset import format as fmt
from forgevla_cli.dataset.meta import data_path, looks_like_dataset, read_info, read_manifest
from forgevla_cli.dataset.verify import finite_problem, frames_problem, image_header, timestamps_problem
from forgevla_cli.errors import DatasetError
from forgevla_cli.imaging import DecodeError, decode_image

TIMESTAMP_TOLERANCE_S = 1e-4
"""LeRobot's own tolerance (``tolerance_s``) between a timestamp and frame_index / fps."""
MAX_TIMESTAMP_S = 9e9
"""LeRobot's timestamps are seconds from the episode's start; beyond ~285 years they would not fit in int64
nanoseconds."""


def _decode_all(path: Path, frames: list[bytes]) -> npt.NDArray[np.uint8]:
    try:
        return np.stack([decode_image(b) for b in frames]) if frames else np.zeros((0, 0, 0, 3), np.uint8)
    except DecodeError as err:
        raise DatasetError(f"{path}: {err}") from err


@dataclass
class EpisodeRecord:
    """One stored episode; ``images`` decodes on first access (``encoded_images`` does not decode)."""

    index: int
    path: Path
    encoded_images: dict[str, list[bytes]]
    actions: npt.NDArray[np.float32]
    states: npt.NDArray[np.float32] | None
    timestamps: npt.NDArray[np.int64]
    task: str | None
    task_index: int | None
    task_confidence: float | None
    source: str
    segment: str

    @cached_property
    def images(self) -> dict[str, npt.NDArray[np.uint8]]:
        """camera -> T x H x W x 3 uint8 RGB."""
        return {cam: _decode_all(self.path, frames) for cam, frames in self.encoded_images.items()}

    def __len__(self) -> int:
        return int(self.timestamps.size)


@dataclass
class Sample:
    """One aligned sample of an episode."""

    episode_index: int
    frame_index: int
    timestamp: int
    images: dict[str, npt.NDArray[np.uint8]]
    action: npt.NDArray[np.float32]
    state: npt.NDArray[np.float32] | None
    task: str | None = None
    encoded: dict[str, bytes] = field(default_factory=dict, repr=False)


def fixed_vectors(table: pa.Table, name: str, width: int | None = None) -> npt.NDArray[np.float32]:
    """A vector column (state, action: a fixed-size list, or a list of ``width`` items) as T x width."""
    col = table.column(name).combine_chunks()
    if pa.types.is_fixed_size_list(col.type):
        if width is not None and col.type.list_size != width:
            raise DatasetError(f"column {name!r} holds {col.type.list_size}-D vectors, the metadata declares {width}")
        width = col.type.list_size
    if col.null_count:
        raise DatasetError(f"column {name!r} has an empty (null) vector")
    if pa.types.is_list(col.type) or pa.types.is_large_list(col.type):
        lengths = set(pc.list_value_length(col).to_pylist())
        if width is not None and lengths - {width}:
            raise DatasetError(f"column {name!r} holds vectors of {sorted(lengths)} items, the metadata says {width}")
    with np.errstate(over="ignore"):  # a float64 beyond float32's range is infinite, then refused as such
        values = np.asarray(col.flatten().to_numpy(zero_copy_only=False), dtype=np.float32)
    if width is None or values.size != len(col) * width:
        raise DatasetError(f"column {name!r} does not hold {width}-D vectors")
    return values.reshape(-1, width)


def image_bytes(table: pa.Table, name: str) -> list[bytes]:
    """An image column's encoded frames: bare binary (format 1, staged files) or LeRobot's {bytes, path}."""
    col = table.column(name).combine_chunks()
    if pa.types.is_struct(col.type):
        col = col.field("bytes")
    frames = col.to_pylist()
    if any(f is None for f in frames):
        raise DatasetError(f"column {name!r} has a frame without its bytes (an image kept as a path is not read)")
    return frames


def read_episode_file(path: Path, camera: str) -> tuple[list[bytes], npt.NDArray[np.float32]]:
    """One camera's encoded frames and the actions of a single episode's file (a staged one, say)."""
    try:
        table = pq.read_table(path, columns=[fmt.IMAGE_PREFIX + camera, fmt.ACTION])
    except (OSError, pa.ArrowException) as err:
        raise DatasetError(f"{path}: cannot read episode: {err}") from err
    return image_bytes(table, fmt.IMAGE_PREFIX + camera), fixed_vectors(table, fmt.ACTION)


class Dataset:
    """A dataset folder: forgevla's (written by :class:`~forgevla_cli.dataset.DatasetWriter`, a LeRobot
    v3.0 dataset; or format 1) or a LeRobot v3.0 dataset with image features that another tool wrote."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.info: dict[str, Any] = read_info(root)
        self._rows: list[dict[str, Any]] = read_manifest(root, self.info)
        self._cache: tuple[Path, pa.Table] | None = None

    def __len__(self) -> int:
        return len(self._rows)

    @property
    def layout(self) -> str:
        """ "v3" (forgevla's LeRobot v3.0), "lerobot" (another writer's v3.0) or "legacy" (format 1)."""
        return str(self.info["layout"])

    @property
    def num_samples(self) -> int:
        return int(sum(r["length"] for r in self._rows))

    @property
    def cameras(self) -> list[str]:
        return list(self.info["cameras"])

    @property
    def instructions(self) -> list[str] | None:
        return self.info.get("instructions")

    @property
    def fps(self) -> float:
        return float(self.info.get("fps") or 0.0)

    @property
    def rows(self) -> list[dict[str, Any]]:
        """The manifest rows (episode index, length, source, checksum, task, ...)."""
        return list(self._rows)

    def data_path(self, row: dict[str, Any]) -> Path:
        """Where a manifest row's data file is: checked again here, as when the manifest was read, to be
        inside the dataset folder (the one place a data file's path is made)."""
        try:
            return data_path(self.root, row["data_file"])
        except ValueError as err:
            where = f"{self.root}: episode {row['episode_index']}"
            raise DatasetError(f"{where}: 'data_file' {err}") from err

    def _schema_problem(self, schema: pa.Schema) -> str | None:
        """What a data file lacks of the columns info.json promises (a reader indexes them blindly)."""
        names = [fmt.IMAGE_PREFIX + c for c in self.cameras if not self._is_video(c)] + [fmt.ACTION]
        if self.info.get("state_dim") is not None:
            names.append(fmt.STATE)
        if self.layout == "legacy":
            names += ["timestamp", "frame_index"]
        else:
            names += ["timestamp", "frame_index", "episode_index"]
        declared = self.info.get("features") if self.layout != "legacy" else None
        for name, ft in (declared or {}).items():
            if isinstance(ft, dict) and ft.get("dtype") != "video" and name not in schema.names:
                return f"lacks column {name!r}, a feature {self.root / fmt.INFO} declares"
        for name in names:
            if name not in schema.names:
                return f"lacks column {name!r}"
            kind = schema.field(name).type
            if name.startswith(fmt.IMAGE_PREFIX):
                ok = pa.types.is_binary(kind) or pa.types.is_large_binary(kind)
                if pa.types.is_struct(kind):
                    ok = kind.get_field_index("bytes") >= 0 and pa.types.is_binary(kind.field("bytes").type)
            elif name in (fmt.ACTION, fmt.STATE):
                ok = (pa.types.is_list(kind) or pa.types.is_fixed_size_list(kind)) and pa.types.is_floating(
                    kind.value_type
                )
            elif name == "timestamp" and self.layout != "legacy":
                ok = pa.types.is_floating(kind)
            else:
                ok = pa.types.is_integer(kind)
            if not ok:
                return f"column {name!r} is {kind}, not what the dataset's features say"
        return None

    def _is_video(self, camera: str) -> bool:
        return bool(self.info["cameras"][camera].get("video"))

    def _frames(self, table: pa.Table, row: dict[str, Any], camera: str) -> list[bytes]:
        """A camera's encoded frames of one episode: stored images, or decoded from a LeRobot video file
        (as PNG, see :mod:`forgevla_cli.dataset.video`)."""
        if not self._is_video(camera):
            return image_bytes(table, fmt.IMAGE_PREFIX + camera)
        from forgevla_cli.dataset.video import episode_frames

        if self.fps <= 0:
            raise DatasetError(f"{self.root}: a video dataset needs its fps")
        path = data_path(self.root, row[f"video_file/{camera}"])
        return episode_frames(path, row[f"video_from/{camera}"], self.fps, table.num_rows)

    def _table(self, row: dict[str, Any]) -> pa.Table:
        """The rows of a manifest row's episode, from its data file (the last file read is kept: the
        episodes of another writer's dataset share files)."""
        path = self.data_path(row)
        if self._cache is not None and self._cache[0] == path:
            table = self._cache[1]
        else:
            try:
                pf = pq.ParquetFile(path)
                problem = self._schema_problem(pf.schema_arrow)
                if problem:
                    raise DatasetError(f"{path}: episode {row['episode_index']}: {problem}")
                table = pf.read()
            except (OSError, pa.ArrowException) as err:
                raise DatasetError(f"{path}: cannot read episode {row['episode_index']}: {err}") from err
            self._cache = (path, table)
        if self.layout != "legacy":
            table = table.filter(pc.equal(table.column("episode_index"), row["episode_index"]))
        if table.num_rows != row["length"]:
            raise DatasetError(f"{path}: holds {table.num_rows} samples of episode {row['episode_index']}, "
                               f"the manifest says {row['length']}")  # fmt: skip
        return table

    def episode(self, index: int) -> EpisodeRecord:
        """Episode ``index`` (its position in the manifest)."""
        if not 0 <= index < len(self._rows):
            raise DatasetError(f"{self.root}: no episode {index} (it has {len(self._rows)})")
        row = self._rows[index]
        path = self.data_path(row)
        table = self._table(row)
        try:
            images = {cam: self._frames(table, row, cam) for cam in self.cameras}
            state_dim = self.info.get("state_dim")
            states = fixed_vectors(table, fmt.STATE, state_dim) if state_dim is not None else None
            actions = fixed_vectors(table, fmt.ACTION, int(self.info["action_dim"]))
        except DatasetError as err:
            raise DatasetError(f"{path}: episode {index}: {err}") from err
        times = self._times(table, row)
        problem = (
            timestamps_problem(times)
            or finite_problem(fmt.ACTION, actions)
            or (None if states is None else finite_problem(fmt.STATE, states))
            or self._frames_problem(images)
        )
        if problem:
            raise DatasetError(f"{path}: episode {index}: {problem}")
        task_index = row["task_index"]
        return EpisodeRecord(
            index=int(row["episode_index"]),
            path=path,
            encoded_images=images,
            actions=actions,
            states=states,
            timestamps=times,
            task=row["task"],
            task_index=None if task_index is None or task_index < 0 else int(task_index),
            task_confidence=row["task_confidence"],
            source=row["source"],
            segment=row["segment"],
        )

    def _frames_problem(self, images: dict[str, list[bytes]]) -> str | None:
        """Whether each camera's stored frames are what info.json declares: size and, in forgevla's layouts,
        codec (another writer declares none: its frames need only agree with each other); another writer's
        declared channels too, since LeRobot's reader returns the channels a frame has (a video's frames
        are decoded to RGB: only their size is checked)."""
        for cam, frames in images.items():
            c = self.info["cameras"][cam]
            codec = None if self.layout == "lerobot" else c["codec"]
            channels = None
            if c.get("video"):  # decoded from the video file and kept as RGB PNG: its size is checked
                codec = "png"
            elif self.layout == "lerobot":
                shape = self.info["features"][fmt.IMAGE_PREFIX + cam].get("shape")
                channels = int(shape[2])
            problem = frames_problem(cam, frames, codec, int(c["height"]), int(c["width"]), channels)
            if problem:
                return f"{problem} ({self.root / fmt.INFO})"
        return None

    def codec(self, camera: str, frames: list[bytes]) -> str:
        """The codec of a camera's stored frames: as declared (forgevla's layouts), else sniffed from the
        first frame (another writer's, whose frames :meth:`episode` checked to agree)."""
        if self.layout != "lerobot" or not frames:
            return str(self.info["cameras"][camera]["codec"])
        head = image_header(frames[0])
        return head[0] if head is not None else str(self.info["cameras"][camera]["codec"])

    def _times(self, table: pa.Table, row: dict[str, Any]) -> npt.NDArray[np.int64]:
        """Each frame's time in nanoseconds: the source log's (forgevla's), else LeRobot's timestamp."""
        where = f"{self.data_path(row)}: episode {row['episode_index']}"
        for name in ("timestamp", "frame_index", fmt.LOG_TIME):
            if name in table.column_names and table.column(name).null_count:
                raise DatasetError(f"{where}: column {name!r} has an empty (null) value")
        if self.layout == "legacy":
            return table.column("timestamp").to_numpy().astype(np.int64)
        if fmt.LOG_TIME in table.column_names:
            return table.column(fmt.LOG_TIME).to_numpy().astype(np.int64)
        seconds = table.column("timestamp").to_numpy().astype(np.float64)
        if not (np.isfinite(seconds).all() and np.abs(seconds).max(initial=0.0) <= MAX_TIMESTAMP_S):
            raise DatasetError(f"{where}: a timestamp is not a finite number of seconds below {MAX_TIMESTAMP_S:g}")
        frames = table.column("frame_index").to_numpy().astype(np.float64)
        if self.fps > 0 and np.abs(seconds - frames / self.fps).max(initial=0.0) <= TIMESTAMP_TOLERANCE_S:
            seconds = frames / self.fps  # on LeRobot's grid: exact, not float32's rounding of it
        return np.round(seconds * 1e9).astype(np.int64)

    def episodes(self) -> Iterator[EpisodeRecord]:
        """Every episode in order, one in memory at a time."""
        for i in range(len(self._rows)):
            yield self.episode(i)

    def samples(self, decode: bool = True) -> Iterator[Sample]:
        """Every sample in order, one episode in memory at a time."""
        for ep in self.episodes():
            for k in range(len(ep)):
                encoded = {cam: frames[k] for cam, frames in ep.encoded_images.items()}
                images = {cam: decode_image(b) for cam, b in encoded.items()} if decode else {}
                yield Sample(
                    ep.index,
                    k,
                    int(ep.timestamps[k]),
                    images,
                    ep.actions[k],
                    None if ep.states is None else ep.states[k],
                    ep.task,
                    encoded,
                )


def is_dataset(path: Path) -> bool:
    """Whether ``path`` is meant as a dataset folder (see :func:`~forgevla_cli.dataset.meta.looks_like_dataset`):
    it is then opened as one, so that a damaged dataset fails as such instead of as a folder of no logs."""
    return looks_like_dataset(path)


def open_dataset(path: str | Path) -> Dataset:
    """Open an episodes/triplets dataset for reading."""
    root = Path(path)
    if not root.is_dir():
        raise DatasetError(f"{root}: no such dataset folder")
    return Dataset(root)
