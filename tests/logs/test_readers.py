"""Reading logs in full: declared and read counts, undecodable topics, early ROS 2 type names, frame
channels. The logs are written here with rosbags; the real-log corpus is in test_corpus.py."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from forgevla_cli.dataset import open_dataset
from forgevla_cli.errors import LogError
from forgevla_cli.jobs.ingest import ingest
from forgevla_cli.logs.episode import ExtractOptions
from forgevla_cli.logs.extract import extract
from forgevla_cli.logs.messages import COMPRESSED_IMAGE, ImagePreparer, stored_as_rgb
from forgevla_cli.logs.readers import LogFile, normalize_msgtype
from forgevla_cli.logs.writers import open_log_writer
from tests.conftest import CAMERA, T0, jpeg, write_basic_log

MS = 1_000_000


def _edit_metadata(bag: Path, edit: object) -> None:
    meta_path = bag / "metadata.yaml"
    meta = yaml.safe_load(meta_path.read_text())
    edit(meta["rosbag2_bagfile_information"])  # type: ignore[operator]
    meta_path.write_text(yaml.safe_dump(meta))


def test_normalize_msgtype_keeps_namespaced_names() -> None:
    assert normalize_msgtype("sensor_msgs/Image") == "sensor_msgs/msg/Image"
    assert normalize_msgtype("sensor_msgs/msg/Image") == "sensor_msgs/msg/Image"
    assert normalize_msgtype("example_interfaces/srv/AddTwoInts_Event") == "example_interfaces/srv/AddTwoInts_Event"


def test_ingest_refuses_counts_that_differ_from_metadata_unless_keep_going(tmp_path: Path) -> None:
    bag = write_basic_log(tmp_path / "bag", "ros2-sqlite3", frames=10)

    def declare_more(meta: dict) -> None:  # type: ignore[type-arg]
        for entry in meta["topics_with_message_count"]:
            if entry["topic_metadata"]["name"] == "/joint_states":
                entry["message_count"] += 3

    _edit_metadata(bag, declare_more)
    log = LogFile(bag, "ros2-sqlite3")
    with pytest.raises(LogError, match=r"/joint_states: 50 messages read, 53 declared"):
        extract(log, ExtractOptions())
    report = ingest([bag], tmp_path / "out", ExtractOptions())
    assert report.failed and "53 declared" in (report.failed[0].error or "")
    assert not (tmp_path / "out" / "meta" / "episodes.parquet").exists() or len(open_dataset(tmp_path / "out")) == 0
    report = ingest([bag], tmp_path / "out2", ExtractOptions(), keep_going=True)
    (outcome,) = report.files
    assert outcome.status == "ok" and outcome.samples > 0
    assert any("/joint_states: 50 messages read, 53 declared" in w for w in outcome.warnings)


def _ros1_bag_with_broken_definitions(path: Path) -> Path:
    """A camera, an action, and two Float64 topics whose stored definitions are empty or garbled."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    types = store.types
    _, md5 = store.generate_msgdef("std_msgs/msg/Float64")
    with Writer(path) as writer:
        cam = writer.add_connection(CAMERA, "sensor_msgs/msg/CompressedImage", typestore=store)
        act = writer.add_connection("/action", "std_msgs/msg/Float64", typestore=store)
        empty = writer.add_connection("/empty", "std_msgs/msg/Float64", msgdef="", md5sum=md5)
        garbled = writer.add_connection("/garbled", "std_msgs/msg/Float64", msgdef="float64 data\n(((", md5sum=md5)
        for k in range(6):
            t = T0 + k * 100 * MS
            stamp = types["builtin_interfaces/msg/Time"](sec=t // 10**9, nanosec=t % 10**9)
            header = types["std_msgs/msg/Header"](seq=k, stamp=stamp, frame_id="cam")
            image = types["sensor_msgs/msg/CompressedImage"](
                header=header, format="jpeg", data=np.frombuffer(jpeg(k * 20), dtype=np.uint8)
            )
            writer.write(cam, t, store.serialize_ros1(image, "sensor_msgs/msg/CompressedImage"))
            value = store.serialize_ros1(types["std_msgs/msg/Float64"](data=float(k)), "std_msgs/msg/Float64")
            for conn in (act, empty, garbled):
                writer.write(conn, t, value)
    return path


def test_an_unparsable_topic_is_skipped_with_a_warning_unless_mapped(tmp_path: Path) -> None:
    from forgevla_cli.jobs.inspection import inspect_log

    bag = _ros1_bag_with_broken_definitions(tmp_path / "broken.bag")
    log = LogFile(bag, "ros1")
    report = inspect_log(log)
    problems = {t["name"]: t.get("problem") for t in report["topics"]}
    assert problems["/action"] is None and problems[CAMERA] is None
    assert "empty message definition" in (problems["/empty"] or "")
    assert "cannot be parsed" in (problems["/garbled"] or "")
    assert {t["name"]: t["count"] for t in report["topics"]} == {CAMERA: 6, "/action": 6, "/empty": 6, "/garbled": 6}
    result = extract(log, ExtractOptions(cameras=(CAMERA,), actions=("/action",), no_state=True))
    assert sum(len(ep) for ep in result.episodes) == 6
    assert [w for w in result.warnings if "/empty" in w] and [w for w in result.warnings if "/garbled" in w]
    with pytest.raises(LogError, match=r"/garbled: cannot decode: message definition"):
        extract(log, ExtractOptions(cameras=(CAMERA,), actions=("/garbled",), no_state=True))


def _early_names_bag(path: Path) -> Path:
    """A rosbag2 sqlite3 bag as 2019's ROS 2 wrote it: type names without ``/msg/``, no stored message
    definitions; camera and joint header stamps 7 ms before their messages' log time."""
    with open_log_writer(path, "ros2-sqlite3") as w:
        for k in range(8):
            stamp = T0 + k * 100 * MS
            w.write(CAMERA, stamp + 7 * MS, w.compressed_image(stamp, jpeg(k * 20)))
            w.write("/joint_states", stamp + 7 * MS, w.joint_state(stamp, [float(k), 0.0]))
            w.write("/action", stamp, w.float_array([float(k)]))  # no header: its log time counts
    con = sqlite3.connect(path / f"{path.name}.db3")
    with con:
        for (name,) in con.execute("SELECT type FROM topics").fetchall():
            con.execute("UPDATE topics SET type = ? WHERE type = ?", (name.replace("/msg/", "/"), name))
        con.execute("DELETE FROM message_definitions")
    con.close()

    def early(meta: dict) -> None:  # type: ignore[type-arg]
        for entry in meta["topics_with_message_count"]:
            entry["topic_metadata"]["type"] = entry["topic_metadata"]["type"].replace("/msg/", "/")
            entry["topic_metadata"].pop("type_description_hash", None)

    _edit_metadata(path, early)
    return path


def test_early_ros2_type_names_decode_and_use_their_header_stamps(tmp_path: Path) -> None:
    bag = _early_names_bag(tmp_path / "early")
    assert "sensor_msgs/CompressedImage" in (bag / "metadata.yaml").read_text()
    result = extract(LogFile(bag, "ros2-sqlite3"), ExtractOptions())
    (ep,) = result.episodes
    assert ((ep.timestamps - T0) // MS).tolist() == [k * 100 for k in range(8)]  # header stamps, not log times
    assert ep.actions[:, 0].tolist() == [float(k) for k in range(8)]
    assert ep.states is not None and ep.states[:, 0].tolist() == [float(k) for k in range(8)]


def _png(pixels: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", pixels)
    assert ok
    return buf.tobytes()


@pytest.mark.parametrize("channels", [1, 4])
def test_grey_and_rgba_compressed_frames_are_stored_as_rgb(tmp_path: Path, channels: int) -> None:
    rng = np.random.default_rng(channels)
    frames = [rng.integers(0, 255, (16, 24, channels), dtype=np.uint8).squeeze() for _ in range(6)]
    bag = tmp_path / "log.mcap"
    with open_log_writer(bag, "ros2-mcap") as w:
        for k, frame in enumerate(frames):
            stamp = T0 + k * 100 * MS
            w.write(CAMERA, stamp, w.compressed_image(stamp, _png(frame), fmt="png"))
            w.write("/action", stamp, w.float_array([float(k)]))
    ingest([bag], tmp_path / "out", ExtractOptions(no_state=True))
    ds = open_dataset(tmp_path / "out")
    (ep,) = list(ds.episodes())
    stored = ep.images["camera_front"]
    assert stored.shape == (6, 16, 24, 3)
    for got, frame in zip(stored, frames, strict=True):
        want = cv2.cvtColor(frame, cv2.COLOR_GRAY2RGB if channels == 1 else cv2.COLOR_BGRA2RGB)
        assert np.array_equal(got, want)


def test_stored_as_rgb_reads_the_header() -> None:
    img = np.zeros((8, 8, 3), np.uint8)
    assert stored_as_rgb(_png(img), "png")
    assert not stored_as_rgb(_png(img[:, :, 0]), "png")
    assert not stored_as_rgb(_png(img.astype(np.uint16)), "png")
    assert stored_as_rgb(jpeg(10), "jpeg")
    ok, grey = cv2.imencode(".jpg", img[:, :, 0])
    assert ok and not stored_as_rgb(grey.tobytes(), "jpeg")


def test_unsupported_raw_encoding_is_one_line(tmp_path: Path) -> None:
    bag = tmp_path / "log.mcap"
    with open_log_writer(bag, "ros2-mcap") as w:
        for k in range(3):
            stamp = T0 + k * 100 * MS
            w.write("/camera/image_raw", stamp, w.raw_image(stamp, np.zeros((4, 4, 2), np.uint8), "yuv422"))
            w.write("/action", stamp, w.float_array([float(k)]))
    with pytest.raises(LogError, match=r"unsupported image encoding 'yuv422'") as err:
        extract(LogFile(bag, "ros2-mcap"), ExtractOptions(no_state=True))
    assert "\n" not in str(err.value)


def test_rgb_compressed_frames_keep_their_bytes() -> None:
    from types import SimpleNamespace

    data = jpeg(30)
    msg = SimpleNamespace(format="jpeg", data=np.frombuffer(data, np.uint8))
    prep = ImagePreparer(COMPRESSED_IMAGE, None, False)
    assert prep(msg).data == data and prep(msg).data == data


def test_ingest_cli_names_the_skipped_topics(tmp_path: Path) -> None:
    from click.testing import CliRunner

    from forgevla_cli.cli import main

    bag = _ros1_bag_with_broken_definitions(tmp_path / "broken.bag")
    args = ["ingest", str(bag), "--out", str(tmp_path / "out"), "--camera", CAMERA, "--action", "/action"]
    result = CliRunner().invoke(main, [*args, "--no-state"])
    assert result.exit_code == 0, result.stderr
    warnings = [line for line in result.stderr.splitlines() if line.startswith("WARNING: ")]
    assert len(warnings) == 2 and "/empty" in warnings[0] and "/garbled" in warnings[1]
    result = CliRunner().invoke(
        main,
        ["ingest", str(bag), "--out", str(tmp_path / "o2"), "--camera", CAMERA, "--action", "/garbled", "--no-state"],
    )
    assert result.exit_code == 1
    errors = [line for line in result.stderr.splitlines() if line.startswith("ERROR: ")]
    assert len(errors) == 1 and "/garbled: cannot decode" in errors[0]
