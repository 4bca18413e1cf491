"""A dataset given to ``forgevla ingest`` is verified before it is trusted: frame times in order, finite states
and actions, metadata that says what the data holds (shapes, codec, fps, features, tasks). Each bad input is
one line naming the file and the episode, and the output archive is left exactly as it was; a dataset that
grew adds only its new episodes, whatever else of its metadata changed.

The inputs are made here: real logs ingested by forgevla (its own LeRobot v3.0 layout), and the same datasets
with forgevla's own fields taken out (a plain LeRobot v3.0 dataset, as another writer leaves it), then
damaged by hand.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest

from forgevla_cli.dataset import format as fmt
from forgevla_cli.dataset.reader import open_dataset
from forgevla_cli.dataset.verify import episode_sha256, frames_problem, image_header, timestamps_problem
from forgevla_cli.logs.writers import open_log_writer
from tests.cli.test_cli import run
from tests.conftest import CAMERA, MS, T0, write_basic_log
from tests.fuzz.corpus import as_lerobot

CAM = fmt.IMAGE_PREFIX + "camera_front"


def tree_sha256(root: Path) -> str:
    """Every path under ``root`` and every file's bytes, hashed (a folder that does not exist hashes too)."""
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")) if root.exists() else []:
        h.update(str(p.relative_to(root)).encode() + b"\0")
        if p.is_file():
            h.update(hashlib.sha256(p.read_bytes()).digest())
    return h.hexdigest()


def ingest_logs(logs: list[Path], out: Path) -> Path:
    folder = out.parent / f"{out.name}-logs"
    folder.mkdir()
    for log in logs:
        shutil.copy(log, folder / log.name)
    code, _, err = run("-q", "ingest", folder, "--out", out, "-j", "1")
    assert code == 0, err
    return out


