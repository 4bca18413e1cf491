"""Format 2 is a LeRobot v3.0 dataset; format 1 still opens, converts through ``forgevla ingest``, and is
never added to."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from forgevla_cli.dataset import format as fmt
from forgevla_cli.dataset.reader import open_dataset
from forgevla_cli.dataset.writer import aggregate_stats, vector_stats
from forgevla_cli.imaging import encode_jpeg_bgr
from tests.cli.test_cli import run


def write_format1(root: Path, lengths: list[int], task: str | None = "pick the cube") -> list[list[bytes]]:
    """A format-1 dataset as forgevla before LeRobot v3.0 wrote it (from its documented layout)."""
    rng = np.random.default_rng(1)
    (root / "meta").mkdir(parents=True)
    info = {
        "format": fmt.FORMAT_NAME, "format_version": 1, "codebase_version": "v3.0", "fps": 10.0,
        "cameras": {"front": {"height": 8, "width": 8, "codec": "jpeg"}}, "action_dim": 2, "state_dim": 3,
        "chunks_size": 1000, "data_path": fmt.DATA_PATH, "instructions": [task] if task else None, "ingest": {},
    }  # fmt: skip
    (root / fmt.INFO).write_text(json.dumps(info))
    rows, frames_out = [], []
    for i, n in enumerate(lengths):
        frames = [encode_jpeg_bgr(rng.integers(0, 255, (8, 8, 3), dtype=np.uint8), 90) for _ in range(n)]
        frames_out.append(frames)
        table = pa.table(
            {
                "frame_index": pa.array(np.arange(n)),
                "timestamp": pa.array(10**18 + np.arange(n) * 100_000_000),
                "observation.images.front": pa.array(frames, pa.binary()),
                "observation.state": pa.FixedSizeListArray.from_arrays(pa.array(np.full(3 * n, i, np.float32)), 3),
                "action": pa.FixedSizeListArray.from_arrays(pa.array(np.arange(2 * n, dtype=np.float32)), 2),
            }
        )
        (root / fmt.data_file(i)).parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, root / fmt.data_file(i))
        rows.append(
            {"episode_index": i, "length": n, "data_file": fmt.data_file(i), "source": f"run{i}.bag",
             "source_sha256": f"{i:064x}", "segment": "", "start_ns": 10**18, "end_ns": 10**18 + (n - 1) * 10**8,
             "task": task, "task_index": 0 if task else -1, "task_confidence": 1.0 if task else None}
        )  # fmt: skip
    pq.write_table(pa.Table.from_pylist(rows, schema=fmt.LEGACY_EPISODES_SCHEMA), root / fmt.LEGACY_EPISODES)
    return frames_out


def test_format1_opens_converts_and_is_never_added_to(tmp_path: Path) -> None:
    old = tmp_path / "old"
    frames = write_format1(old, [4, 6])
    ds = open_dataset(old)
    assert ds.layout == "legacy" and len(ds) == 2 and ds.episode(1).encoded_images["front"] == frames[1]
    code, out, err = run("inspect", old)
    assert code == 0 and "forgevla format 1" in out, err
    # the one conversion step: ingest the old dataset into a new folder
    code, _, err = run("-q", "ingest", old, "--out", tmp_path / "new")
    assert code == 0, err
    new = open_dataset(tmp_path / "new")
    assert new.layout == "v3" and [r["source"] for r in new.rows] == ["run0.bag", "run1.bag"]
    for a, b in zip(ds.episodes(), new.episodes(), strict=True):
        assert a.encoded_images == b.encoded_images and a.task == b.task == "pick the cube"
        assert np.array_equal(a.actions, b.actions) and np.array_equal(a.states, b.states)
        assert np.array_equal(a.timestamps, b.timestamps)
    # resumable: a second run finds both sources there
    code, out, _ = run("ingest", old, "--out", tmp_path / "new", "--json")
    assert code == 0 and json.loads(out)["files_skipped"] == 2
    code, _, err = run("-q", "ingest", tmp_path / "new", "--out", old)
    assert code == 1 and "a forgevla format-1 dataset" in err and f"forgevla ingest {old} --out NEW" in err
    code, _, _ = run("-q", "ingest", old, "--out", tmp_path / "unlabelled", "--drop-tasks")
    assert code == 0 and [r["task"] for r in open_dataset(tmp_path / "unlabelled").rows] == [None, None]


def test_data_files_carry_lerobots_columns(tmp_path: Path) -> None:
    old = tmp_path / "old"
    write_format1(old, [4, 6], task=None)
    assert run("-q", "ingest", old, "--out", tmp_path / "new")[0] == 0
    root = tmp_path / "new"
    info = json.loads((root / fmt.INFO).read_text())
    assert (info["codebase_version"], info["total_episodes"], info["total_frames"], info["fps"]) == ("v3.0", 2, 10, 10)
    assert info["splits"] == {"train": "0:2"} and info["total_tasks"] == 1
    second = pq.read_table(root / fmt.data_file(1)).to_pydict()
    assert second["index"] == list(range(4, 10)) and second["episode_index"] == [1] * 6
    assert second["frame_index"] == list(range(6)) and second["task_index"] == [0] * 6
    assert np.allclose(second["timestamp"], np.arange(6) / 10)
    assert pq.read_table(root / fmt.TASKS).to_pydict() == {"task_index": [0], "task": [fmt.NO_TASK]}
    episodes = pq.read_table(root / fmt.EPISODES).to_pylist()
    assert [(e["dataset_from_index"], e["dataset_to_index"], e["tasks"]) for e in episodes] == [
        (0, 4, [fmt.NO_TASK]),
        (4, 10, [fmt.NO_TASK]),
    ]
    # stats.json is the pooled statistics of every frame, as if computed over them at once
    stats = json.loads((root / fmt.STATS).read_text())
    actions = np.concatenate([np.arange(8, dtype=np.float32).reshape(4, 2), np.arange(12).reshape(6, 2)])
    direct = vector_stats(actions)
    for key in ("min", "max", "mean", "std"):
        assert np.allclose(stats["action"][key], direct[key]), key
    assert stats["action"]["count"] == [10] and stats["index"]["max"] == [9.0]


def test_pooled_stats_match_a_direct_computation() -> None:
    rng = np.random.default_rng(3)
    parts = [rng.normal(loc=i, scale=1 + i, size=(n, 3)) for i, n in enumerate([5, 40, 7])]
    rows = [{f"stats/x/{k}": v for k, v in vector_stats(p).items()} for p in parts]
    pooled, direct = aggregate_stats(rows)["x"], vector_stats(np.concatenate(parts))
    for key in ("min", "max", "mean", "std", "count"):
        assert np.allclose(pooled[key], direct[key]), key


def test_a_writer_repairs_what_a_crash_left(tmp_path: Path) -> None:
    """A data file renamed into place by a run killed before its commit is removed (LeRobot reads every
    file under data/), and info.json's totals and stats.json, written after the episodes table, are
    rewritten from it."""
    from forgevla_cli.dataset.writer import DatasetWriter

    old = tmp_path / "old"
    write_format1(old, [4, 6])
    root = tmp_path / "new"
    assert run("-q", "ingest", old, "--out", root)[0] == 0
    info = json.loads((root / fmt.INFO).read_text())
    stray = root / fmt.data_file(2)
    stray.write_bytes((root / fmt.data_file(1)).read_bytes())
    (root / fmt.INFO).write_text(json.dumps({**info, "total_episodes": 1, "total_frames": 4}))
    (root / fmt.STATS).unlink()
    with DatasetWriter(root, info["ingest"]):
        pass
    assert not stray.exists()
    repaired = json.loads((root / fmt.INFO).read_text())
    assert (repaired["total_episodes"], repaired["total_frames"]) == (2, 10) and (root / fmt.STATS).exists()
    assert len(open_dataset(root)) == 2
    (root / fmt.STATS).unlink()  # the totals right, the stats lost
    with DatasetWriter(root, info["ingest"]):
        pass
    assert json.loads((root / fmt.STATS).read_text())["action"]["count"] == [10]
