"""Shared factories: every test log is written in the test with the real rosbags/mcap/h5py writers."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest

from forgevla_cli.logs.writers import open_log_writer

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MUJOCO_GL", "egl")

T0 = 1_700_000_000_000_000_000
MS = 1_000_000
CAMERA = "/camera/front/image_raw/compressed"
SUFFIX = {"ros1": ".bag", "ros2-sqlite3": "", "ros2-mcap": "", "mcap-ros2": ".mcap", "mcap-ros1": ".mcap"}
ALL_STORAGES = list(SUFFIX)


def jpeg(value: int, size: int = 32) -> bytes:
    """A flat grey JPEG whose brightness encodes ``value`` (0..255)."""
    ok, buf = cv2.imencode(".jpg", np.full((size, size, 3), value, np.uint8), [cv2.IMWRITE_JPEG_QUALITY, 100])
    assert ok
    return buf.tobytes()


def write_basic_log(
    path: Path,
    storage: str,
    frames: int = 20,
    camera_period_ms: int = 100,
    joint_period_ms: int = 20,
    action_period_ms: int = 100,
    action_offset_ms: int = 0,
    start_ns: int = T0,
    gaps: dict[int, int] | None = None,
) -> Path:
    """Camera JPEGs + 50 Hz joint states + actions, each value encoding its own stamp (in ms from start).

    ``gaps`` maps a frame number to extra milliseconds inserted before it (to test splitting).
    """
    gaps = gaps or {}
    span = frames * camera_period_ms + sum(gaps.values())
    events: list[tuple[int, str, float]] = []
    shift = 0
    for k in range(frames):
        shift += gaps.get(k, 0)
        events.append((k * camera_period_ms + shift, "cam", k))
    for t in range(0, span, joint_period_ms):
        events.append((t, "joint", t))
    for t in range(action_offset_ms, span, action_period_ms):
        events.append((t, "action", t))
    events.sort(key=lambda e: (e[0], e[1]))
    with open_log_writer(path, storage) as w:
        for t_ms, kind, value in events:
            stamp = start_ns + t_ms * MS
            if kind == "cam":
                w.write(CAMERA, stamp, w.compressed_image(stamp, jpeg(int(value) * 10 % 250)))
            elif kind == "joint":
                w.write("/joint_states", stamp, w.joint_state(stamp, [value, -value], [1.0, 2.0], [3.0, 4.0]))
            else:
                w.write("/action", stamp, w.float_array([value, value + 0.5]))
    return path


@pytest.fixture
def basic_log(tmp_path: Path) -> Callable[..., Path]:
    def make(storage: str = "ros2-mcap", name: str = "log", **kw: object) -> Path:
        return write_basic_log(tmp_path / f"{name}{SUFFIX[storage]}", storage, **kw)  # type: ignore[arg-type]

    return make


TASK_COLOURS = [(220, 30, 30), (30, 200, 40), (40, 60, 230), (230, 220, 30), (200, 40, 220)]


def write_task_logs(
    folder: Path, tasks: int = 3, per_task: int = 4, frames: int = 16, storage: str = "ros2-mcap", seed: int = 0
) -> Path:
    """Logs whose task is visible by construction: task k shows colour k and acts with a k-dependent
    signature. Returns the labels.json (simulate's layout) beside them."""
    import json

    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    entries = []
    for n in range(tasks * per_task):
        task = n % tasks
        name = f"episode_{n:03d}{SUFFIX[storage]}"
        start = T0 + n * 100_000 * MS
        with open_log_writer(folder / name, storage) as w:
            for k in range(frames):
                stamp = start + k * 100 * MS
                img = np.clip(np.array(TASK_COLOURS[task]) + rng.normal(0, 12, (32, 32, 3)), 0, 255).astype(np.uint8)
                ok, buf = cv2.imencode(".jpg", img[:, :, ::-1])
                assert ok
                w.write(CAMERA, stamp, w.compressed_image(stamp, buf.tobytes()))
                act = np.array([np.sin(k / 3 + task), 0.5 * task]) + rng.normal(0, 0.05, 2)
                w.write("/action", stamp, w.float_array([float(a) for a in act]))
        entries.append({"log": name, "task": task, "instruction": f"do task {task}"})
    labels = folder / "labels.json"
    labels.write_text(json.dumps({"episodes": entries}))
    return labels


TASK_TOML = f'[ingest]\ncameras = ["{CAMERA}:front"]\nactions = ["/action"]\n'


@pytest.fixture(scope="session")
def fed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The session's small federation (tests/fedfixture.py); copy before changing it."""
    from tests.fedfixture import make_fed

    return make_fed(tmp_path_factory.mktemp("fed"))