@pytest.fixture(scope="module")
def made(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Four real logs; forgevla datasets of logs 0-1 (``ours-01``), 0-2 (``ours-012``) and 2-3
    (``ours-23``), each also as another writer's (``lerobot-...``); and an archive of ``lerobot-01``."""
    root = tmp_path_factory.mktemp("verify")
    logs = [write_basic_log(root / f"{i}.bag", "ros1", frames=6 + i) for i in range(4)]
    for name, picks in (("01", [0, 1]), ("012", [0, 1, 2]), ("23", [2, 3])):
        ingest_logs([logs[i] for i in picks], root / f"ours-{name}")
        as_lerobot(root / f"ours-{name}", root / f"lerobot-{name}")
    code, _, err = run("-q", "ingest", root / "lerobot-01", "--out", root / "archive")
    assert code == 0, err
    return root


@pytest.fixture
def archive(made: Path, tmp_path: Path) -> Path:
    """A fresh copy of the good archive (two episodes from ``lerobot-01``)."""
    return Path(shutil.copytree(made / "archive", tmp_path / "archive"))


def copy(made: Path, name: str, tmp_path: Path) -> Path:
    return Path(shutil.copytree(made / name, tmp_path / name))


def edit_info(root: Path, edit: Callable[[dict[str, Any]], None]) -> None:
    info = json.loads((root / fmt.INFO).read_text())
    edit(info)
    (root / fmt.INFO).write_text(json.dumps(info))


def edit_data(root: Path, episode: int, edit: Callable[[pa.Table], pa.Table]) -> Path:
    path = root / fmt.data_file(episode)
    pq.write_table(edit(pq.read_table(path)), path)
    return path


def replace_column(table: pa.Table, name: str, values: Any) -> pa.Table:
    field = table.schema.field(name)
    return table.set_column(table.schema.get_field_index(name), field, pa.array(values, field.type))


def vectors_with(table: pa.Table, name: str, frame: int, component: int, value: float) -> pa.Table:
    values = np.stack(table.column(name).to_numpy(zero_copy_only=False)).astype(np.float32)
    values[frame, component] = value
    return replace_column(table, name, list(values))


def refused(source: Path, archive: Path, *extra: str) -> str:
    """Ingest ``source`` into ``archive``: exit 1, one error line (returned), the archive exactly as it was."""
    before = tree_sha256(archive)
    code, out, err = run("-q", "ingest", source, "--out", archive, *extra)
    lines = err.splitlines()
    assert (code, out, len(lines)) == (1, "", 1), (code, out, err)
    assert lines[0].startswith("ERROR: ")
    assert tree_sha256(archive) == before
    return lines[0].removeprefix("ERROR: ")


def frames_in(archive: Path) -> int:
    return open_dataset(archive).num_samples


# -- the data ---------------------------------------------------------------------------------------------
def _backwards(table: pa.Table, name: str) -> pa.Table:
    values = table.column(name).to_numpy().copy()
    values[3], values[4] = values[4], values[3]
    return replace_column(table, name, values)


@pytest.mark.parametrize("layout", ["lerobot", "ours"])
def test_timestamps_that_go_back_are_refused_naming_file_and_episode(
    made: Path, archive: Path, tmp_path: Path, layout: str
) -> None:
    source = copy(made, f"{layout}-23", tmp_path)
    column = "timestamp" if layout == "lerobot" else fmt.LOG_TIME
    path = edit_data(source, 1, lambda t: _backwards(t, column))
    line = refused(source, archive)
    assert line.startswith(f"{path}: episode 1: timestamps decrease at frame 4"), line
    # the archive stays good: every later command still reads it
    assert run("-q", "inspect", archive)[0] == 0 and frames_in(archive) == 6 + 7


@pytest.mark.parametrize(
    ("column", "value"), [(fmt.STATE, float("nan")), (fmt.ACTION, float("inf")), (fmt.ACTION, -float("inf"))]
)
def test_non_finite_states_and_actions_are_refused(
    made: Path, archive: Path, tmp_path: Path, column: str, value: float
) -> None:
    source = copy(made, "lerobot-23", tmp_path)
    path = edit_data(source, 0, lambda t: vectors_with(t, column, 2, 1, value))
    line = refused(source, archive)
    assert line == f"{path}: episode 0: {column} is {value} at frame 2 (component 1); every value must be finite"
    assert "nan" not in (archive / fmt.STATS).read_text().lower()


def test_a_float64_beyond_float32s_range_is_refused_as_infinite(made: Path, archive: Path, tmp_path: Path) -> None:
    source = copy(made, "lerobot-23", tmp_path)

    def widen(t: pa.Table) -> pa.Table:
        values = np.stack(t.column(fmt.ACTION).to_numpy(zero_copy_only=False)).astype(np.float64)
        values[1, 0] = 1e300
        return t.set_column(t.schema.get_field_index(fmt.ACTION), fmt.ACTION, pa.array(list(values)))

    path = edit_data(source, 0, widen)
    assert refused(source, archive) == (
        f"{path}: episode 0: action is inf at frame 1 (component 0); every value must be finite"
    )


def test_a_run_that_is_refused_commits_none_of_the_good_episodes_before(
    made: Path, archive: Path, tmp_path: Path
) -> None:
    source = copy(made, "lerobot-23", tmp_path)  # two new episodes: 0 good, 1 bad
    edit_data(source, 1, lambda t: vectors_with(t, fmt.ACTION, 0, 0, float("nan")))
    refused(source, archive)
    code, out, err = run("-q", "ingest", source, "--out", archive, "--keep-going", "--json")
    assert code == 1 and len(err.splitlines()) == 1, err
    report = json.loads(out)
    assert (report["files_ok"], report["files_failed"]) == (1, 1)
    assert frames_in(archive) == 6 + 7 + 8  # with --keep-going the good one goes in alone


# -- metadata against the data ----------------------------------------------------------------------------
def _shape(feature: str, shape: list[int]) -> Callable[[dict[str, Any]], None]:
    def edit(info: dict[str, Any]) -> None:
        info["features"][feature]["shape"] = shape

    return edit


def test_declared_frame_size_over_frames_of_another_is_refused(made: Path, archive: Path, tmp_path: Path) -> None:
    source = copy(made, "lerobot-23", tmp_path)
    edit_info(source, _shape(CAM, [16, 16, 3]))
    line = refused(source, archive)
    assert line == (
        f"{source / fmt.data_file(0)}: episode 0: camera 'camera_front' frame 0 is 32x32, the metadata declares "
        f"16x16 (width x height) ({source / fmt.INFO})"
    )


def test_our_own_layouts_declared_size_and_codec_are_checked_too(made: Path, archive: Path, tmp_path: Path) -> None:
    source = copy(made, "ours-23", tmp_path)

    def png(info: dict[str, Any]) -> None:
        info["cameras"]["camera_front"]["codec"] = "png"

    edit_info(source, png)
    line = refused(source, archive)
    assert line == (
        f"{source / fmt.data_file(0)}: episode 0: camera 'camera_front' frame 0 is JPEG, the metadata declares "
        f"PNG ({source / fmt.INFO})"
    )

    def small(info: dict[str, Any]) -> None:
        info["cameras"]["camera_front"].update(height=16, width=16, codec="jpeg")
        info["features"][CAM]["shape"] = [16, 16, 3]

    edit_info(source, small)
    assert "frame 0 is 32x32, the metadata declares 16x16" in refused(source, archive)


def test_another_writers_jpeg_frames_are_declared_jpeg_in_the_archive(made: Path, tmp_path: Path) -> None:
    code, _, err = run("-q", "ingest", made / "lerobot-01", "--out", tmp_path / "a")
    assert code == 0, err
    assert open_dataset(tmp_path / "a").info["cameras"]["camera_front"]["codec"] == "jpeg"


def test_a_frame_that_is_no_image_or_of_another_codec_than_its_neighbours(
    made: Path, archive: Path, tmp_path: Path
) -> None:
    source = copy(made, "lerobot-23", tmp_path)
    ok, buf = cv2.imencode(".png", np.zeros((32, 32, 3), np.uint8))
    assert ok

    def swap(t: pa.Table, frame: bytes) -> pa.Table:
        col = t.column(CAM).combine_chunks()
        frames = col.field("bytes").to_pylist()
        frames[2] = frame
        array = pa.StructArray.from_arrays([pa.array(frames, pa.binary()), col.field("path")], fields=list(col.type))
        return t.set_column(t.schema.get_field_index(CAM), t.schema.field(CAM), array)

    edit_data(source, 0, lambda t: swap(t, buf.tobytes()))
    assert "camera 'camera_front' frame 2 is PNG, the metadata has earlier frames in JPEG" in refused(source, archive)
    edit_data(source, 0, lambda t: swap(t, b"GIF89a" + bytes(40)))
    assert "camera 'camera_front' frame 2 is neither a JPEG nor a PNG image" in refused(source, archive)


def test_a_state_declared_wider_than_the_data_is_refused(made: Path, archive: Path, tmp_path: Path) -> None:
    source = copy(made, "lerobot-23", tmp_path)
    edit_info(source, _shape(fmt.STATE, [20]))
    line = refused(source, archive)
    assert line == (
        f"{source / fmt.data_file(0)}: episode 0: column 'observation.state' holds 2-D vectors, the metadata "
        "declares 20"
    )


def test_a_declared_feature_without_its_column_is_refused(made: Path, archive: Path, tmp_path: Path) -> None:
    source = copy(made, "lerobot-23", tmp_path)

    def velocity(info: dict[str, Any]) -> None:
        info["features"]["observation.velocity"] = {"dtype": "float32", "shape": [2], "names": None}

    edit_info(source, velocity)
    line = refused(source, archive)
    assert line == (
        f"{source / fmt.data_file(0)}: episode 0: lacks column 'observation.velocity', a feature "
        f"{source / fmt.INFO} declares"
    )


@pytest.mark.parametrize("fps", [0, 1e300, -10, 1e-6])
def test_an_fps_out_of_range_is_refused(made: Path, archive: Path, tmp_path: Path, fps: float) -> None:
    source = copy(made, "lerobot-23", tmp_path)
    edit_info(source, lambda info: info.update(fps=fps))
    assert refused(source, archive) == (
        f"{source / fmt.INFO}: 'fps' must be a number of frames/s in 0.001..10000, not {fps!r}"
    )


def test_an_fps_the_frame_times_contradict_is_refused(made: Path, archive: Path, tmp_path: Path) -> None:
    source = copy(made, "ours-23", tmp_path)  # its frames are the log's, 100 ms apart
    edit_info(source, lambda info: info.update(fps=30))
    assert refused(source, archive) == (
        f"{source / fmt.data_file(0)}: episode 0: its frame times say 10 frames/s, {source / fmt.INFO} declares fps 30"
    )


def test_a_missing_or_short_task_table_is_refused(made: Path, archive: Path, tmp_path: Path) -> None:
    source = copy(made, "lerobot-23", tmp_path)
    (source / fmt.TASKS).unlink()
    assert refused(source, archive) == (
        f"{source / fmt.TASKS}: missing, and the episodes table names the tasks of its episodes"
    )
    source = copy(made, "ours-23", tmp_path / "other")
    pq.write_table(pa.table({"task_index": pa.array([0], pa.int64()), "task": ["something else"]}), source / fmt.TASKS)
    assert refused(source, archive) == (
        f"{source / fmt.EPISODES}: row 0: episode 0 has task '{fmt.NO_TASK}', which {source / fmt.TASKS} does not hold"
    )


# -- identity -----------------------------------------------------------------------------------------------
def ingested(source: Path, archive: Path) -> dict[str, Any]:
    code, out, err = run("ingest", source, "--out", archive, "--json")
    assert code == 0, err
    return dict(json.loads(out))


def test_a_grown_dataset_adds_only_its_new_episodes(made: Path, archive: Path) -> None:
    report = ingested(made / "lerobot-012", archive)
    assert (report["files_ok"], report["files_skipped"], report["episodes"]) == (1, 2, 1)
    assert len(open_dataset(archive)) == 3
    assert ingested(made / "lerobot-012", archive)["files_skipped"] == 3 and len(open_dataset(archive)) == 3


def test_metadata_that_does_not_touch_the_data_changes_no_identity(made: Path, archive: Path, tmp_path: Path) -> None:
    source = copy(made, "lerobot-01", tmp_path)
    edit_info(source, lambda info: info.update(robot_type="koch", total_tasks=1, data_files_size_in_mb=5))
    pq.write_table(pq.read_table(source / fmt.EPISODES).drop_columns(["stats/action/mean"]), source / fmt.EPISODES)
    report = ingested(source, archive)
    assert (report["files_ok"], report["files_skipped"]) == (0, 2) and len(open_dataset(archive)) == 2
    # an episode whose content changed is another episode
    edit_data(source, 1, lambda t: vectors_with(t, fmt.ACTION, 0, 0, 123.0))
    assert ingested(source, archive)["files_ok"] == 1 and len(open_dataset(archive)) == 3


def test_the_identity_covers_every_part_of_the_content() -> None:
    stamps, acts, states = np.arange(3, dtype=np.int64), np.zeros((3, 2), np.float32), np.ones((3, 1), np.float32)
    images = {"front": [b"a", b"b", b"c"]}
    base = episode_sha256(0, stamps, acts, states, images)
    changed = [
        episode_sha256(1, stamps, acts, states, images),
        episode_sha256(0, stamps + 1, acts, states, images),
        episode_sha256(0, stamps, acts + 1, states, images),
        episode_sha256(0, stamps, acts, None, images),
        episode_sha256(0, stamps, acts, states, {"front": [b"a", b"b", b"d"]}),
        episode_sha256(0, stamps, acts, states, {"front": [b"ab", b"", b"c"]}),
        episode_sha256(0, stamps, acts, states, {"back": [b"a", b"b", b"c"]}),
    ]
    assert base == episode_sha256(0, stamps.copy(), acts.copy(), states.copy(), {"front": [b"a", b"b", b"c"]})
    assert len({base, *changed}) == 1 + len(changed)


# -- the checks themselves, and logs ----------------------------------------------------------------------
def test_image_headers_are_read_from_the_bytes() -> None:
    for ext, codec in ((".jpg", "jpeg"), (".png", "png")):
        for shape, channels in (((12, 20, 3), 3), ((12, 20), 1)):
            ok, buf = cv2.imencode(ext, np.zeros(shape, np.uint8))
            assert ok and image_header(buf.tobytes()) == (codec, 12, 20, channels)
    ok, buf = cv2.imencode(".png", np.zeros((5, 7, 4), np.uint8))
    assert ok and image_header(buf.tobytes()) == ("png", 5, 7, 4)
    ok, buf = cv2.imencode(".jpg", np.zeros((9, 4, 3), np.uint8), [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])
    assert ok and image_header(buf.tobytes()) == ("jpeg", 9, 4, 3)
    for junk in (b"", b"\xff\xd8", b"\xff\xd8\xff\xe0\xff\xff", b"\x89PNG\r\n\x1a\n" + bytes(8), b"GIF89a"):
        assert image_header(junk) is None
    assert frames_problem("c", [buf.tobytes()], "jpeg", 9, 4, 1) == (
        "camera 'c' frame 0 has 3 channel(s), the metadata declares 1"
    )
    assert timestamps_problem(np.array([0, 5, 5, 9], np.int64)) is None  # equal times are allowed


def test_a_log_with_a_non_finite_action_is_refused_and_writes_nothing(tmp_path: Path) -> None:
    path = tmp_path / "nan.bag"
    jpeg = cv2.imencode(".jpg", np.zeros((8, 8, 3), np.uint8))[1].tobytes()
    with open_log_writer(path, "ros1") as w:
        for k in range(5):
            stamp = T0 + k * 100 * MS
            w.write(CAMERA, stamp, w.compressed_image(stamp, jpeg))
            w.write("/action", stamp, w.float_array([float("nan") if k == 3 else 0.0, 1.0]))
    code, _, err = run("-q", "ingest", path, "--out", tmp_path / "out", "-j", "1")
    assert code == 1 and len(err.splitlines()) == 1, err
    assert err == f"ERROR: {path}: episode 0: action is nan at frame 3 (component 0); every value must be finite\n"
    assert not (tmp_path / "out").exists()


def test_every_later_command_reads_an_archive_the_verified_ingest_wrote(made: Path, archive: Path) -> None:
    ds = open_dataset(archive)
    eps = list(ds.episodes())
    assert [len(e) for e in eps] == [6, 7]
    for ep in eps:
        assert np.isfinite(ep.actions).all() and (np.diff(ep.timestamps) > 0).all()
    stats = json.loads((archive / fmt.STATS).read_text())
    assert stats[fmt.ACTION]["count"] == [13]
    mask = pc.equal(pq.read_table(archive / fmt.data_file(1)).column("episode_index"), 1)
    assert pc.all(mask).as_py()


def test_ragged_or_wider_vectors_are_refused_not_reshaped() -> None:
    from forgevla_cli.dataset.reader import fixed_vectors
    from forgevla_cli.errors import DatasetError

    ragged = pa.table({"a": pa.array([[1.0] * 15, [2.0] * 17], pa.list_(pa.float32()))})
    with pytest.raises(DatasetError, match=r"holds vectors of \[15, 17\] items, the metadata says 16"):
        fixed_vectors(ragged, "a", 16)
    wide = pa.table({"a": pa.FixedSizeListArray.from_arrays(pa.array(np.zeros(32, np.float32)), 16)})
    with pytest.raises(DatasetError, match="holds 16-D vectors, the metadata declares 20"):
        fixed_vectors(wide, "a", 20)
    assert fixed_vectors(wide, "a", 16).shape == (2, 16)


def test_a_dataset_the_archive_cannot_take_is_refused_before_any_commit(
    made: Path, archive: Path, tmp_path: Path
) -> None:
    small = tmp_path / "small"
    code, _, err = run("-q", "ingest", made / "ours-23-logs", "--out", small, "--image-size", "16", "-j", "1")
    assert code == 0, err
    # lerobot-23 alone would go in; beside a dataset of another frame size, neither does
    before = tree_sha256(archive)
    code, _, err = run("-q", "ingest", made / "lerobot-23", small, "--out", archive)
    assert code == 1 and len(err.splitlines()) == 1 and "camera camera_front is 16x16" in err, err
    assert tree_sha256(archive) == before
