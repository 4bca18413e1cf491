"""Layout and schema of a dataset folder: a LeRobot v3.0 dataset, with forgevla's own fields beside
LeRobot's (LeRobot ignores them), so that LeRobot opens it as it stands.

```
DIR/meta/info.json          LeRobot's fields (codebase_version "v3.0", fps, features, totals, paths) and
                            forgevla's (format, format_version, cameras, dims, instructions, ingest options)
DIR/meta/tasks.parquet      the task strings and their task_index (written before any data file uses one)
DIR/meta/stats.json         per feature min, max, mean, std, count over every frame
DIR/meta/episodes/chunk-000/file-000.parquet
                            the manifest: one row per episode, LeRobot's columns (episode_index, tasks,
                            length, data/chunk_index, data/file_index, dataset_from_index, dataset_to_index,
                            stats/...) and forgevla's (source, source_sha256, segment, start_ns, end_ns, task,
                            task_index, task_confidence); written after the data files: it is the commit
DIR/data/chunk-000/file-000.parquet
                            one episode per file, one row per frame: the cameras as LeRobot image structs
                            {bytes: the encoded JPEG/PNG as logged, path: null}, observation.state, action,
                            timestamp (float32 s = frame_index / fps), frame_index, episode_index, index,
                            task_index, and log_time_ns (the frame's time in the source log)
```
Format 1 (forgevla before LeRobot v3.0: ``meta/episodes.parquet``, bare binary image columns, int64
nanosecond timestamps) is still read; the writer refuses to add to it.
"""

from __future__ import annotations

import pyarrow as pa

FORMAT_NAME = "forgevla-dataset"
FORMAT_VERSION = 2
LEGACY_VERSION = 1
CODEBASE_VERSION = "v3.0"
CHUNK_SIZE = 1000
ROW_GROUP = 256
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
INFO = "meta/info.json"
EPISODES = "meta/episodes/chunk-000/file-000.parquet"
EPISODES_DIR = "meta/episodes"
LEGACY_EPISODES = "meta/episodes.parquet"
TASKS = "meta/tasks.parquet"
STATS = "meta/stats.json"
LOCK = "meta/.lock"
STAGING = ".staging"
IMAGE_PREFIX = "observation.images."
STATE = "observation.state"
ACTION = "action"
LOG_TIME = "log_time_ns"
NO_TASK = "(no instruction)"
"""The LeRobot task of an episode without an instruction (an archive not yet annotated): LeRobot needs
a task_index on every frame; forgevla's own ``task`` column stays empty for such an episode."""
MAX_INFO_BYTES = 16 * 1024 * 1024
MIN_FPS = 0.001
MAX_FPS = 10_000.0
"""The frame rates a dataset may declare (forgevla's own may also say 0, unknown): beyond them a rate is
a typo or a forged file, and every timestamp LeRobot derives from it would be nonsense."""
IMAGE_STRUCT = pa.struct([("bytes", pa.binary()), ("path", pa.string())])
"""How LeRobot (through Hugging Face ``datasets.Image``) stores an image feature."""
STAT_KEYS = ("min", "max", "mean", "std", "count")

FORGEVLA_EPISODE_FIELDS = [
    ("source", pa.string()),
    ("source_sha256", pa.string()),
    ("segment", pa.string()),
    ("start_ns", pa.int64()),
    ("end_ns", pa.int64()),
    ("task", pa.string()),
    ("task_index", pa.int64()),
    ("task_confidence", pa.float64()),
]
"""forgevla's own columns of the episodes table (either format): where each episode came from, its label."""

LEGACY_EPISODES_SCHEMA = pa.schema(
    [
        ("episode_index", pa.int64()),
        ("length", pa.int64()),
        ("data_file", pa.string()),
        *FORGEVLA_EPISODE_FIELDS,
    ]
)
EPISODES_SCHEMA = pa.schema(
    [
        ("episode_index", pa.int64()),
        ("tasks", pa.list_(pa.string())),
        ("length", pa.int64()),
        ("data/chunk_index", pa.int64()),
        ("data/file_index", pa.int64()),
        ("dataset_from_index", pa.int64()),
        ("dataset_to_index", pa.int64()),
        ("meta/episodes/chunk_index", pa.int64()),
        ("meta/episodes/file_index", pa.int64()),
        *FORGEVLA_EPISODE_FIELDS,
    ]
)
"""The manifest's fixed columns; per-episode ``stats/<feature>/<stat>`` columns follow them."""


def data_file(index: int) -> str:
    """Relative path of episode ``index``'s data file (one episode per file)."""
    return DATA_PATH.format(chunk_index=index // CHUNK_SIZE, file_index=index % CHUNK_SIZE)


def staged_schema(cameras: list[str], action_dim: int, state_dim: int | None) -> pa.Schema:
    """Columns of a staged episode (written by a worker before its index is known): frame index, log
    time, one encoded-image column per camera, state, action."""
    fields = [pa.field("frame_index", pa.int64()), pa.field(LOG_TIME, pa.int64())]
    fields += [pa.field(IMAGE_PREFIX + cam, pa.binary()) for cam in cameras]
    if state_dim is not None:
        fields.append(pa.field(STATE, pa.list_(pa.float32(), state_dim)))
    fields.append(pa.field(ACTION, pa.list_(pa.float32(), action_dim)))
    return pa.schema(fields)


def features(cameras: dict[str, dict[str, int | str]], action_dim: int, state_dim: int | None) -> dict[str, object]:
    """info.json's ``features``: LeRobot's {dtype, shape, names} for every data column."""
    out: dict[str, object] = {}
    for cam, c in cameras.items():
        out[IMAGE_PREFIX + cam] = {
            "dtype": "image",
            "shape": [c["height"], c["width"], 3],
            "names": ["height", "width", "channels"],
        }
    if state_dim is not None:
        out[STATE] = {"dtype": "float32", "shape": [state_dim], "names": None}
    out[ACTION] = {"dtype": "float32", "shape": [action_dim], "names": None}
    for name, dtype in (
        ("timestamp", "float32"),
        ("frame_index", "int64"),
        ("episode_index", "int64"),
        ("index", "int64"),
        ("task_index", "int64"),
        (LOG_TIME, "int64"),
    ):
        out[name] = {"dtype": dtype, "shape": [1], "names": None}
    return out
