"""Write a recorded episode as a real robot log (ROS1, ROS2 sqlite3/mcap) or a robomimic HDF5 file.

Topics: the camera as ``sensor_msgs/CompressedImage`` JPEG at the camera rate, ``/joint_states``
(``sensor_msgs/JointState``: 7 arm joints + 2 fingers, position and velocity) and ``/eef_pose``
(``geometry_msgs/PoseStamped``) at the control rate, the commanded action on ``/action``
(``std_msgs/Float32MultiArray``, 7-D), for LIBERO ``/eef_state`` (``std_msgs/Float32MultiArray``, LeRobot's
8-D ``observation.state``: eef position, eef axis-angle, finger joints), optionally ``/sim/object_state``
(simulation only). All carry
header stamps where the type has a header. No instruction is written anywhere.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np

from forgevla_cli.imaging import encode_jpeg
from forgevla_cli.logs.writers import open_log_writer
from forgevla_cli.sim.rollout import EpisodeResult
from forgevla_cli.sim.suites import Suite

FORMATS = ("ros2-mcap", "ros2-sqlite3", "ros1", "hdf5")
JOINT_NAMES = [f"panda_joint{i}" for i in range(1, 8)] + ["panda_finger_joint1", "panda_finger_joint2"]
TOPICS = {
    "camera": "/camera/{camera}/image_raw/compressed",
    "joints": "/joint_states",
    "eef": "/eef_pose",
    "action": "/action",
    "objects": "/sim/object_state",
    "state": "/eef_state",
}


def camera_topic(suite: Suite) -> str:
    return TOPICS["camera"].format(camera=suite.camera)


def log_name(index: int, fmt: str) -> str:
    """File or folder name of episode ``index`` in format ``fmt``."""
    suffix = {"ros1": ".bag", "hdf5": ".hdf5"}.get(fmt, "")
    return f"episode_{index:05d}{suffix}"


def write_episode(path: Path, fmt: str, suite: Suite, result: EpisodeResult) -> None:
    """Write ``result`` to ``path`` atomically: built under a temp folder beside it, under its final name
    (rosbag2 names its storage file after the bag folder), then renamed into place."""
    staging = path.parent / f".tmp-{path.name}-{os.getpid()}"
    shutil.rmtree(staging, ignore_errors=True)
    staging.mkdir(parents=True)
    try:
        target = staging / path.name
        if fmt == "hdf5":
            _write_hdf5(target, suite, result)
        else:
            _write_log(target, fmt, suite, result)
        os.replace(target, path)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _write_log(path: Path, fmt: str, suite: Suite, result: EpisodeResult) -> None:
    cam = camera_topic(suite)
    with open_log_writer(path, fmt) as w:
        for s in result.steps:
            t = s.t_ns
            if s.frame is not None:
                w.write(cam, t, w.compressed_image(t, encode_jpeg(s.frame), frame_id=f"{suite.camera}_optical"))
            for name, frame in s.more_frames.items():
                topic = TOPICS["camera"].format(camera=name)
                w.write(topic, t, w.compressed_image(t, encode_jpeg(frame), frame_id=f"{name}_optical"))
            w.write(TOPICS["joints"], t, w.joint_state(t, s.joint_pos, s.joint_vel, names=JOINT_NAMES))
            w.write(TOPICS["eef"], t, w.pose_stamped(t, s.eef_pos, s.eef_quat, frame_id="panda_link0"))
            w.write(TOPICS["action"], t, w.float_array(s.action))
            if s.state is not None:
                w.write(TOPICS["state"], t, w.float_array(s.state))
            if s.object_state is not None:
                w.write(TOPICS["objects"], t, w.float_array(s.object_state))


def _write_hdf5(path: Path, suite: Suite, result: EpisodeResult) -> None:
    """robomimic layout, one demo per file; observations per control step (frames rendered every step)."""
    import h5py

    steps = result.steps
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["fps"] = suite.control_hz
        data.attrs["env_args"] = json.dumps({"suite": suite.name, "camera": suite.camera})
        demo = data.create_group("demo_0")
        demo.attrs["num_samples"] = len(steps)
        frames = np.stack([s.frame for s in steps if s.frame is not None])
        if len(frames) != len(steps):
            raise ValueError("hdf5 episodes need a frame at every step")
        demo.create_dataset(f"obs/{suite.camera}_rgb", data=frames, compression="gzip", compression_opts=1)
        demo.create_dataset("obs/joint_states", data=np.stack([s.joint_pos[:7] for s in steps]))
        demo.create_dataset("obs/gripper_states", data=np.stack([s.joint_pos[7:] for s in steps]))
        demo.create_dataset("obs/ee_pos", data=np.stack([s.eef_pos for s in steps]))
        demo.create_dataset("obs/ee_ori", data=np.stack([s.eef_quat for s in steps]))
        if steps[0].object_state is not None:
            demo.create_dataset(
                "obs/object_state", data=np.stack([s.object_state for s in steps if s.object_state is not None])
            )
        demo.create_dataset("actions", data=np.stack([s.action for s in steps]))
        demo.create_dataset("dones", data=np.eye(1, len(steps), len(steps) - 1, dtype=np.uint8)[0])
