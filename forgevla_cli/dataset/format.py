"""Layout and schema of a dataset folder (modelled on LeRobot v3 so that exporting to it stays cheap).

```
DIR/meta/info.json          format name + version, fps, cameras, dims, instructions, ingest options
DIR/meta/episodes.parquet   the manifest: one row per episode (written last: it is the commit)
DIR/data/chunk-000/file-000.parquet   one episode per file, one row per sample, in row groups
```
"""

from __future__ import annotations

import pyarrow as pa

FORMAT_NAME = "forgevla-dataset"
FORMAT_VERSION = 1
CHUNK_SIZE = 1000
ROW_GROUP = 256
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
INFO = "meta/info.json"
EPISODES = "meta/episodes.parquet"
LOCK = "meta/.lock"
STAGING = ".staging"
IMAGE_PREFIX = "observation.images."
STATE = "observation.state"
ACTION = "action"
MAX_INFO_BYTES = 16 * 1024 * 1024

EPISODES_SCHEMA = pa.schema(
    [
        ("episode_index", pa.int64()),
        ("length", pa.int64()),
        ("data_file", pa.string()),
        ("source", pa.string()),
        ("source_sha256", pa.string()),
        ("segment", pa.string()),
        ("start_ns", pa.int64()),
        ("end_ns", pa.int64()),
        ("task", pa.string()),
        ("task_index", pa.int64()),
        ("task_confidence", pa.float64()),
    ]
)


def data_file(index: int) -> str:
    """Relative path of episode ``index``'s data file."""
    return DATA_PATH.format(chunk_index=index // CHUNK_SIZE, file_index=index % CHUNK_SIZE)


def sample_schema(cameras: list[str], action_dim: int, state_dim: int | None) -> pa.Schema:
    """Columns of a data file: frame index, stamp, one encoded-image column per camera, state, action."""
    fields = [
        pa.field("frame_index", pa.int64()),
        pa.field("timestamp", pa.int64()),
    ]
    fields += [pa.field(IMAGE_PREFIX + cam, pa.binary()) for cam in cameras]
    if state_dim is not None:
        fields.append(pa.field(STATE, pa.list_(pa.float32(), state_dim)))
    fields.append(pa.field(ACTION, pa.list_(pa.float32(), action_dim)))
    return pa.schema(fields)
