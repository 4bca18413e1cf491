"""Real files for the fuzz harness, made by forgevla's own writers and commands: logs of every format
(ROS1 bag, ROS2 sqlite3 and mcap bags, HDF5 demos), a labels file, a ``forgevla.toml``, a dataset of
annotated triplets, the same dataset as another LeRobot v3.0 writer leaves it, a classifier, a round-0
global checkpoint, a site's update and its optimiser state."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import h5py
import numpy as np

from forgevla_cli.logs.writers import open_log_writer

T0 = 1_700_000_000_000_000_000
MS = 1_000_000
CAMERA = "/camera/front/image_raw/compressed"
COLOURS = [(220, 30, 30), (30, 200, 40)]
TOML = (
    "[ingest]\n"
    f'cameras = ["{CAMERA}:front"]\n'
    'actions = ["/action"]\n'
    'states = ["/joint_states:position"]\n'
    '\n[annotate]\nclassifier = "c.pt"\nmin_confidence = 0.0\n'
    '\n[federation]\nglobal = "global"\nclient = "a"\n'
)
QUICK_ROUND = ("--max-steps", "1", "--batch-size", "4", "-j", "1")
VERSION = "2"
"""Written into the ``done`` file: a corpus of another version (other seed files) is built again."""
FORGEVLA_INFO = ("format", "format_version", "cameras", "action_dim", "state_dim", "instructions", "ingest")
"""forgevla's own fields of info.json, beside LeRobot's."""


def as_lerobot(ours: Path, out: Path) -> Path:
    """A forgevla dataset as another LeRobot v3.0 writer leaves it: LeRobot's fields only (no log times,
    none of forgevla's cameras, dimensions, sources or labels), which forgevla reads as LeRobot's."""
    import pyarrow.parquet as pq

    from forgevla_cli.dataset import format as fmt

    shutil.copytree(ours, out)
    info = json.loads((out / fmt.INFO).read_text())
    for key in FORGEVLA_INFO:
        info.pop(key, None)
    info["features"].pop(fmt.LOG_TIME, None)
    (out / fmt.INFO).write_text(json.dumps(info, indent=2))
    for path in sorted((out / "data").glob("*/*.parquet")):
        pq.write_table(pq.read_table(path).drop_columns([fmt.LOG_TIME]), path)
    episodes = out / fmt.EPISODES
    table = pq.read_table(episodes)
    pq.write_table(table.drop_columns([name for name, _ in fmt.FORGEVLA_EPISODE_FIELDS]), episodes)
    return out


def write_log(path: Path, storage: str, task: int, frames: int = 12, seed: int = 0) -> Path:
    """A log whose task shows as its frames' colour: JPEG camera at 10 Hz, joint states and actions."""
    rng = np.random.default_rng(seed)
    with open_log_writer(path, storage) as w:
        for k in range(frames):
            stamp = T0 + k * 100 * MS
            img = np.clip(np.array(COLOURS[task]) + rng.normal(0, 12, (32, 32, 3)), 0, 255).astype(np.uint8)
            ok, buf = cv2.imencode(".jpg", img[:, :, ::-1])
            assert ok
            w.write(CAMERA, stamp, w.compressed_image(stamp, buf.tobytes()))
            w.write("/joint_states", stamp, w.joint_state(stamp, [k * 0.1, -k * 0.1], [0.0, 0.0], [0.0, 0.0]))
            w.write("/action", stamp, w.float_array([float(np.sin(k / 3 + task)), 0.5 * task]))
    return path


def write_hdf5(path: Path, demos: int = 2, length: int = 6) -> Path:
    """An HDF5 file of demos in LIBERO's layout (one camera, joint states, actions)."""
    rng = np.random.default_rng(1)
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        for d in range(demos):
            g = data.create_group(f"demo_{d}")
            g.create_dataset("obs/agentview_rgb", data=rng.integers(0, 255, (length, 16, 16, 3), dtype=np.uint8))
            g.create_dataset("obs/joint_states", data=np.arange(length * 7, dtype=np.float64).reshape(length, 7))
            g.create_dataset("actions", data=np.ones((length, 7)) * d)
    return path


def build(root: Path, run: object) -> Path:
    """Every seed file under ``root`` (``run(*args, cwd=)`` runs the forgevla CLI and returns
    ``(code, stdout, stderr)``); returns ``root``. Built once and reused: a ``done`` file marks it."""
    done = root / "done"
    if done.exists() and done.read_text() == VERSION:
        return root
    if root.exists():
        shutil.rmtree(root)
    root.mkdir(parents=True, exist_ok=True)
    logs = root / "logs"
    logs.mkdir(exist_ok=True)
    entries = []
    for n in range(4):
        name = f"episode_{n:03d}.mcap"
        write_log(logs / name, "mcap-ros2", n % 2, seed=n)
        entries.append({"log": name, "task": n % 2, "instruction": f"do task {n % 2}"})
    (logs / "labels.json").write_text(json.dumps({"episodes": entries}, indent=1))
    (root / "forgevla.toml").write_text(TOML)
    write_log(root / "one.bag", "ros1", 0)
    write_log(root / "one.mcap", "mcap-ros2", 1)
    write_log(root / "db3", "ros2-sqlite3", 0)
    write_hdf5(root / "put_the_bowl_on_the_plate_demo.hdf5")
    steps = [
        ("train-classifier", "logs", "--labels", "logs/labels.json", "--out", "c.pt", "--epochs", "1",
         "--val-fraction", "0", "--window", "4", "--frames", "2", "-j", "1"),
        ("annotate", "logs", "--classifier", "c.pt", "--out", "triplets", "-j", "1"),
        ("init", "--seed-set", "triplets", "--out", "global/global-0000.pt", "--chunk", "2", "-j", "1",
         "--pretrain-epochs", "0"),
        ("local-round", "triplets", "--global", "global", "--out", "update.pt", "--client", "a", *QUICK_ROUND),
        ("local-round", "triplets", "--global", "global", "--out", "update-carried.pt", "--client", "a",
         "--optimizer-state", "optimizer.pt", *QUICK_ROUND),
    ]  # fmt: skip
    for args in steps:
        code, _, err = run("-q", *args, cwd=root)  # type: ignore[operator]
        if code != 0:
            raise RuntimeError(f"building the fuzz corpus: forgevla {' '.join(args)}: {err.strip()}")
    as_lerobot(root / "triplets", root / "lerobot")
    done.write_text(VERSION)
    return root
