"""Benchmark: `forgevla ingest` against its floor (read + JPEG-decode the same frames in a bare loop).

Builds a ROS2-mcap and a ROS1 archive (8 logs x 1,000 frames = 8,000 JPEG frames at 128x128, 10 Hz, plus
50 Hz joint states), then times, in the same run:
  floor  - one process: rosbags AnyReader over the camera topic, deserialise, cv2.imdecode every frame;
  ingest - forgevla's ingest job with 1 and with 2 workers: read every message, align the joint states
           on the frames (header stamps), validate every frame, write the dataset; mapping
           --action /joint_states:velocity --state /joint_states:position.
Prints median frames/s, the median of paired ratios to the floor, and a Markdown table. Not a test.

The ingest output is a LeRobot v3.0 dataset. With the LeRobot checking venv (`make setup-lerobot`), the
LeRobot table compares, on the ros2-mcap archive: the dataset's size against forgevla's format 1 (the
same frames, rewritten in that layout here) and against what LeRobot's own writer makes of the same
episodes (image features: PNG; video features: h264 MP4), the writers' wall times, and the samples/s
of LeRobot's own reader (`LeRobotDataset[i]` over every item) on our files and on LeRobot's. `--profile`
prints where one ingest worker's time goes.

    python pipelines/bench/ingest.py [--logs 8] [--frames 1000] [--repeats 9] [--no-lerobot] [--profile]
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from forgevla_cli.jobs.ingest import ingest
from forgevla_cli.logs.episode import ExtractOptions
from forgevla_cli.logs.writers import open_log_writer

CAMERA = "/camera/image_raw/compressed"
T0 = 1_700_000_000_000_000_000


def frame(rng: np.random.Generator, k: int) -> bytes:
    """A 128x128 scene-like JPEG: smooth background, a moving block, sensor noise (~5 KB)."""
    y, x = np.mgrid[0:128, 0:128]
    img = np.stack([(x + k) % 256, (y * 2) % 256, (x + y) % 256], axis=-1).astype(np.uint8)
    cx, cy = 20 + (k * 3) % 88, 30 + (k * 5) % 70
    img[cy : cy + 20, cx : cx + 20] = (30, 200, 60)
    img = np.clip(img + rng.normal(0, 6, img.shape), 0, 255).astype(np.uint8)
    _ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
    return buf.tobytes()


def build(folder: Path, storage: str, logs: int, frames: int) -> int:
    rng = np.random.default_rng(0)
    jpegs = [frame(rng, k) for k in range(frames)]
    folder.mkdir(parents=True)
    for i in range(logs):
        name = folder / (f"run{i:02d}.bag" if storage == "ros1" else f"run{i:02d}")
        with open_log_writer(name, storage) as w:
            for t in range(frames * 5):  # 50 Hz ticks
                stamp = T0 + i * 10**12 + t * 20_000_000
                q = np.arange(7) + t * 0.01
                w.write("/joint_states", stamp, w.joint_state(stamp, np.sin(q), np.cos(q)))
                if t % 5 == 0:
                    w.write(CAMERA, stamp, w.compressed_image(stamp, jpegs[t // 5]))
    return logs * frames


def floor(folder: Path) -> tuple[float, int]:
    """Read + deserialise + decode every camera frame in one bare loop."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    paths = sorted(p for p in folder.iterdir() if not p.name.startswith("."))
    start = time.perf_counter()
    n = 0
    with AnyReader(paths, default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        cons = [c for c in reader.connections if c.topic == CAMERA]
        for con, _t, raw in reader.messages(connections=cons):
            msg = reader.deserialize(raw, con.msgtype)
            img = cv2.imdecode(msg.data, cv2.IMREAD_COLOR)
            assert img is not None
            n += 1
    return time.perf_counter() - start, n


def ours(folder: Path, out: Path, workers: int) -> tuple[float, int]:
    shutil.rmtree(out, ignore_errors=True)
    start = time.perf_counter()
    report = ingest(
        [folder],
        out,
        ExtractOptions(actions=("/joint_states:velocity",), states=("/joint_states:position",)),
        workers=workers,
    )
    elapsed = time.perf_counter() - start
    summary = report.to_dict()
    assert summary["files_failed"] == 0, summary
    return elapsed, int(summary["samples"])


def dir_bytes(root: Path) -> int:
    return sum(p.stat().st_size for p in root.rglob("*") if p.is_file())


def as_format1(src: Path, dst: Path) -> int:
    """The same episodes in forgevla's format 1 (bare binary frames, int64 ns timestamps, one manifest):
    the size a site's dataset had before LeRobot v3.0."""
    import json

    import pyarrow as pa
    import pyarrow.parquet as pq

    from forgevla_cli.dataset import format as fmt
    from forgevla_cli.dataset.reader import open_dataset
    from forgevla_cli.dataset.writer import write_parquet

    ds = open_dataset(src)
    (dst / "meta").mkdir(parents=True)
    info = {k: v for k, v in ds.info.items() if k != "layout"}
    (dst / fmt.INFO).write_text(json.dumps({**info, "format_version": 1}))
    rows = []
    for ep in ds.episodes():
        cols = {"frame_index": pa.array(np.arange(len(ep))), "timestamp": pa.array(ep.timestamps)}
        cols |= {fmt.IMAGE_PREFIX + c: pa.array(f, pa.binary()) for c, f in ep.encoded_images.items()}
        if ep.states is not None:
            cols[fmt.STATE] = pa.FixedSizeListArray.from_arrays(pa.array(ep.states.ravel()), ep.states.shape[1])
        cols[fmt.ACTION] = pa.FixedSizeListArray.from_arrays(pa.array(ep.actions.ravel()), ep.actions.shape[1])
        path = dst / fmt.data_file(ep.index)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_parquet(path, pa.table(cols))
        row = ds.rows[ep.index]
        rows.append({k: row.get(k) for k in fmt.LEGACY_EPISODES_SCHEMA.names} | {"data_file": fmt.data_file(ep.index)})
    pq.write_table(pa.Table.from_pylist(rows, schema=fmt.LEGACY_EPISODES_SCHEMA), dst / fmt.LEGACY_EPISODES)
    return dir_bytes(dst)


def lerobot_table(ours_dir: Path, tmp: Path, repeats: int) -> None:
    """Sizes, writer times and LeRobot's reader on our files against LeRobot's own, same episodes."""
    from forgevla_cli.dataset import format as fmt
    from forgevla_cli.dataset.reader import open_dataset
    from forgevla_cli.imaging import decode_image
    from tests.compat.lerobot import read_with_lerobot, write_with_lerobot

    ds = open_dataset(ours_dir)
    eps = list(ds.episodes())
    spec = {
        "fps": int(ds.fps),
        "episode_lengths": np.array([len(e) for e in eps]),
        "tasks": np.array([fmt.NO_TASK] * len(eps)),
        "action": np.concatenate([e.actions for e in eps]),
        "state": np.concatenate([e.states for e in eps if e.states is not None]),
    }
    for cam in ds.cameras:
        spec[f"images_{cam}"] = np.stack([decode_image(b) for e in eps for b in e.encoded_images[cam]])
    n = int(spec["action"].shape[0])
    sizes = {"forgevla (LeRobot v3.0, image features: the logged JPEG)": dir_bytes(ours_dir),
             "forgevla format 1": as_format1(ours_dir, tmp / "format1")}  # fmt: skip
    write_s, read_rates = {}, {}
    for name, videos in (("LeRobot writer, image features (PNG)", False), ("LeRobot writer, video (h264)", True)):
        root = tmp / ("lr-video" if videos else "lr-image")
        start = time.perf_counter()
        write_with_lerobot(root, spec, videos=videos, timeout=3600)
        write_s[name] = time.perf_counter() - start
        sizes[name] = dir_bytes(root)
        read_rates[name] = [n / float(read_with_lerobot(root, timeout=3600)["read_s"]) for _ in range(repeats)]
    read_rates["forgevla's files"] = [n / float(read_with_lerobot(ours_dir, timeout=3600)["read_s"])
                                      for _ in range(repeats)]  # fmt: skip
    ours_rate = statistics.median(read_rates["forgevla's files"])
    print(f"\nLeRobot: {n} frames, {len(eps)} episodes; LeRobot's reader, median of {repeats} walks")
    print("| dataset | size (MB) | vs ours | writer wall (s) | LeRobot reader samples/s | ours / this |")
    print("|---|---|---|---|---|---|")
    ours_size = sizes["forgevla (LeRobot v3.0, image features: the logged JPEG)"]
    for name, size in sizes.items():
        rate = read_rates.get(name) or (read_rates["forgevla's files"] if name.startswith("forgevla (") else None)
        r = statistics.median(rate) if rate else None
        wall = f"{write_s[name]:.1f}" if name in write_s else ""
        print(f"| {name} | {size / 1e6:.1f} | {size / ours_size:.2f} | {wall} | "
              f"{'' if r is None else f'{r:,.0f}'} | {'' if r is None else f'{ours_rate / r:.2f}'} |")  # fmt: skip


def profile(folder: Path, out: Path) -> None:
    """Where one ingest worker's time goes (cumulative, the top functions)."""
    import cProfile
    import pstats

    prof = cProfile.Profile()
    prof.enable()
    ours(folder, out, 1)
    prof.disable()
    pstats.Stats(prof).sort_stats("cumulative").print_stats(25)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--logs", type=int, default=8)
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--no-lerobot", action="store_true", help="skip the LeRobot table")
    ap.add_argument("--profile", action="store_true", help="profile one ingest worker and stop")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    print(
        f"# ingest benchmark, {time.strftime('%Y-%m-%d')}, {platform.machine()}, {os.cpu_count()} cores, "
        f"python {platform.python_version()}"
    )
    rows = []
    with tempfile.TemporaryDirectory(prefix="forgevla-bench-") as tmp:
        for storage in ("ros2-mcap", "ros1"):
            folder = Path(tmp) / storage
            frames = build(folder, storage, args.logs, args.frames)
            floor(folder)  # warm the page cache and imports
            if args.profile:
                profile(folder, Path(tmp) / "profiled")
                return
            f_times, o1_times, o2_times, r1, r2 = [], [], [], [], []
            for _ in range(args.repeats):
                # paired: each ratio compares runs made back to back, so machine noise cancels
                fa, n = floor(folder)
                assert n == frames
                t1, n = ours(folder, Path(tmp) / "out1", 1)
                assert n == frames, n
                fb, _ = floor(folder)
                t2, _ = ours(folder, Path(tmp) / "out2", 2)
                f_times += [fa, fb]
                o1_times.append(t1)
                o2_times.append(t2)
                r1.append(fa / t1)
                r2.append(fb / t2)
            f, o1, o2 = (frames / statistics.median(x) for x in (f_times, o1_times, o2_times))
            q1, q2 = statistics.median(r1), statistics.median(r2)
            rows.append((storage, frames, f, o1, q1, o2, q2))
            print(
                f"{storage}: {frames} frames  floor {f:,.0f} frames/s  ingest 1 worker {o1:,.0f} frames/s "
                f"({q1:.2f}x)  2 workers {o2:,.0f} frames/s ({q2:.2f}x)  [ratios per pair: "
                f"{min(r1):.2f}-{max(r1):.2f}, {min(r2):.2f}-{max(r2):.2f}]"
            )
    print("\n| archive | frames | floor frames/s | ingest -j1 frames/s | ratio | ingest -j2 frames/s | ratio |")
    print("|---|---|---|---|---|---|---|")
    for storage, frames, f, o1, q1, o2, q2 in rows:
        print(f"| {storage} | {frames} | {f:,.0f} | {o1:,.0f} | {q1:.2f} | {o2:,.0f} | {q2:.2f} |")
    if not args.no_lerobot:
        with tempfile.TemporaryDirectory(prefix="forgevla-bench-lr-") as tmp2:
            folder = Path(tmp2) / "ros2-mcap"
            build(folder, "ros2-mcap", args.logs, args.frames)
            ours(folder, Path(tmp2) / "ours", 1)
            lerobot_table(Path(tmp2) / "ours", Path(tmp2), max(1, min(3, args.repeats)))


if __name__ == "__main__":
    main()
