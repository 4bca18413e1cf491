"""forgevla's datasets open in LeRobot's own ``LeRobotDataset`` (0.4.4, in its own venv: ``make setup-lerobot``),
frame for frame as forgevla reads them; and a dataset LeRobot's own writer made ingests into forgevla.

Each dataset is made here through the command line: an ingest of real ROS 2 logs, the triplets
``forgevla annotate`` writes from them, and a seed set ``forgevla simulate --annotated`` renders.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from forgevla_cli.dataset import format as fmt
from forgevla_cli.dataset.reader import open_dataset
from forgevla_cli.imaging import decode_image
from tests.cli.test_cli import run
from tests.compat.lerobot import read_with_lerobot, write_with_lerobot
from tests.conftest import TASK_TOML, write_task_logs


def assert_same_as_lerobot(root: Path) -> dict[str, np.ndarray]:
    """Every item LeRobot reads from ``root`` against forgevla's reader: frames, actions, states,
    timestamps (frame_index / fps), global, frame and episode indices, episode spans and tasks."""
    ours = open_dataset(root)
    theirs = read_with_lerobot(root)
    assert int(theirs["num_items"]) == ours.num_samples and int(theirs["total_episodes"]) == len(ours)
    assert float(theirs["fps"]) == ours.fps
    lo, hi = theirs["episodes.dataset_from_index"], theirs["episodes.dataset_to_index"]
    k = 0
    for ep in ours.episodes():
        n = len(ep)
        assert (lo[ep.index], hi[ep.index]) == (k, k + n)
        rows = slice(k, k + n)
        assert list(theirs["episode_index"][rows]) == [ep.index] * n
        assert list(theirs["index"][rows]) == list(range(k, k + n))
        assert list(theirs["frame_index"][rows]) == list(range(n))
        assert np.allclose(theirs["timestamp"][rows], np.arange(n) / ours.fps, atol=1e-5)
        assert np.array_equal(theirs["action"][rows], ep.actions)
        if ep.states is not None:
            assert np.array_equal(theirs["observation.state"][rows], ep.states)
        task = ep.task if ep.task is not None else fmt.NO_TASK
        assert list(theirs["task"][rows]) == [task] * n, (ep.index, ep.task)
        for cam, frames in ep.encoded_images.items():
            mine = np.stack([decode_image(b) for b in frames])
            diff = np.abs(theirs[fmt.IMAGE_PREFIX + cam][rows].astype(int) - mine.astype(int))
            assert diff.max() <= 1, (cam, diff.max())  # PIL's and OpenCV's libjpeg may round an IDCT apart
        k += n
    return theirs


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Logs of 3 tasks ingested, a classifier trained on seed logs, and the triplets it annotates."""
    root = tmp_path_factory.mktemp("lerobot-site")
    labels = write_task_logs(root / "seed-logs", tasks=3, per_task=3, seed=1)
    write_task_logs(root / "logs", tasks=3, per_task=2, seed=5)
    (root / "forgevla.toml").write_text(TASK_TOML)
    assert run("-q", "ingest", "logs", "--out", "episodes", "-j", "1", cwd=root)[0] == 0
    code, _, err = run("-q", "train-classifier", "seed-logs", "--labels", labels, "--out", "c.pt", "--epochs", "6",
                       "-j", "1", cwd=root)  # fmt: skip
    assert code == 0, err
    code, _, err = run("-q", "annotate", "episodes", "--out", "triplets", "--classifier", "c.pt", "--min-confidence",
                       "0", cwd=root)  # fmt: skip
    assert code == 0, err
    return root


def test_lerobot_reads_our_ingest_output(site: Path) -> None:
    theirs = assert_same_as_lerobot(site / "episodes")
    assert set(theirs["task"]) == {fmt.NO_TASK}  # an archive not yet annotated: the placeholder task


def test_lerobot_reads_our_triplets_with_their_instructions(site: Path) -> None:
    theirs = assert_same_as_lerobot(site / "triplets")
    tasks = json.loads(str(theirs["tasks_json"]))
    assert list(tasks) == open_dataset(site / "triplets").instructions  # task_index = the classifier's index


def test_lerobot_reads_our_simulated_seed_set(tmp_path: Path) -> None:
    code, _, err = run("-q", "simulate", "--suite", "tabletop-reach", "--tasks", "0,1", "-n", "2", "--annotated",
                       "--seed", "3", "--out", tmp_path / "seed", "-j", "1")  # fmt: skip
    assert code == 0, err
    theirs = assert_same_as_lerobot(tmp_path / "seed")
    assert len(set(theirs["task"])) == 2
    stats = json.loads((tmp_path / "seed" / fmt.STATS).read_text())
    assert np.allclose(stats["action"]["mean"], theirs["action"].mean(0), atol=1e-5)


