"""The command line: exit codes, one-line errors naming the file, --json, help, config mapping."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from forgevla_cli import __version__
from forgevla_cli.cli import main
from forgevla_cli.logs.writers import open_log_writer
from tests.conftest import CAMERA, T0, jpeg, write_basic_log

MS = 1_000_000


def run(*args: str | Path, cwd: Path | None = None) -> tuple[int, str, str]:
    runner = CliRunner()
    old = Path.cwd()
    if cwd:
        os.chdir(cwd)
    try:
        result = runner.invoke(main, [str(a) for a in args], catch_exceptions=False)
    finally:
        os.chdir(old)
    return result.exit_code, result.stdout, result.stderr


def test_version_and_module_entry_point() -> None:
    code, out, _ = run("--version")
    assert code == 0 and __version__ in out
    proc = subprocess.run(
        [sys.executable, "-m", "forgevla_cli", "--version"], capture_output=True, text=True, check=True
    )
    assert __version__ in proc.stdout


@pytest.mark.parametrize("command", ["ingest", "inspect", "simulate", "train-classifier", "annotate"])
def test_help_has_an_example(command: str) -> None:
    code, out, _ = run(command, "--help")
    assert code == 0 and "Examples:" in out and f"forgevla {command} " in out


def test_ingest_json_and_inspect_json(tmp_path: Path) -> None:
    log = write_basic_log(tmp_path / "a.bag", "ros1", frames=10)
    code, out, err = run("ingest", log, "--out", tmp_path / "ds", "--json", "-j", "1")
    assert code == 0, err
    summary = json.loads(out)
    assert summary["files_ok"] == 1 and summary["episodes"] == 1 and summary["samples"] == 10
    assert "camera: /camera/front/image_raw/compressed (the only image topic)" in summary["notes"]
    code, out, _ = run("inspect", log, tmp_path / "ds", "--json")
    assert code == 0
    log_report, ds_report = json.loads(out)
    topics = {t["name"]: t for t in log_report["topics"]}
    assert log_report["storage"] == "ros1" and log_report["message_count"] == 10 + 50 + 10
    assert topics[CAMERA]["encoding"] == "jpeg" and (topics[CAMERA]["width"], topics[CAMERA]["height"]) == (32, 32)
    assert topics["/joint_states"]["rate_hz"] == pytest.approx(50.0)
    assert topics["/joint_states"]["type"] == "sensor_msgs/msg/JointState"
    assert ds_report["kind"] == "dataset" and ds_report["episodes"] == 1 and ds_report["samples"] == 10
    code, out, _ = run("inspect", tmp_path / "ds")
    assert code == 0 and "1 episodes, 10 samples" in out


def test_mapping_from_config_and_flags_win(tmp_path: Path) -> None:
    logs = tmp_path / "logs"
    logs.mkdir()
    with open_log_writer(logs / "two.bag", "ros1") as w:
        for k in range(4):
            s = T0 + k * 100 * MS
            w.write("/cam_a", s, w.compressed_image(s, jpeg(10)))
            w.write("/cam_b", s, w.compressed_image(s, jpeg(200)))
            w.write("/action", s, w.float_array([k]))
            w.write("/js", s, w.joint_state(s, [k]))
            w.write("/ee", s, w.pose_stamped(s, [k, 0, 0], [0, 0, 0, 1]))
    code, _, err = run("ingest", logs, "--out", tmp_path / "x")
    assert code == 2
    assert err.strip().splitlines()[-2] == (
        f"ERROR: {logs / 'two.bag'}: several camera topics; choose with --camera (candidates: /cam_a, /cam_b)"
    )
    (tmp_path / "forgevla.toml").write_text('[ingest]\ncameras = ["/cam_b"]\nstate = "/js"\n')
    code, out, err = run("ingest", "logs", "--out", "ds", "--json", cwd=tmp_path)
    assert code == 0, err
    ep = json.loads(out)
    assert ep["samples"] == 4
    from forgevla_cli.dataset import open_dataset

    ds = open_dataset(tmp_path / "ds")
    assert ds.cameras == ["cam_b"] and ds.info["state_dim"] == 1
    code, out, err = run(
        "ingest", "logs", "--out", "ds2", "--camera", "/cam_a:left", "--state", "/ee:position", cwd=tmp_path
    )
    assert code == 0, err
    ds2 = open_dataset(tmp_path / "ds2")
    assert ds2.cameras == ["left"] and ds2.info["state_dim"] == 3


def _bad(tmp_path: Path, kind: str) -> tuple[Path, str]:
    """A bad log and the exact error line it must give."""
    good = write_basic_log(tmp_path / "good.bag", "ros1", frames=6)
    data = good.read_bytes()
    if kind == "truncated-bag":
        p = tmp_path / "t.bag"
        p.write_bytes(data[: len(data) // 2])
        return p, f"{p}: cannot read ros1 log: Bag index looks damaged: ('Header could not be read from file.',)"
    if kind == "truncated-mcap":
        src = write_basic_log(tmp_path / "m.mcap", "mcap-ros2", frames=6).read_bytes()
        p = tmp_path / "t.mcap"
        p.write_bytes(src[: len(src) // 2])
        return p, f"{p}: cannot read ros2-mcap log: File end magic is invalid."
    if kind == "truncated-db3":
        write_basic_log(tmp_path / "s", "ros2-sqlite3", frames=6)
        src = (tmp_path / "s" / "s.db3").read_bytes()
        p = tmp_path / "t.db3"
        p.write_bytes(src[: len(src) // 2])
        return p, f"{p}: cannot read ros2-sqlite3 log: Cannot open database {p}: database disk image is malformed"
    if kind == "truncated-hdf5":
        h = tmp_path / "h.hdf5"
        with h5py.File(h, "w") as f:
            f.create_dataset("data/demo_0/actions", data=np.zeros((10, 7)))
        src = h.read_bytes()
        p = tmp_path / "t.hdf5"
        p.write_bytes(src[: len(src) // 2])
        return p, (
            f"{p}: cannot read HDF5 file: Unable to synchronously open file (truncated file: "
            f"eof = {len(src) // 2}, sblock->base_addr = 0, stored_eof = {len(src)})"
        )
    if kind == "empty":
        p = tmp_path / "e.mcap"
        p.write_bytes(b"")
        return p, f"{p}: empty file"
    if kind == "garbage":
        p = tmp_path / "g.bag"
        p.write_bytes(b"not a bag at all " * 200)
        return p, f"{p}: cannot read ros1 log: File magic is invalid."
    if kind == "bad-image":
        p = tmp_path / "img.bag"
        with open_log_writer(p, "ros1") as w:
            for k in range(4):
                s = T0 + k * 100 * MS
                data = jpeg(10) if k != 2 else b"\xff\xd8" + b"\x00" * 64
                w.write(CAMERA, s, w.compressed_image(s, data))
                w.write("/action", s, w.float_array([k]))
        return p, f"{p}: {CAMERA}: message 2 at 1700000000.200000000 s: truncated JPEG (no end-of-image marker)"
    if kind == "unknown-type":
        p = tmp_path / "str.bag"
        with open_log_writer(p, "ros1") as w:
            for k in range(3):
                s = T0 + k * 100 * MS
                w.write(CAMERA, s, w.compressed_image(s, jpeg(10)))
                w.write("/action", s, w.message("std_msgs/msg/String", data="go"))
        return p, f"{p}: action topic /action has unsupported message type std_msgs/msg/String"
    if kind in ("out-of-order", "duplicate"):
        p = tmp_path / f"{kind}.bag"
        stamps = [0, 100, 50, 200] if kind == "out-of-order" else [0, 100, 100, 200]
        with open_log_writer(p, "ros1") as w:
            for k, ms in enumerate(stamps):
                log_ns = T0 + k * 100 * MS
                w.write(CAMERA, log_ns, w.compressed_image(log_ns, jpeg(10)))
                w.write("/action", log_ns, w.joint_state(T0 + ms * MS, [k]))
        prev, cur = stamps[1], stamps[2]
        return p, (
            f"{p}: /action: {kind} header timestamp 1700000000.{cur:03d}000000 s at message 2 "
            f"(previous 1700000000.{prev:03d}000000 s)"
        )
    raise AssertionError(kind)


BAD = [
    "truncated-bag",
    "truncated-mcap",
    "truncated-db3",
    "truncated-hdf5",
    "empty",
    "garbage",
    "bad-image",
    "unknown-type",
    "out-of-order",
    "duplicate",
]


@pytest.mark.parametrize("kind", BAD)
def test_bad_input_gives_one_line_and_exit_1(tmp_path: Path, kind: str) -> None:
    bad, message = _bad(tmp_path, kind)
    out = tmp_path / "out"
    code, _stdout, err = run("-q", "ingest", bad, "--out", out, "-j", "1")
    assert code == 1
    assert err.splitlines() == [f"ERROR: {message}"]
    from forgevla_cli.dataset.reader import is_dataset

    assert not is_dataset(out)  # nothing half-written


def test_keep_going_ingests_the_rest_and_exits_1(tmp_path: Path) -> None:
    bad, message = _bad(tmp_path, "bad-image")
    good = tmp_path / "good.bag"
    code, out, err = run("ingest", good, bad, "--out", tmp_path / "ds", "--keep-going", "--json", "-j", "2")
    assert code == 1
    assert f"ERROR: {message}" in err.splitlines()
    summary = json.loads(out)
    assert (summary["files_ok"], summary["files_failed"], summary["episodes"]) == (1, 1, 1)
    code, out, err = run("ingest", good, bad, "--out", tmp_path / "ds2", "--json", "-j", "1")
    assert code == 1  # without --keep-going the job stops at the bad file; the good one before it is kept
    assert json.loads(out)["files_ok"] == 1


def test_usage_errors_exit_2(tmp_path: Path) -> None:
    code, _, err = run("ingest", tmp_path / "missing", "--out", tmp_path / "o")
    assert code == 2 and err.strip() == f"ERROR: {tmp_path / 'missing'}: no such file or folder"
    code, _, err = run("ingest", tmp_path, "--out", tmp_path / "o", "--image-size", "abc")
    assert code == 2 and "bad --image-size 'abc'" in err
    code, _, _ = run("ingest", tmp_path, "--out", tmp_path / "o", "--workers", "0")
    assert code == 2
    write_basic_log(tmp_path / "a.bag", "ros1", frames=3)
    code, _, err = run("ingest", tmp_path, "--out", tmp_path)
    assert code == 2 and "the output folder is (or holds) the input" in err


def test_inspect_reports_unreadable_files_and_continues(tmp_path: Path) -> None:
    write_basic_log(tmp_path / "a.bag", "ros1", frames=3)
    (tmp_path / "b.mcap").write_bytes(b"")
    code, out, err = run("inspect", tmp_path, "--json")
    assert code == 1
    assert [r["path"] for r in json.loads(out)] == [str(tmp_path / "a.bag")]
    assert err.strip() == f"ERROR: {tmp_path / 'b.mcap'}: empty file"


def test_hdf5_libero_layout(tmp_path: Path) -> None:
    path = tmp_path / "put_the_bowl_on_the_plate_demo.hdf5"
    rng = np.random.default_rng(1)
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        for d, length in enumerate([5, 7]):
            g = data.create_group(f"demo_{d}")
            g.create_dataset("obs/agentview_rgb", data=rng.integers(0, 255, (length, 16, 16, 3), dtype=np.uint8))
            g.create_dataset("obs/eye_in_hand_rgb", data=rng.integers(0, 255, (length, 8, 8, 3), dtype=np.uint8))
            g.create_dataset("obs/joint_states", data=np.arange(length * 7).reshape(length, 7) + d)
            g.create_dataset("obs/gripper_states", data=np.zeros((length, 2)))
            g.create_dataset("actions", data=np.ones((length, 7)) * d)
    code, _, err = run("ingest", path, "--out", tmp_path / "x", "--camera", "agentview_rgb")
    assert code == 2 and "several state topics" in err and "obs/gripper_states, obs/joint_states" in err
    code, out, err = run(
        "ingest",
        path,
        "--out",
        tmp_path / "ds",
        "--camera",
        "agentview_rgb",
        "--camera",
        "eye_in_hand_rgb",
        "--state",
        "joint_states",
        "--state",
        "obs/gripper_states",
        "--json",
    )
    assert code == 0, err
    from forgevla_cli.dataset import open_dataset

    ds = open_dataset(tmp_path / "ds")
    assert len(ds) == 2 and ds.num_samples == 12 and ds.fps == 20.0
    assert ds.instructions == ["put the bowl on the plate"]
    ep = ds.episode(1)
    assert ep.task == "put the bowl on the plate" and ep.segment == "demo_1"
    with h5py.File(path) as f:
        assert np.array_equal(ep.images["agentview_rgb"], f["data/demo_1/obs/agentview_rgb"][:])
        assert np.array_equal(ep.images["eye_in_hand_rgb"], f["data/demo_1/obs/eye_in_hand_rgb"][:])
        assert ep.states is not None
        assert np.array_equal(ep.states[:, :7], f["data/demo_1/obs/joint_states"][:].astype(np.float32))
    assert ((ep.timestamps - ep.timestamps[0]) // MS).tolist() == [k * 50 for k in range(7)]
    code, out, _ = run("inspect", path, "--json")
    (report,) = json.loads(out)
    assert report["storage"] == "hdf5-robomimic" and report["demos"] == 2 and report["samples"] == 12
    assert report["instruction"] == "put the bowl on the plate"


def test_image_size_resizes_every_camera(tmp_path: Path) -> None:
    log = write_basic_log(tmp_path / "a.bag", "ros1", frames=3)
    code, _, err = run("ingest", log, "--out", tmp_path / "ds", "--image-size", "8")
    assert code == 0, err
    from forgevla_cli.dataset import open_dataset

    frames = open_dataset(tmp_path / "ds").episode(0).images["camera_front"]
    assert frames.shape == (3, 8, 8, 3)
    assert cv2.imdecode is not None


def test_debug_shows_a_traceback(tmp_path: Path) -> None:
    code, _, err = run("--debug", "ingest", tmp_path / "missing", "--out", tmp_path / "o")
    assert code == 2 and "Traceback" in err and err.strip().endswith("no such file or folder")


def test_bad_config_is_one_line_and_exit_2(tmp_path: Path) -> None:
    write_basic_log(tmp_path / "a.bag", "ros1", frames=3)
    (tmp_path / "forgevla.toml").write_text("[ingest]\ncamras = ['/x']\n")
    code, _, err = run("ingest", "a.bag", "--out", "ds", cwd=tmp_path)
    assert code == 2 and err.strip() == f"ERROR: {tmp_path / 'forgevla.toml'}: unknown key 'camras' in [ingest]"
    (tmp_path / "forgevla.toml").write_text("[ingest]\nimage_size = 'big'\n")
    code, _, err = run("ingest", "a.bag", "--out", "ds", cwd=tmp_path)
    assert code == 2 and "bad image_size 'big'" in err
