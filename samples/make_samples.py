"""Write the bundled sample archives: three sites, each logging in another format, plus a seed file.

A small top-down reaching scene rendered with OpenCV: a gripper (white disc) moves to one of four
coloured targets. Each site logs what a real arm logs: a JPEG camera at 10 Hz, joint states at 50 Hz,
the end-effector pose at 20 Hz and the commanded action at 20 Hz, all with header stamps. No log holds
the instruction. Rerun with ``python samples/make_samples.py`` (deterministic; refuses to overwrite).
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import cv2
import h5py
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from forgevla_cli.logs.writers import open_log_writer

HERE = Path(__file__).resolve().parent
TARGETS = {
    "red": (0.25, 0.25, (40, 40, 220)),
    "green": (0.75, 0.25, (60, 200, 60)),
    "blue": (0.25, 0.75, (220, 90, 40)),
    "yellow": (0.75, 0.75, (40, 220, 230)),
}
INSTRUCTIONS = [f"touch the {name} target" for name in TARGETS]
SITES = {"site-a": ("ros1", [0, 1]), "site-b": ("ros2-sqlite3", [1, 2]), "site-c": ("ros2-mcap", [2, 3])}
T0 = 1_765_000_000_000_000_000
SIZE = 64
CONTROL_HZ, CAMERA_HZ, JOINT_HZ = 20, 10, 50
STEPS = 60  # 3 s per episode


def render(pos: np.ndarray) -> bytes:
    img = np.full((SIZE, SIZE, 3), 70, np.uint8)
    for x, y, colour in TARGETS.values():
        cv2.circle(img, (int(x * SIZE), int(y * SIZE)), 7, colour, -1)
    cv2.circle(img, (int(pos[0] * SIZE), int(pos[1] * SIZE)), 4, (255, 255, 255), -1)
    _ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
    return buf.tobytes()


def rollout(task: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Positions (STEPS x 2) and velocity actions (STEPS x 2) of a proportional expert with noise."""
    x, y, _ = list(TARGETS.values())[task]
    goal = np.array([x, y])
    pos = rng.uniform(0.35, 0.65, size=2)
    positions, actions = [], []
    for _ in range(STEPS):
        act = np.clip(2.0 * (goal - pos), -0.6, 0.6) + rng.normal(0, 0.02, 2)
        positions.append(pos.copy())
        actions.append(act)
        pos = pos + act / CONTROL_HZ
    return np.array(positions), np.array(actions)


def write_site(folder: Path, storage: str, tasks: list[int], rng: np.random.Generator) -> list[dict[str, object]]:
    logs = folder / "logs"
    logs.mkdir(parents=True)
    labels = []
    for e in range(4):
        task = tasks[e % len(tasks)]
        positions, actions = rollout(task, rng)
        name = f"episode_{e:03d}" + (".bag" if storage == "ros1" else "")
        start = T0 + e * 60 * 10**9
        with open_log_writer(logs / name, storage) as w:
            for k in range(STEPS * JOINT_HZ // CONTROL_HZ):
                t = start + k * 10**9 // JOINT_HZ
                step = min(k * CONTROL_HZ // JOINT_HZ, STEPS - 1)
                q = np.concatenate([positions[step], np.zeros(5)])
                w.write("/joint_states", t, w.joint_state(t, q, np.concatenate([actions[step], np.zeros(5)])))
            for k in range(STEPS):
                t = start + k * 10**9 // CONTROL_HZ
                p = positions[k]
                w.write("/ee_pose", t, w.pose_stamped(t, [p[0], p[1], 0.1], [0, 0, 0, 1]))
                w.write("/action", t, w.float_array(actions[k]))
                if k % (CONTROL_HZ // CAMERA_HZ) == 0:
                    w.write("/camera/front/image_raw/compressed", t, w.compressed_image(t, render(p)))
        labels.append({"log": f"logs/{name}", "task": INSTRUCTIONS[task]})
    (folder / "forgevla.toml").write_text(
        "# forgevla settings for this site: how its logs map onto cameras, actions and states\n"
        "[ingest]\n"
        'cameras = ["/camera/front/image_raw/compressed"]\n'
        'actions = ["/action"]\n'
        'states = ["/ee_pose:position"]\n'
    )
    return labels


def write_seed(path: Path, rng: np.random.Generator) -> None:
    """A robomimic/LIBERO-style HDF5 file per instruction: the public annotated seed set."""
    path.mkdir(parents=True)
    for task, instruction in enumerate(INSTRUCTIONS):
        with h5py.File(path / f"{instruction.replace(' ', '_')}_demo.hdf5", "w") as f:
            data = f.create_group("data")
            data.attrs["problem_info"] = json.dumps({"language_instruction": instruction})
            data.attrs["fps"] = CONTROL_HZ
            for d in range(2):
                positions, actions = rollout(task, rng)
                frames = np.stack(
                    [cv2.imdecode(np.frombuffer(render(p), np.uint8), cv2.IMREAD_COLOR)[..., ::-1] for p in positions]
                )
                g = data.create_group(f"demo_{d}")
                g.create_dataset("obs/agentview_rgb", data=frames, compression="gzip")
                g.create_dataset("obs/ee_pos", data=np.c_[positions, np.full(len(positions), 0.1)])
                g.create_dataset("actions", data=actions)


def main() -> None:
    rng = np.random.default_rng(2026)
    out = HERE / "sites"
    seed = HERE / "seed"
    for folder in (out, seed):
        if folder.exists():
            if "--force" not in sys.argv:
                raise SystemExit(f"{folder} exists; pass --force to rewrite the samples")
            shutil.rmtree(folder)
    labels = {}
    for site, (storage, tasks) in SITES.items():
        labels[site] = write_site(out / site, storage, tasks, rng)
        (out / site / "labels.json").write_text(json.dumps(labels[site], indent=2) + "\n")
    write_seed(seed, rng)
    (HERE / "instructions.txt").write_text("\n".join(INSTRUCTIONS) + "\n")
    print(f"wrote {out} and {seed}")


if __name__ == "__main__":
    main()
