"""Each supported message type and field selection, through real writers and the ingest path."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from forgevla_cli.dataset import open_dataset
from forgevla_cli.jobs.ingest import ingest
from forgevla_cli.logs.episode import ExtractOptions
from forgevla_cli.logs.writers import LogWriter, open_log_writer
from tests.conftest import T0

MS = 1_000_000
PIXELS = np.random.default_rng(0).integers(0, 255, size=(6, 5, 3), dtype=np.uint8)


def _log(path: Path, storage: str, image: Any, vectors: dict[str, Any], frames: int = 3) -> Path:
    with open_log_writer(path, storage) as w:
        for k in range(frames):
            stamp = T0 + k * 100 * MS
            w.write("/cam", stamp, image(w, stamp, k))
            for topic, make in vectors.items():
                w.write(topic, stamp, make(w, stamp, k))
    return path


def _float_action(w: LogWriter, stamp: int, k: int) -> Any:
    return w.float_array([k, 2 * k])


@pytest.mark.parametrize("storage", ["ros1", "ros2-mcap"])
@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "rgba8", "bgra8", "mono8"])
def test_raw_image_encodings_decode_to_rgb(tmp_path: Path, storage: str, encoding: str) -> None:
    rgb = PIXELS
    raw = {
        "rgb8": rgb,
        "bgr8": rgb[..., ::-1],
        "rgba8": np.dstack([rgb, np.full(rgb.shape[:2], 7, np.uint8)]),
        "bgra8": np.dstack([rgb[..., ::-1], np.full(rgb.shape[:2], 7, np.uint8)]),
        "mono8": rgb[..., 0],
    }[encoding]
    path = _log(
        tmp_path / ("l.bag" if storage == "ros1" else "l"),
        storage,
        lambda w, s, k: w.raw_image(s, raw, encoding),
        {"/action": _float_action},
    )
    ingest([path], tmp_path / "out", ExtractOptions())
    ds = open_dataset(tmp_path / "out")
    frames = ds.episode(0).images["cam"]
    expected = np.dstack([rgb[..., 0]] * 3) if encoding == "mono8" else rgb
    assert ds.info["cameras"]["cam"]["codec"] == "png"
    assert np.array_equal(frames[0], expected)  # PNG storage is lossless


def test_png_compressed_images_keep_their_bytes(tmp_path: Path) -> None:
    _ok, buf = cv2.imencode(".png", PIXELS[..., ::-1])
    data = buf.tobytes()
    path = _log(
        tmp_path / "p.bag", "ros1", lambda w, s, k: w.compressed_image(s, data, "png"), {"/action": _float_action}
    )
    ingest([path], tmp_path / "out", ExtractOptions())
    ep = open_dataset(tmp_path / "out").episode(0)
    assert ep.encoded_images["cam"][0] == data
    assert np.array_equal(ep.images["cam"][0], PIXELS)


def _jpeg_cam(w: LogWriter, stamp: int, k: int) -> Any:
    _ok, buf = cv2.imencode(".jpg", np.full((8, 8, 3), 100, np.uint8))
    return w.compressed_image(stamp, buf.tobytes())


def _twist_stamped(w: LogWriter, stamp: int, k: int) -> Any:
    return w.message(
        "geometry_msgs/msg/TwistStamped", header=w.header(stamp, "", "tw"), twist=w.twist([k, 1, 2], [3, 4, 5])
    )


def _pose(w: LogWriter, stamp: int, k: int) -> Any:
    return w.pose_stamped(stamp, [k, 0.5, 0.25], [0, 0, 0, 1]).pose


CASES = {
    "joint_position": ("/js", lambda w, s, k: w.joint_state(s, [k, 1], [2, 3], [4, 5]), None, [[0, 1], [1, 1]]),
    "joint_velocity": ("/js", lambda w, s, k: w.joint_state(s, [k, 1], [2, 3], [4, 5]), "velocity", [[2, 3]] * 2),
    "joint_effort": ("/js", lambda w, s, k: w.joint_state(s, [k, 1], [2, 3], [4, 5]), "effort", [[4, 5]] * 2),
    "joint_pos_vel": (
        "/js",
        lambda w, s, k: w.joint_state(s, [k, 1], [2, 3], [4, 5]),
        "position,velocity",
        [[0, 1, 2, 3], [1, 1, 2, 3]],
    ),
    "twist": ("/tw", lambda w, s, k: w.twist([k, 1, 2], [3, 4, 5]), None, [[0, 1, 2, 3, 4, 5], [1, 1, 2, 3, 4, 5]]),
    "twist_angular": ("/tw", lambda w, s, k: w.twist([k, 1, 2], [3, 4, 5]), "angular", [[3, 4, 5]] * 2),
    "twist_stamped": ("/tws", _twist_stamped, "linear", [[0, 1, 2], [1, 1, 2]]),
    "twist_stamped_z": ("/tws", _twist_stamped, "twist.linear.z", [[2], [2]]),
    "pose": ("/p", _pose, None, [[0, 0.5, 0.25, 0, 0, 0, 1], [1, 0.5, 0.25, 0, 0, 0, 1]]),
    "pose_stamped": (
        "/ps",
        lambda w, s, k: w.pose_stamped(s, [k, 0.5, 0.25], [0, 0, 0, 1]),
        "position",
        [[0, 0.5, 0.25], [1, 0.5, 0.25]],
    ),
    "float32_multi": ("/f", lambda w, s, k: w.float_array([k, 5, 6, 7]), "data[1:3]", [[5, 6], [5, 6]]),
    "float64_multi": ("/f", lambda w, s, k: w.float_array([k, 5], double=True), None, [[0, 5], [1, 5]]),
    "float32": ("/s", lambda w, s, k: w.message("std_msgs/msg/Float32", data=float(k)), None, [[0], [1]]),
    "float64": ("/s", lambda w, s, k: w.message("std_msgs/msg/Float64", data=float(k) / 4), None, [[0], [0.25]]),
}


@pytest.mark.parametrize("storage", ["ros1", "ros2-sqlite3"])
@pytest.mark.parametrize("case", sorted(CASES))
def test_vector_types_and_fields(tmp_path: Path, storage: str, case: str) -> None:
    topic, make, field, expected = CASES[case]
    path = _log(tmp_path / ("v.bag" if storage == "ros1" else "v"), storage, _jpeg_cam, {topic: make}, frames=2)
    spec = f"{topic}:{field}" if field else topic
    ingest([path], tmp_path / "out", ExtractOptions(actions=(spec,)))
    ep = open_dataset(tmp_path / "out").episode(0)
    assert ep.actions.tolist() == expected
    assert ep.states is None


def test_several_state_streams_concatenate(tmp_path: Path) -> None:
    path = _log(
        tmp_path / "s.bag",
        "ros1",
        _jpeg_cam,
        {
            "/action": _float_action,
            "/js": lambda w, s, k: w.joint_state(s, [k, 1]),
            "/ps": lambda w, s, k: w.pose_stamped(s, [k, 0, 0], [0, 0, 0, 1]),
        },
        frames=2,
    )
    ingest([path], tmp_path / "out", ExtractOptions(states=("/js", "/ps:position")))
    ep = open_dataset(tmp_path / "out").episode(0)
    assert ep.states is not None and ep.states.tolist() == [[0, 1, 0, 0, 0], [1, 1, 1, 0, 0]]
