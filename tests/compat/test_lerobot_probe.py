"""The LeRobot harness itself: LeRobot's writer -> LeRobot's reader round-trips through the probe.

Fails (does not skip) without the LeRobot venv: ``make test`` builds it (``make setup-lerobot``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tests.compat.lerobot import LeRobotProbeError, read_with_lerobot, require_lerobot, run_probe, write_with_lerobot

FPS = 10
LENGTHS = [6, 8]
TASKS = ["pick up the red cube", "open the top drawer"]
H, W = 16, 16


def _frames(n: int, cam: int) -> np.ndarray:
    """Smooth images, a distinct colour per frame (so that a lossy codec keeps each one nearest to itself)."""
    yy, xx = np.mgrid[0:H, 0:W]
    ramp = (xx + yy)[..., None] / (H + W - 2) * 40 - 20
    out = []
    for i in range(n):
        colour = np.array([(37 * i + 20 * cam) % 200 + 28, (53 * i) % 200 + 28, (91 * i + 60 * cam) % 200 + 28])
        out.append(np.clip(colour + ramp, 0, 255).astype(np.uint8))
    return np.stack(out)


def _spec() -> dict[str, np.ndarray]:
    n = sum(LENGTHS)
    rng = np.random.default_rng(7)
    return {
        "fps": np.array(FPS),
        "episode_lengths": np.array(LENGTHS),
        "tasks": np.array(TASKS),
        "action": rng.standard_normal((n, 4)).astype(np.float32),
        "state": rng.standard_normal((n, 3)).astype(np.float32),
        "images_front": _frames(n, 0),
        "images_wrist": _frames(n, 1),
    }


@pytest.fixture(scope="module", autouse=True)
def _lerobot_venv() -> None:
    require_lerobot()  # raises with "run `make setup-lerobot`"


def _check_common(got: dict[str, np.ndarray], spec: dict[str, np.ndarray]) -> None:
    n = sum(LENGTHS)
    ep = np.repeat(np.arange(len(LENGTHS)), LENGTHS)
    frame = np.concatenate([np.arange(k) for k in LENGTHS])
    assert int(got["num_items"]) == n == int(got["total_frames"]) and int(got["total_episodes"]) == 2
    np.testing.assert_array_equal(got["index"], np.arange(n))
    np.testing.assert_array_equal(got["episode_index"], ep)
    np.testing.assert_array_equal(got["frame_index"], frame)
    np.testing.assert_allclose(got["timestamp"], (frame / FPS).astype(np.float32), rtol=0, atol=1e-6)
    np.testing.assert_array_equal(got["task_index"], ep)
    assert got["task"].tolist() == [TASKS[e] for e in ep]
    np.testing.assert_array_equal(got["action"], spec["action"])
    np.testing.assert_array_equal(got["observation.state"], spec["state"])
    assert float(got["fps"]) == FPS
    assert got["camera_keys"].tolist() == ["observation.images.front", "observation.images.wrist"]
    np.testing.assert_array_equal(got["episodes.episode_index"], [0, 1])
    np.testing.assert_array_equal(got["episodes.dataset_from_index"], [0, LENGTHS[0]])
    np.testing.assert_array_equal(got["episodes.dataset_to_index"], [LENGTHS[0], n])
    np.testing.assert_array_equal(got["episodes.length"], LENGTHS)
    assert json.loads(str(got["episodes.tasks"])) == [[TASKS[0]], [TASKS[1]]]
    assert json.loads(str(got["tasks_json"])) == {TASKS[0]: 0, TASKS[1]: 1}
    assert float(got["read_s"]) > 0 and str(got["lerobot_version"]) == "0.4.4"
    for arr in got.values():
        assert arr.dtype != object


def test_image_dataset_round_trips_exactly(tmp_path: Path) -> None:
    spec = _spec()
    root = write_with_lerobot(tmp_path / "ds", spec)
    assert (root / "meta" / "info.json").is_file() and (root / "data" / "chunk-000" / "file-000.parquet").is_file()
    got = read_with_lerobot(root)
    _check_common(got, spec)
    for cam in ("front", "wrist"):  # PNG: lossless
        np.testing.assert_array_equal(got[f"observation.images.{cam}"], spec[f"images_{cam}"])
    info = json.loads(str(got["info_json"]))
    assert info["codebase_version"] == "v3.0" and info["features"]["observation.images.front"]["dtype"] == "image"


def test_video_dataset_round_trips_within_tolerance(tmp_path: Path) -> None:
    spec = _spec()
    root = write_with_lerobot(tmp_path / "ds", spec, videos=True, vcodec="h264")
    assert (root / "videos" / "observation.images.front" / "chunk-000" / "file-000.mp4").is_file()
    got = read_with_lerobot(root)
    _check_common(got, spec)
    for cam in ("front", "wrist"):  # lossy: close, and each decoded frame nearest to its own source
        a = got[f"observation.images.{cam}"].astype(np.int16)
        b = spec[f"images_{cam}"].astype(np.int16)
        assert a.shape == b.shape
        per_frame = np.abs(a - b).mean(axis=(1, 2, 3))
        assert per_frame.max() < 8, per_frame
        dist = np.abs(a[:, None] - b[None]).mean(axis=(2, 3, 4))
        np.testing.assert_array_equal(dist.argmin(axis=1), np.arange(len(a)))
    info = json.loads(str(got["info_json"]))
    assert info["features"]["observation.images.front"]["dtype"] == "video"


def test_probe_failure_is_one_clear_line(tmp_path: Path) -> None:
    with pytest.raises(LeRobotProbeError) as err:
        run_probe("read", tmp_path / "missing", tmp_path / "out.npz")
    last = str(err.value).splitlines()[-1]
    assert last.startswith("lerobot_probe: read ") and "meta/info.json does not exist" in last
    assert not (tmp_path / "out.npz").exists()
