"""A dataset's metadata is verified before anything trusts it, and a refused run leaves nothing behind.

Every case runs the real CLI on a dataset ingested in the test from a real log, then damaged by hand.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from forgevla_cli.dataset import format as fmt
from forgevla_cli.dataset.reader import open_dataset
from forgevla_cli.dataset.writer import DatasetWriter
from forgevla_cli.errors import DatasetError
from tests.cli.test_cli import run
from tests.conftest import write_basic_log


def _tree(root: Path) -> list[tuple[str, bytes | None]]:
    """Every path under ``root`` with its bytes (None for a folder): to show that nothing changed."""
    return sorted((str(p.relative_to(root)), p.read_bytes() if p.is_file() else None) for p in root.rglob("*"))


@pytest.fixture
def dataset(tmp_path: Path) -> Path:
    """A two-episode dataset from two real logs, and a third log beside it to ingest next."""
    logs = tmp_path / "logs"
    logs.mkdir()
    for i in range(2):
        write_basic_log(logs / f"{i}.bag", "ros1", frames=6 + i)
    write_basic_log(tmp_path / "next.bag", "ros1", frames=5)
    code, _, err = run("ingest", logs, "--out", tmp_path / "ds", "-j", "1")
    assert code == 0, err
    return tmp_path / "ds"


def _ingest_next(ds: Path, *extra: str) -> tuple[int, str, str]:
    return run("-q", "ingest", ds.parent / "next.bag", "--out", ds, "-j", "1", *extra)


def test_a_successful_run_leaves_no_lock_or_staging(dataset: Path) -> None:
    assert not (dataset / fmt.LOCK).exists() and not (dataset / fmt.STAGING).exists()
    assert _ingest_next(dataset)[0] == 0
    assert len(open_dataset(dataset)) == 3
    assert not (dataset / fmt.LOCK).exists() and not (dataset / fmt.STAGING).exists()


@pytest.mark.parametrize("remove", ["info", "meta", "all-but-a-parquet"])
def test_data_without_info_json_is_refused_never_redescribed(dataset: Path, remove: str) -> None:
    (dataset / fmt.INFO).unlink()
    if remove == "meta":
        shutil.rmtree(dataset / "meta")
    if remove == "all-but-a-parquet":
        (dataset / fmt.EPISODES).rename(dataset / "stray.parquet")
        for p in sorted(dataset.rglob("*"), key=lambda p: -len(p.parts)):
            if p.name != "stray.parquet":
                p.unlink() if p.is_file() else p.rmdir()
    before = _tree(dataset)
    # another frame size, which a fresh info.json would describe while the stored episodes are 32x32
    code, _, err = _ingest_next(dataset, "--image-size", "16")
    assert code == 1
    assert err.splitlines() == [
        f"ERROR: {dataset}: holds dataset files but no meta/info.json; refused (restore it, or write to another folder)"
    ]
    assert _tree(dataset) == before  # no info.json, no lock, no staging folder


def _edit_info(ds: Path, edit: dict[str, Any], drop: str | None = None) -> None:
    info = json.loads((ds / fmt.INFO).read_text())
    info.update(edit)
    if drop:
        del info[drop]
    (ds / fmt.INFO).write_text(json.dumps(info))


BAD_INFO = [
    ({}, "cameras", "'cameras' must map camera names to their frame size and codec"),
    ({"cameras": ["camera_front"]}, None, "'cameras' must map camera names to their frame size and codec"),
    ({"cameras": {"../x": {"height": 32, "width": 32, "codec": "jpeg"}}}, None,
     "camera name '../x' is not a plain name (letters, digits, _ . -)"),
    ({"cameras": {"camera_front": {"height": 32, "width": "32", "codec": "jpeg"}}}, None,
     "camera camera_front: 'width' must be an integer in 1..65536, not '32'"),
    ({"cameras": {"camera_front": {"height": 32, "width": 32, "codec": "gif"}}}, None,
     "camera camera_front: 'codec' must be one of jpeg, png, not 'gif'"),
    ({"action_dim": "2"}, None, "'action_dim' must be a positive integer, not '2'"),
    ({}, "action_dim", "'action_dim' must be a positive integer, not None"),
    ({"state_dim": 0}, None, "'state_dim' must be a positive integer or null, not 0"),
    ({"fps": float("nan")}, None, "'fps' must be a number of frames/s in 0.001..10000 (or 0: not known), not nan"),
    ({"fps": -1}, None, "'fps' must be a number of frames/s in 0.001..10000 (or 0: not known), not -1"),
    ({"fps": 1e300}, None, "'fps' must be a number of frames/s in 0.001..10000 (or 0: not known), not 1e+300"),
    ({"instructions": ["a", 3]}, None, "'instructions' must be a list of non-empty strings or null"),
    ({"instructions": ["a", "a"]}, None, "'instructions' lists an instruction twice"),
    ({"ingest": "yes"}, None, "'ingest' must be an object or null"),
]  # fmt: skip


@pytest.mark.parametrize(("edit", "drop", "problem"), BAD_INFO)
def test_partial_or_ill_typed_info_json_is_one_line(
    dataset: Path, edit: dict[str, Any], drop: str | None, problem: str
) -> None:
    _edit_info(dataset, edit, drop)
    line = f"ERROR: {dataset / fmt.INFO}: {problem}"
    code, out, err = run("inspect", dataset)
    assert (code, out, err.splitlines()) == (1, "", [line])
    before = _tree(dataset)
    code, _, err = _ingest_next(dataset)
    assert (code, err.splitlines()) == (1, [line])
    assert _tree(dataset) == before


def test_feature_shapes_must_match_the_cameras(dataset: Path) -> None:
    info = json.loads((dataset / fmt.INFO).read_text())
    info["features"]["observation.images.camera_front"]["shape"] = [64, 64, 3]
    (dataset / fmt.INFO).write_text(json.dumps(info))
    with pytest.raises(DatasetError) as err:
        open_dataset(dataset)
    assert str(err.value) == (
        f"{dataset / fmt.INFO}: features['observation.images.camera_front'] has shape [64, 64, 3], "
        "the metadata says [32, 32, 3]"
    )


def _edit_manifest(ds: Path, column: str, values: list[Any], type_: pa.DataType | None = None) -> None:
    table = pq.read_table(ds / fmt.EPISODES)
    i = table.column_names.index(column)
    field = table.schema.field(column)
    table = table.set_column(i, field.with_type(type_) if type_ else field, pa.array(values, type_ or field.type))
    pq.write_table(table, ds / fmt.EPISODES)


def test_data_file_outside_the_dataset_is_never_opened(dataset: Path, tmp_path: Path) -> None:
    first = fmt.data_file(0)
    outside = tmp_path / "elsewhere" / "chunk-000"
    outside.mkdir(parents=True)
    (outside / "file-000.parquet").write_bytes((dataset / first).read_bytes())
    manifest = dataset / fmt.EPISODES
    template = fmt.DATA_PATH.removeprefix("data/")
    cases = [
        (f"{tmp_path}/elsewhere/{template}", f"'data_file' {str(outside / 'file-000.parquet')!r} is not a plain "
         "relative path"),
        (f"../elsewhere/{template}", "'data_file' '../elsewhere/chunk-000/file-000.parquet' is not a plain relative "
         "path"),
        (f"link/{template}", "'data_file' 'link/chunk-000/file-000.parquet' resolves outside the dataset folder"),
        (f"loop-a/{template}", "'data_file' 'loop-a/chunk-000/file-000.parquet' cannot be resolved"),
    ]  # fmt: skip
    (dataset / "link").symlink_to(tmp_path / "elsewhere")
    (dataset / "loop-a").symlink_to(dataset / "loop-b")
    (dataset / "loop-b").symlink_to(dataset / "loop-a")
    for value, problem in cases:
        _edit_info(dataset, {"data_path": value})
        code, out, err = run("inspect", dataset)
        assert (code, out) == (1, "") and err.startswith(f"ERROR: {manifest}: row 0: {problem}"), (value, err)
        assert len(err.splitlines()) == 1, err
        code, _, err = _ingest_next(dataset)
        assert code == 1 and err.startswith(f"ERROR: {manifest}: row 0: {problem}") and len(err.splitlines()) == 1
    # a template may name only the chunk and file indices
    for value in ["data/{chunk_index.__class__}/{file_index}.parquet", "data/{0}/{chunk_index}{file_index}.parquet",
                  "data/{chunk_index}.json"]:  # fmt: skip
        _edit_info(dataset, {"data_path": value})
        code, out, err = run("inspect", dataset)
        assert code == 1 and err.startswith(f"ERROR: {dataset / fmt.INFO}: 'data_path' "), err
    # a symlink that stays inside the dataset is a path like any other
    (dataset / "inside").symlink_to(dataset / "data")
    _edit_info(dataset, {"data_path": f"inside/{template}"})
    assert len(open_dataset(dataset).episode(0)) == 6


@pytest.mark.parametrize(
    ("column", "values", "type_", "problem"),
    [
        ("episode_index", [0, 5], None, "row 1: 'episode_index' is 5, expected 1 (the row's position)"),
        ("length", [6, 0], None, "row 1: 'length' must be a positive integer, not 0"),
        ("source_sha256", [None, "x"], None, "row 0: 'source_sha256' is missing"),
        ("end_ns", [0, 0], None, "row 0: 'start_ns'..'end_ns' (1700000000000000000..0) is not a time span"),
        ("task_confidence", [float("nan"), None], None, "row 0: 'task_confidence' nan is not in [0, 1]"),
        ("length", ["6", "7"], pa.string(), "manifest column 'length' is string, expected int64"),
    ],
)
def test_ill_typed_manifest_rows_are_one_line(
    dataset: Path, column: str, values: list[Any], type_: pa.DataType | None, problem: str
) -> None:
    _edit_manifest(dataset, column, values, type_)
    code, out, err = run("inspect", dataset)
    assert (code, out, err.splitlines()) == (1, "", [f"ERROR: {dataset / fmt.EPISODES}: {problem}"])


def test_a_data_file_without_the_promised_columns_is_one_line(dataset: Path) -> None:
    path = dataset / fmt.data_file(1)
    pq.write_table(pq.read_table(path).drop_columns(["action"]), path)
    ds = open_dataset(dataset)
    with pytest.raises(DatasetError) as err:
        ds.episode(1)
    assert str(err.value) == f"{path}: episode 1: lacks column 'action', a feature {dataset / fmt.INFO} declares"


def test_a_refused_run_leaves_no_folder_no_lock_no_staging(tmp_path: Path, dataset: Path) -> None:
    bad = tmp_path / "bad.bag"
    bad.write_bytes(b"not a bag at all " * 200)
    fresh = tmp_path / "new" / "ds"
    code, _, err = run("-q", "ingest", bad, "--out", fresh, "-j", "1")
    assert code == 1 and err.startswith(f"ERROR: {bad}: ") and err.count("\n") == 1
    assert not (tmp_path / "new").exists()
    # other options into an existing dataset: refused, and the dataset is exactly as it was
    before = _tree(dataset)
    code, _, err = _ingest_next(dataset, "--image-size", "16")
    assert code == 1 and err.startswith(f"ERROR: {dataset}: was written with other ingest options (")
    assert _tree(dataset) == before
    # an output under a regular file
    code, _, err = run("-q", "ingest", tmp_path / "next.bag", "--out", bad / "ds", "-j", "1")
    assert (code, err.splitlines()) == (1, [f"ERROR: {bad}: exists and is not a folder"])


def test_a_held_lock_refuses_a_second_writer_and_is_removed_on_close(dataset: Path) -> None:
    fingerprint = json.loads((dataset / fmt.INFO).read_text())["ingest"]
    with DatasetWriter(dataset, fingerprint):
        assert (dataset / fmt.LOCK).exists()
        with pytest.raises(DatasetError) as err:
            DatasetWriter(dataset, fingerprint)
        assert str(err.value) == f"{dataset}: another forgevla process is writing this dataset"
        assert (dataset / fmt.LOCK).exists()  # the refused writer leaves the holder's lock alone
    assert not (dataset / fmt.LOCK).exists()
    # a lock file left by an older version (or replaced while waiting) is taken over, then removed
    (dataset / fmt.LOCK).write_text("")
    with DatasetWriter(dataset, fingerprint) as w:
        assert os.stat(dataset / fmt.LOCK).st_ino == os.fstat(w._lock.fileno()).st_ino
    assert not (dataset / fmt.LOCK).exists()


def test_inspect_says_what_a_folder_is_not(tmp_path: Path, dataset: Path) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    code, out, err = run("inspect", empty)
    assert (code, out, err.splitlines()) == (
        1,
        "",
        [f"ERROR: {empty}: not a forgevla dataset (no meta/info.json) and holds no logs"],
    )
    (dataset / fmt.INFO).unlink()
    code, out, err = run("inspect", dataset)
    assert (code, out, err.splitlines()) == (1, "", [f"ERROR: {dataset}: not a forgevla dataset (no meta/info.json)"])
    # a good dataset and a folder of logs beside a bad one: both reported, the bad one named, exit 1
    code, out, err = run("inspect", tmp_path / "logs", empty, "--json")
    assert code == 1 and len(json.loads(out)) == 2 and err.count("ERROR") == 1