def test_a_dataset_lerobots_writer_made_ingests_trains_and_annotates(tmp_path: Path, site: Path) -> None:
    rng = np.random.default_rng(0)
    lengths = [14, 16, 13]
    n = sum(lengths)
    frames = rng.integers(0, 255, (n, 32, 32, 3), dtype=np.uint8)
    spec = {
        "fps": 10,
        "episode_lengths": np.array(lengths),
        "tasks": np.array(["do task 0", "do task 1", "do task 0"]),
        "action": rng.normal(size=(n, 2)).astype(np.float32),
        "state": rng.normal(size=(n, 3)).astype(np.float32),
        "images_front": frames,
    }
    made = write_with_lerobot(tmp_path / "made", spec)
    ds = open_dataset(made)
    assert ds.layout == "lerobot" and ds.instructions == ["do task 0", "do task 1"]
    code, out, err = run("inspect", made)
    assert code == 0 and "LeRobot v3.0 (written by another tool)" in out, err
    for keep, folder in ((True, "labelled"), (False, "archive")):
        flags = () if keep else ("--drop-tasks",)
        code, _, err = run("-q", "ingest", made, "--out", tmp_path / folder, *flags)
        assert code == 0, err
        got = open_dataset(tmp_path / folder)
        assert [r["task"] for r in got.rows] == (["do task 0", "do task 1", "do task 0"] if keep else [None] * 3)
        k = 0
        for ep, length in zip(got.episodes(), lengths, strict=True):
            decoded = np.stack([decode_image(b) for b in ep.encoded_images["front"]])
            assert np.array_equal(decoded, frames[k : k + length])
            assert np.array_equal(ep.actions, spec["action"][k : k + length])
            assert np.array_equal(ep.states, spec["state"][k : k + length])
            assert np.array_equal(ep.timestamps, np.round(np.arange(length) / 10 * 1e9).astype(np.int64))
            k += length
        assert_same_as_lerobot(tmp_path / folder)  # and LeRobot reads what forgevla made of its dataset
    code, out, _ = run("ingest", made, "--out", tmp_path / "labelled", "--json")
    assert code == 0 and json.loads(out)["files_skipped"] == 3  # episodes already there are skipped
    # the labelled LeRobot dataset as a seed set, and the unlabelled copy annotated with its classifier
    code, _, err = run("-q", "train-classifier", made, "--out", tmp_path / "c.pt", "--epochs", "2", "-j", "1")
    assert code == 0, err
    code, _, err = run("-q", "annotate", made, "--out", tmp_path / "triplets", "--classifier", tmp_path / "c.pt",
                       "--min-confidence", "0")  # fmt: skip
    assert code == 0, err
    triplets = open_dataset(tmp_path / "triplets")
    assert len(triplets) == 3 and {r["task"] for r in triplets.rows} <= {"do task 0", "do task 1"}
    assert_same_as_lerobot(tmp_path / "triplets")


def test_a_lerobot_video_dataset_ingests_frame_for_frame(tmp_path: Path) -> None:
    """Video features: each frame decoded as LeRobot's reader decodes it (the same PyAV), kept as PNG."""
    lengths = [12, 9]
    n = sum(lengths)
    y, x = np.mgrid[0:32, 0:32]
    frames = np.stack([np.stack([(x * 8 + k * 4) % 256, (y * 8) % 256, np.full_like(x, 40 + 5 * k)], -1)
                       for k in range(n)]).astype(np.uint8)  # fmt: skip
    rng = np.random.default_rng(2)
    spec = {
        "fps": 10,
        "episode_lengths": np.array(lengths),
        "tasks": np.array(["do task 0", "do task 1"]),
        "action": rng.normal(size=(n, 2)).astype(np.float32),
        "images_front": frames,
    }
    made = write_with_lerobot(tmp_path / "video", spec, videos=True)
    theirs = read_with_lerobot(made)
    ds = open_dataset(made)
    assert ds.layout == "lerobot" and ds.info["cameras"]["front"]["video"] is True
    mine = np.stack([decode_image(b) for ep in ds.episodes() for b in ep.encoded_images["front"]])
    assert np.abs(mine.astype(int) - theirs["observation.images.front"].astype(int)).max() <= 1
    assert np.abs(mine.astype(int) - frames.astype(int)).mean() < 8  # h264 is lossy, but these are the frames
    assert run("-q", "ingest", made, "--out", tmp_path / "ingested")[0] == 0
    got = np.stack([decode_image(b) for ep in open_dataset(tmp_path / "ingested").episodes()
                    for b in ep.encoded_images["front"]])  # fmt: skip
    assert np.array_equal(got, mine)  # PNG: exactly the decoded frames
    assert_same_as_lerobot(tmp_path / "ingested")
