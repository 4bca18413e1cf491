"""LIBERO's own demonstration files: one ``<task>_demo.hdf5`` per task, as the benchmark's datasets ship
(robomimic style: ``data/demo_N/{obs/agentview_rgb, obs/eye_in_hand_rgb, obs/joint_states,
obs/gripper_states, obs/ee_states, obs/ee_pos, obs/ee_ori, actions, states, robot_states, rewards,
dones}``, ``data.attrs["problem_info"]`` with the instruction), the keys LIBERO's dataset script writes
(read back in the tests by forgevla's HDF5 ingest and by LIBERO's own ``get_dataset_info``). Frames are
stored as LIBERO stores them: upside down (robosuite 1.4's orientation).

Each episode is first written whole to ``.parts/`` (temp file + ``os.replace``); :func:`assemble` folds
the parts into the task files (a new file each time, replaced atomically), so a run killed at any point
keeps every finished episode and a re-run resumes."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from forgevla_cli.errors import UsageError

PARTS = ".parts"
SUFFIX = "_demo.hdf5"


def part_path(out: Path, index: int) -> Path:
    return out / PARTS / f"episode_{index:05d}.hdf5"


def task_file(out: Path, task_name: str) -> Path:
    return out / f"{task_name}{SUFFIX}"


def _quat2axisangle(q: np.ndarray) -> np.ndarray:
    """x y z w quaternions (T x 4) -> axis-angle (T x 3), as LIBERO's dataset script computes ``ee_ori``."""
    q = np.asarray(q, dtype=np.float64)
    w = np.clip(q[:, 3], -1.0, 1.0)
    den = np.sqrt(1.0 - w * w)
    angle = 2.0 * np.arccos(w)
    out = np.zeros((len(q), 3))
    ok = ~np.isclose(den, 0.0)
    out[ok] = q[ok, :3] * (angle[ok] / den[ok])[:, None]
    return out


def write_part(path: Path, result: Any, meta: dict[str, Any]) -> None:
    """One episode as ``data/demo_0`` (every step needs both cameras' frames and the MuJoCo state)."""
    import h5py

    steps = result.steps
    if not steps or any(s.frame is None or "robot0_eye_in_hand" not in s.more_frames for s in steps):
        raise ValueError("LIBERO demo files need both cameras' frames at every step")
    if len(result.sim_states) != len(steps):
        raise ValueError("LIBERO demo files need the simulator state at every step")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".tmp-{path.name}-{os.getpid()}")
    # robosuite 1.4's orientation, as LIBERO's files hold the frames (the worker turned them upright)
    agent = np.stack([s.frame[::-1, ::-1] for s in steps if s.frame is not None])
    wrist = np.stack([s.more_frames["robot0_eye_in_hand"][::-1, ::-1] for s in steps])
    joints = np.stack([s.joint_pos for s in steps]).astype(np.float64)
    eef_pos = np.stack([s.eef_pos for s in steps]).astype(np.float64)
    eef_quat = np.stack([s.eef_quat for s in steps]).astype(np.float64)
    ee_ori = _quat2axisangle(eef_quat)
    n = len(steps)
    done = np.zeros(n, dtype=np.uint8)
    done[-1] = 1
    try:
        with h5py.File(tmp, "w") as f:
            demo = f.create_group("data/demo_0")
            for key, value in meta.items():
                demo.attrs[key] = value
            demo.attrs["num_samples"] = n
            demo.attrs["init_state"] = result.sim_states[0]
            gz = {"compression": "gzip", "compression_opts": 1}
            demo.create_dataset("obs/agentview_rgb", data=agent, chunks=(1, *agent.shape[1:]), **gz)
            demo.create_dataset("obs/eye_in_hand_rgb", data=wrist, chunks=(1, *wrist.shape[1:]), **gz)
            demo.create_dataset("obs/joint_states", data=joints[:, :7])
            demo.create_dataset("obs/gripper_states", data=joints[:, 7:])
            demo.create_dataset("obs/ee_states", data=np.hstack([eef_pos, ee_ori]))
            demo.create_dataset("obs/ee_pos", data=eef_pos)
            demo.create_dataset("obs/ee_ori", data=ee_ori)
            demo.create_dataset("actions", data=np.stack([s.action for s in steps]).astype(np.float64))
            demo.create_dataset("states", data=np.stack(result.sim_states))
            demo.create_dataset("robot_states", data=np.hstack([joints[:, 7:], eef_pos, eef_quat]))
            demo.create_dataset("rewards", data=done.copy() if result.success else np.zeros(n, np.uint8))
            demo.create_dataset("dones", data=done)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _damaged(path: Path, err: Exception) -> UsageError:
    return UsageError(
        f"{path}: cannot read this LIBERO demo file ({' '.join(str(err).split())[:200]}); move it away and run "
        "again to record its episodes afresh"
    )


