"""Datasets LeRobot's own writer made (0.4.4, in its venv: ``make setup-lerobot``), given to ``forgevla ingest``:
one that grew by an episode, or whose metadata changed, adds only what is new; one whose values or metadata
are wrong is refused in one line naming the file and the episode, the archive left exactly as it was."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from forgevla_cli.dataset import format as fmt
from forgevla_cli.dataset.reader import open_dataset
from tests.cli.test_cli import run
from tests.compat.lerobot import write_with_lerobot
from tests.dataset.test_verify import edit_info, refused, replace_column

LENGTHS = [9, 11, 10, 8]


def spec(episodes: int, nan_at: int | None = None) -> dict[str, object]:
    """The first ``episodes`` episodes of one recording (the same frames, actions and states whatever the
    count, so a longer dataset is the shorter one grown)."""
    rng = np.random.default_rng(3)
    n_all = sum(LENGTHS)
    frames = rng.integers(0, 255, (n_all, 24, 24, 3), dtype=np.uint8)
    action = rng.normal(size=(n_all, 2)).astype(np.float32)
    state = rng.normal(size=(n_all, 3)).astype(np.float32)
    if nan_at is not None:
        action[nan_at, 1] = np.nan
    n = sum(LENGTHS[:episodes])
    return {
        "fps": 10,
        "episode_lengths": np.array(LENGTHS[:episodes]),
        "tasks": np.array([f"do task {i % 2}" for i in range(episodes)]),
        "action": action[:n],
        "state": state[:n],
        "images_front": frames[:n],
    }


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """LeRobot-written datasets of 3 and of 4 episodes of one recording, and an archive of the first."""
    root = tmp_path_factory.mktemp("lerobot-inputs")
    write_with_lerobot(root / "three", spec(3))
    write_with_lerobot(root / "four", spec(4))
    code, _, err = run("-q", "ingest", root / "three", "--out", root / "archive")
    assert code == 0, err
    return root


@pytest.fixture
def archive(written: Path, tmp_path: Path) -> Path:
    return Path(shutil.copytree(written / "archive", tmp_path / "archive"))


def ingest_json(source: Path, archive: Path) -> dict[str, int]:
    code, out, err = run("ingest", source, "--out", archive, "--json")
    assert code == 0, err
    return dict(json.loads(out))


def test_a_grown_lerobot_dataset_adds_only_the_new_episode(written: Path, archive: Path) -> None:
    report = ingest_json(written / "four", archive)
    assert (report["files_ok"], report["files_skipped"], report["episodes"]) == (1, 3, 1)
    assert [len(e) for e in open_dataset(archive).episodes()] == LENGTHS


def test_a_metadata_edit_alone_adds_nothing(written: Path, archive: Path, tmp_path: Path) -> None:
    source = Path(shutil.copytree(written / "three", tmp_path / "three"))
    edit_info(source, lambda info: info.update(robot_type="so100"))
    report = ingest_json(source, archive)
    assert (report["files_ok"], report["files_skipped"]) == (0, 3) and len(open_dataset(archive)) == 3


def test_lerobots_nan_action_is_refused(written: Path, archive: Path, tmp_path: Path) -> None:
    write_with_lerobot(tmp_path / "nan", spec(4, nan_at=LENGTHS[0] + 4))
    line = refused(tmp_path / "nan", archive)
    assert line.endswith("episode 1: action is nan at frame 4 (component 1); every value must be finite"), line
    assert ": episode 1:" in line and line.startswith(str(tmp_path / "nan" / "data"))


def test_lerobot_timestamps_going_back_are_refused(written: Path, archive: Path, tmp_path: Path) -> None:
    source = Path(shutil.copytree(written / "four", tmp_path / "four"))
    (path,) = sorted((source / "data").glob("*/*.parquet"))  # LeRobot keeps every episode in one file

    def back(table: pa.Table) -> pa.Table:
        stamps = table.column("timestamp").to_numpy().copy()
        k = sum(LENGTHS[:3]) + 5  # episode 3, frame 5
        stamps[k] = stamps[k - 2]
        return replace_column(table, "timestamp", stamps)

    pq.write_table(back(pq.read_table(path)), path)
    line = refused(source, archive)
    assert line.startswith(f"{path}: episode 3: timestamps decrease at frame 5 (0.300000 s after 0.400000 s)"), line


def test_lerobot_metadata_contradicting_its_data_is_refused(written: Path, archive: Path, tmp_path: Path) -> None:
    source = Path(shutil.copytree(written / "four", tmp_path / "four"))
    edit_info(source, lambda info: info["features"][fmt.IMAGE_PREFIX + "front"].update(shape=[12, 12, 3]))
    assert "camera 'front' frame 0 is 24x24, the metadata declares 12x12" in refused(source, archive)
    edit_info(source, lambda info: info["features"][fmt.IMAGE_PREFIX + "front"].update(shape=[24, 24, 3]))
    edit_info(source, lambda info: info["features"][fmt.STATE].update(shape=[20]))
    assert "column 'observation.state' holds 3-D vectors, the metadata declares 20" in refused(source, archive)
    edit_info(source, lambda info: info["features"][fmt.STATE].update(shape=[3]))
    (source / fmt.TASKS).unlink()
    assert refused(source, archive).startswith(f"{source / fmt.TASKS}: missing")


def test_lerobot_data_edited_in_one_episode_is_refused_by_episode(written: Path, archive: Path, tmp_path: Path) -> None:
    source = Path(shutil.copytree(written / "four", tmp_path / "four"))
    (path,) = sorted((source / "data").glob("*/*.parquet"))  # LeRobot keeps every episode in one file
    table = pq.read_table(path)
    state = np.stack(table.column(fmt.STATE).to_numpy(zero_copy_only=False)).astype(np.float32)
    state[LENGTHS[0] + LENGTHS[1] + 2, 0] = np.inf
    pq.write_table(replace_column(table, fmt.STATE, list(state)), path)
    line = refused(source, archive)
    assert line == f"{path}: episode 2: observation.state is inf at frame 2 (component 0); every value must be finite"
