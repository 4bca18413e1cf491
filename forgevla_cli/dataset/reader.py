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
import pyarrow.parquet as pq

from forgevla_cli.dataset import format as fmt
from forgevla_cli.dataset.meta import data_path, looks_like_dataset, read_info, read_manifest
from forgevla_cli.errors import DatasetError
from forgevla_cli.imaging import DecodeError, decode_image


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


def fixed_vectors(table: pa.Table, name: str) -> npt.NDArray[np.float32]:
    """A fixed-size-list column (state, action) as a T x width float32 array."""
    col = table.column(name).combine_chunks()
    width = col.type.list_size
    return np.asarray(col.flatten().to_numpy(zero_copy_only=False), dtype=np.float32).reshape(-1, width)


def read_episode_file(path: Path, camera: str) -> tuple[list[bytes], npt.NDArray[np.float32]]:
    """One camera's encoded frames and the actions of a single episode's data file (a staged one, say)."""
    try:
        table = pq.read_table(path, columns=[fmt.IMAGE_PREFIX + camera, fmt.ACTION])
    except (OSError, pa.ArrowException) as err:
        raise DatasetError(f"{path}: cannot read episode: {err}") from err
    return table.column(fmt.IMAGE_PREFIX + camera).to_pylist(), fixed_vectors(table, fmt.ACTION)


class Dataset:
    """An episodes or triplets folder written by :class:`~forgevla_cli.dataset.DatasetWriter`."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.info: dict[str, Any] = read_info(root)
        self.manifest: pa.Table = read_manifest(root)
        self._rows: list[dict[str, Any]] = self.manifest.to_pylist()

    def __len__(self) -> int:
        return len(self._rows)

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
            where = f"{self.root / fmt.EPISODES}: episode {row['episode_index']}"
            raise DatasetError(f"{where}: 'data_file' {err}") from err

    def _schema_problem(self, schema: pa.Schema) -> str | None:
        """What a data file lacks of the columns info.json promises (a reader indexes them blindly)."""
        wanted = fmt.sample_schema(self.cameras, int(self.info["action_dim"]), self.info.get("state_dim"))
        for col in wanted:
            if col.name not in schema.names:
                return f"lacks column {col.name!r}"
            if schema.field(col.name).type != col.type:
                return f"column {col.name!r} is {schema.field(col.name).type}, expected {col.type}"
        return None

    def _file(self, row: dict[str, Any]) -> pq.ParquetFile:
        path = self.data_path(row)
        try:
            pf = pq.ParquetFile(path)
        except (OSError, pa.ArrowException) as err:
            raise DatasetError(f"{path}: cannot read episode {row['episode_index']}: {err}") from err
        problem = self._schema_problem(pf.schema_arrow)
        if problem:
            raise DatasetError(f"{path}: episode {row['episode_index']}: {problem}")
        return pf

    def episode(self, index: int) -> EpisodeRecord:
        """Episode ``index`` (its position in the manifest)."""
        if not 0 <= index < len(self._rows):
            raise DatasetError(f"{self.root}: no episode {index} (it has {len(self._rows)})")
        row = self._rows[index]
        path = self.data_path(row)
        try:
            table = self._file(row).read()
        except (OSError, pa.ArrowException) as err:
            raise DatasetError(f"{path}: cannot read: {err}") from err
        if table.num_rows != row["length"]:
            raise DatasetError(f"{path}: holds {table.num_rows} samples, the manifest says {row['length']}")
        images = {cam: table.column(fmt.IMAGE_PREFIX + cam).to_pylist() for cam in self.cameras}
        states = fixed_vectors(table, fmt.STATE) if fmt.STATE in table.column_names else None
        task_index = row["task_index"]
        return EpisodeRecord(
            index=int(row["episode_index"]),
            path=path,
            encoded_images=images,
            actions=fixed_vectors(table, fmt.ACTION),
            states=states,
            timestamps=table.column("timestamp").to_numpy().astype(np.int64),
            task=row["task"],
            task_index=None if task_index is None or task_index < 0 else int(task_index),
            task_confidence=row["task_confidence"],
            source=row["source"],
            segment=row["segment"],
        )

    def episodes(self) -> Iterator[EpisodeRecord]:
        """Every episode in order, one in memory at a time."""
        for i in range(len(self._rows)):
            yield self.episode(i)

    def samples(self, decode: bool = True) -> Iterator[Sample]:
        """Every sample in order, read one row group at a time (memory stays flat)."""
        cams = self.cameras
        for row in self._rows:
            pf = self._file(row)
            for g in range(pf.num_row_groups):
                table = pf.read_row_group(g)
                acts = fixed_vectors(table, fmt.ACTION)
                states = fixed_vectors(table, fmt.STATE) if fmt.STATE in table.column_names else None
                frames = table.column("frame_index").to_numpy()
                stamps = table.column("timestamp").to_numpy()
                enc = {cam: table.column(fmt.IMAGE_PREFIX + cam).to_pylist() for cam in cams}
                for k in range(table.num_rows):
                    encoded = {cam: enc[cam][k] for cam in cams}
                    images = {cam: decode_image(b) for cam, b in encoded.items()} if decode else {}
                    yield Sample(
                        int(row["episode_index"]),
                        int(frames[k]),
                        int(stamps[k]),
                        images,
                        acts[k],
                        None if states is None else states[k],
                        row["task"],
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