def read_part_meta(path: Path) -> dict[str, Any]:
    import h5py

    try:
        with h5py.File(path, "r") as f:
            attrs = f["data/demo_0"].attrs
            return {k: (v.item() if hasattr(v, "item") else v) for k, v in attrs.items() if k != "init_state"}
    except (OSError, KeyError, ValueError) as err:
        raise _damaged(path, err) from err


def demo_names(path: Path) -> set[str]:
    """The ``demo_N`` groups a task file holds (none when it does not exist); a damaged file is refused,
    never folded into a new one."""
    import h5py

    if not path.exists():
        return set()
    try:
        with h5py.File(path, "r") as f:
            return {name for name in f["data"] if name.startswith("demo_")}
    except (OSError, KeyError, ValueError, TypeError) as err:
        raise _damaged(path, err) from err


def assemble(target: Path, parts: list[tuple[str, Path]], file_attrs: dict[str, Any]) -> int:
    """Write ``target`` afresh: its demos so far plus ``parts`` ((demo name, part file)), in demo order;
    replaced atomically, then the parts removed. Returns the number of demos."""
    import h5py

    tmp = target.with_name(f".tmp-{target.name}-{os.getpid()}")
    try:
        with h5py.File(tmp, "w") as dst:
            data = dst.create_group("data")
            sources: list[tuple[str, Any]] = []
            old = h5py.File(target, "r") if target.exists() else None
            opened = []
            try:
                if old is not None:
                    sources += [(name, old["data"][name]) for name in old["data"] if name.startswith("demo_")]
                for name, part in parts:
                    h = h5py.File(part, "r")
                    opened.append(h)
                    sources.append((name, h["data/demo_0"]))
                order = sorted({name: g for name, g in sources}.items(), key=lambda kv: int(kv[0].split("_")[1]))
                total = 0
                for name, group in order:
                    group.file.copy(group, data, name)
                    total += int(group.attrs.get("num_samples", len(group["actions"])))
            finally:
                if old is not None:
                    old.close()
                for h in opened:
                    h.close()
            for key, value in file_attrs.items():
                data.attrs[key] = value
            data.attrs["num_demos"] = len(order)
            data.attrs["total"] = total
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)
    for _, part in parts:
        part.unlink(missing_ok=True)
    return len(order)


def file_attrs(task_name: str, instruction: str) -> dict[str, Any]:
    """``data`` attributes as LIBERO's dataset script writes them (the BDDL file by its path in LIBERO)."""
    bddl = f"libero/libero/bddl_files/libero_goal/{task_name}.bddl"
    problem = "LIBERO_Tabletop_Manipulation"
    return {
        "problem_info": json.dumps(
            {"problem_name": problem, "domain_name": "robosuite", "language_instruction": instruction}
        ),
        "env_name": problem,
        "env_args": json.dumps(
            {
                "type": 1,
                "env_name": problem,
                "problem_name": problem,
                "bddl_file": bddl,
                "env_kwargs": {
                    "control_freq": 20,
                    "camera_heights": 128,
                    "camera_widths": 128,
                    "camera_names": ["agentview", "robot0_eye_in_hand"],
                },
            }
        ),
        "bddl_file_name": bddl,
        "tag": "forgevla-simulate",
    }
