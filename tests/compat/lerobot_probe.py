"""Read or write a LeRobot dataset with LeRobot's own code, for forgevla's compatibility tests.

Run by the LeRobot checking venv's python (``make setup-lerobot`` builds ``.venv-lerobot``), with
``tests/compat/shim`` on PYTHONPATH (a stand-in ``torchvision``) and the Hugging Face offline variables set;
``tests/compat/lerobot.py`` does all of that. Never imported by pytest, and imports nothing from forgevla.
Every array goes through ``np.savez`` without pickling: strings are fixed-width unicode arrays, and nested data
is a JSON string in a 0-d unicode array. On failure the script prints one line ``lerobot_probe: <what>: <error>``
to stderr and exits with status 1 (2 for a bad command line).

Subcommands
-----------

``read DIR OUT.npz [--repo-id local/x]``
    Opens ``LeRobotDataset(repo_id, root=DIR)`` and walks ``ds[i]`` for every ``i`` in order. OUT.npz keys:

    per item, N = len(ds) rows, in walk order
        ``index``, ``episode_index``, ``frame_index``, ``task_index`` int64 (N,); ``timestamp`` float32 (N,);
        ``task`` unicode (N,);
        every other non-camera feature of ``ds.meta.features`` under its own name, e.g. ``action`` (N, A) and
        ``observation.state`` (N, S), in the feature's dtype;
        every camera key of ``ds.meta.camera_keys`` under its own name, e.g. ``observation.images.front``, as
        uint8 (N, H, W, C): ``(chw * 255).round()`` clamped to [0, 255], permuted to HWC.
    metadata
        ``fps`` float64 0-d (``ds.meta.fps`` as stored in info.json, converted to float); ``total_episodes``,
        ``total_frames``, ``num_items`` (= N) int64 0-d; ``camera_keys`` unicode (K,); ``info_json`` 0-d JSON
        string of ``meta/info.json`` as LeRobot loaded it; ``lerobot_version`` 0-d string;
        ``episodes.episode_index``, ``episodes.dataset_from_index``, ``episodes.dataset_to_index``,
        ``episodes.length`` int64 (E,) and ``episodes.tasks`` 0-d JSON string (a list of E lists of task strings),
        all from ``ds.meta.episodes`` in its row order;
        ``tasks.task`` unicode (T,) and ``tasks.task_index`` int64 (T,) from ``ds.meta.tasks``, plus ``tasks_json``
        0-d JSON string of the same table as {task: task_index};
        ``open_s`` float64 0-d (seconds to construct the dataset) and ``read_s`` float64 0-d (seconds for the walk
        over all items, conversion to numpy included), so samples/s = ``num_items / read_s``.

``write DIR SPEC.npz [--videos] [--vcodec h264] [--repo-id local/x] [--robot-type NAME]``
    Creates a dataset at DIR with ``LeRobotDataset.create(repo_id, fps, root=DIR, features=..., use_videos=...)``,
    then for each episode ``add_frame({..., "task": str})`` per frame and ``save_episode()``, then ``finalize()``.
    DIR must not exist yet (LeRobot refuses an existing root). SPEC.npz keys (N = total frames, E = episodes):

    ``fps``             0-d int or float
    ``episode_lengths`` (E,) int, frames per episode, summing to N
    ``tasks``           (E,) unicode, the task string of each episode
    ``action``          (N, A) float32, required
    ``state``           (N, S) float32, optional -> feature ``observation.state``
    ``images_<camera>`` (N, H, W, 3) uint8, zero or more -> feature ``observation.images.<camera>``, of dtype
                        "image" (PNG in the parquet files) or, with ``--videos``, "video" (MP4 encoded by LeRobot
                        through PyAV with ``--vcodec``: ``h264`` (libx264, the default here) or ``libsvtav1``
                        (LeRobot's own default) both round-trip; ``hevc`` encodes but its B-frames fail LeRobot's
                        PyAV read-back (FrameTimestampError); a non-integer fps fails to encode (PyAV wants a
                        rational rate), while image datasets take one)

``--log-level LEVEL`` (both subcommands, default ERROR) sets Python's logging and libav's log level.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

# this script's folder holds tests/compat/lerobot.py, which would shadow the lerobot package
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _HERE]

import numpy as np  # noqa: E402

FIXED_ITEM_KEYS = ("index", "episode_index", "frame_index", "task_index", "timestamp")


class ProbeError(Exception):
    pass


def _str_array(values: list[str]) -> np.ndarray:
    # fixed-width unicode; np.array of an empty list would be float64
    width = max((len(v) for v in values), default=1) or 1
    return np.array(values, dtype=f"<U{width}")


def _json0d(obj: Any) -> np.ndarray:
    return np.array(json.dumps(obj, ensure_ascii=False))


def _save_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    for key, arr in arrays.items():
        if arr.dtype == object:
            raise ProbeError(f"refusing to save object array {key!r}")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp.npz", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **arrays)  # type: ignore[arg-type]
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _to_numpy(value: Any) -> np.ndarray:
    if hasattr(value, "numpy"):
        return value.detach().cpu().numpy()
    return np.asarray(value)


def cmd_read(root: Path, out: Path, repo_id: str) -> None:
    import lerobot
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    if not (root / "meta" / "info.json").is_file():
        raise ProbeError(f"{root}/meta/info.json does not exist")
    t0 = time.perf_counter()
    ds = LeRobotDataset(repo_id, root=root)
    open_s = time.perf_counter() - t0
    meta = ds.meta
    camera_keys = list(meta.camera_keys)
    other_keys = [
        k
        for k, ft in meta.features.items()
        if k not in camera_keys and k not in FIXED_ITEM_KEYS and ft["dtype"] not in ("string",)
    ]
    columns: dict[str, list[Any]] = {k: [] for k in (*FIXED_ITEM_KEYS, "task", *other_keys, *camera_keys)}

    t0 = time.perf_counter()
    n = len(ds)
    for i in range(n):
        item = ds[i]
        for key in FIXED_ITEM_KEYS:
            columns[key].append(_to_numpy(item[key]).reshape(()))
        columns["task"].append(str(item["task"]))
        for key in other_keys:
            columns[key].append(_to_numpy(item[key]))
        for key in camera_keys:
            chw = item[key]
            if not isinstance(chw, torch.Tensor) or chw.ndim != 3:
                raise ProbeError(f"item {i}: {key} is not a CxHxW tensor ({type(chw).__name__})")
            hwc = (chw * 255).round().clamp(0, 255).to(torch.uint8).permute(1, 2, 0)
            columns[key].append(hwc.numpy())
    read_s = time.perf_counter() - t0

    arrays: dict[str, np.ndarray] = {}
    for key in ("index", "episode_index", "frame_index", "task_index"):
        arrays[key] = np.array(columns[key], dtype=np.int64).reshape(n)
    arrays["timestamp"] = np.array(columns["timestamp"], dtype=np.float32).reshape(n)
    arrays["task"] = _str_array(columns["task"])
    for key in other_keys:
        shape = tuple(meta.features[key]["shape"])
        dtype = np.dtype(meta.features[key]["dtype"])
        arrays[key] = np.stack(columns[key]).astype(dtype, copy=False) if n else np.zeros((0, *shape), dtype=dtype)
    for key in camera_keys:
        arrays[key] = np.stack(columns[key]) if n else np.zeros((0, 0, 0, 3), dtype=np.uint8)

    eps = meta.episodes
    ep_cols = set(eps.column_names)
    for col in ("episode_index", "dataset_from_index", "dataset_to_index", "length"):
        if col not in ep_cols:
            raise ProbeError(f"meta/episodes has no column {col!r} (columns: {sorted(ep_cols)})")
        arrays[f"episodes.{col}"] = np.array(eps[col], dtype=np.int64)
    ep_tasks = [list(t) for t in eps["tasks"]] if "tasks" in ep_cols else []
    arrays["episodes.tasks"] = _json0d(ep_tasks)

    tasks_df = meta.tasks
    task_names = [str(t) for t in tasks_df.index]
    task_indices = [int(v) for v in tasks_df["task_index"]]
    arrays["tasks.task"] = _str_array(task_names)
    arrays["tasks.task_index"] = np.array(task_indices, dtype=np.int64)
    arrays["tasks_json"] = _json0d(dict(zip(task_names, task_indices, strict=True)))

    arrays["fps"] = np.array(float(meta.fps))
    arrays["total_episodes"] = np.array(int(meta.total_episodes), dtype=np.int64)
    arrays["total_frames"] = np.array(int(meta.total_frames), dtype=np.int64)
    arrays["num_items"] = np.array(n, dtype=np.int64)
    arrays["camera_keys"] = _str_array(camera_keys)
    arrays["info_json"] = _json0d(meta.info)
    arrays["lerobot_version"] = np.array(str(lerobot.__version__))
    arrays["open_s"] = np.array(open_s)
    arrays["read_s"] = np.array(read_s)
    _save_npz(out, arrays)


def _load_spec(spec_path: Path) -> dict[str, np.ndarray]:
    with np.load(spec_path, allow_pickle=False) as z:
        spec = {k: z[k] for k in z.files}
    for key in ("fps", "episode_lengths", "tasks", "action"):
        if key not in spec:
            raise ProbeError(f"{spec_path} has no {key!r} (keys: {sorted(spec)})")
    lengths = spec["episode_lengths"].astype(np.int64)
    n = int(lengths.sum())
    if len(spec["tasks"]) != len(lengths):
        raise ProbeError(f"{len(spec['tasks'])} tasks for {len(lengths)} episodes")
    for key, arr in spec.items():
        if (key in ("action", "state") or key.startswith("images_")) and len(arr) != n:
            raise ProbeError(f"{key} has {len(arr)} rows, episode_lengths sum to {n}")
        if key.startswith("images_") and (arr.dtype != np.uint8 or arr.ndim != 4 or arr.shape[-1] != 3):
            raise ProbeError(f"{key} must be uint8 N x H x W x 3, got {arr.dtype} {arr.shape}")
    return spec


def cmd_write(root: Path, spec_path: Path, repo_id: str, videos: bool, vcodec: str, robot_type: str | None) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    spec = _load_spec(spec_path)
    if root.exists():
        raise ProbeError(f"{root} already exists (LeRobotDataset.create needs a fresh root)")
    fps_val = spec["fps"].item()
    fps: int | float = int(fps_val) if float(fps_val).is_integer() else float(fps_val)
    lengths = [int(x) for x in spec["episode_lengths"]]
    tasks = [str(t) for t in spec["tasks"]]
    cameras = {key[len("images_") :]: spec[key] for key in sorted(spec) if key.startswith("images_")}

    features: dict[str, dict[str, Any]] = {}
    for cam, imgs in cameras.items():
        features[f"observation.images.{cam}"] = {
            "dtype": "video" if videos else "image",
            "shape": tuple(int(s) for s in imgs.shape[1:]),
            "names": ["height", "width", "channels"],
        }
    vectors = {"action": spec["action"].astype(np.float32)}
    if "state" in spec:
        vectors["observation.state"] = spec["state"].astype(np.float32)
    for name, arr in vectors.items():
        features[name] = {
            "dtype": "float32",
            "shape": (int(arr.shape[1]),),
            "names": [f"{name.split('.')[-1]}_{j}" for j in range(arr.shape[1])],
        }

    ds = LeRobotDataset.create(
        repo_id,
        fps,  # type: ignore[arg-type]
        features=features,
        root=root,
        robot_type=robot_type,
        use_videos=videos,
        vcodec=vcodec,
        encoder_threads=1,
    )
    row = 0
    for ep, length in enumerate(lengths):
        for _ in range(length):
            frame: dict[str, Any] = {"task": tasks[ep]}
            for cam, imgs in cameras.items():
                frame[f"observation.images.{cam}"] = imgs[row]
            for name, arr in vectors.items():
                frame[name] = arr[row]
            ds.add_frame(frame)
            row += 1
        ds.save_episode(parallel_encoding=False)
    ds.finalize()


def _quiet_libav(level: str) -> None:
    # LeRobot's encoder hands libav's log back to ffmpeg's own callback, which prints INFO lines (x264 stats)
    try:
        import av.logging

        av.logging.set_libav_level(getattr(av.logging, level, av.logging.ERROR))
    except (ImportError, AttributeError):
        pass


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="lerobot_probe", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="cmd", required=True)
    p_read = sub.add_parser("read", help="walk a dataset with LeRobotDataset and save it as npz")
    p_read.add_argument("dir", type=Path)
    p_read.add_argument("out", type=Path)
    p_read.add_argument("--repo-id", default="local/x")
    p_write = sub.add_parser("write", help="create a dataset with LeRobot's writer from a SPEC.npz")
    p_write.add_argument("dir", type=Path)
    p_write.add_argument("spec", type=Path)
    p_write.add_argument("--videos", action="store_true", help="camera features as video (MP4) instead of PNG")
    p_write.add_argument("--vcodec", default="h264", help="LeRobot vcodec for --videos (default h264)")
    p_write.add_argument("--repo-id", default="local/x")
    p_write.add_argument("--robot-type", default=None)
    for p in (p_read, p_write):
        p.add_argument("--log-level", default="ERROR", help="Python logging level for LeRobot (default ERROR)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format="%(levelname)s %(name)s: %(message)s")
    _quiet_libav(args.log_level.upper())
    # lerobot re-enables datasets' progress bars after each load; with HF_DATASETS_DISABLE_PROGRESS_BARS set
    # (tests/compat/lerobot.py sets it) datasets warns about that on every call
    warnings.filterwarnings("ignore", message="Cannot enable progress bars")

    try:
        if args.cmd == "read":
            cmd_read(args.dir, args.out, args.repo_id)
        else:
            cmd_write(args.dir, args.spec, args.repo_id, args.videos, args.vcodec, args.robot_type)
    except Exception as exc:
        # the chain matters: LeRobot turns a local FileNotFoundError into a (failing, offline) Hub download
        chain: list[str] = []
        cause: BaseException | None = exc
        while cause is not None and len(chain) < 3:
            chain.append(" ".join(f"{type(cause).__name__}: {cause}".split()))
            cause = cause.__cause__ or cause.__context__
        msg = " <- ".join(chain)
        print(f"lerobot_probe: {args.cmd} {args.dir}: {msg[:2000]}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
