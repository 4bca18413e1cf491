"""``forgevla inspect``: what is in logs and datasets, as plain data the CLI renders or dumps as JSON."""

from __future__ import annotations

from collections import Counter, defaultdict
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import numpy as np

from forgevla_cli.dataset.format import INFO
from forgevla_cli.dataset.reader import is_dataset, open_dataset
from forgevla_cli.errors import ForgevlaError, LogError
from forgevla_cli.logs import hdf5
from forgevla_cli.logs.messages import IMAGE, IMAGE_TYPES, normalize_msgtype
from forgevla_cli.logs.readers import HDF5, LogFile, checked_counts, describe, discover, open_message_log

NS = 1e9


def _rate(stamps: list[int]) -> float | None:
    if len(stamps) < 2 or stamps[-1] <= stamps[0]:
        return None
    return round((len(stamps) - 1) / ((stamps[-1] - stamps[0]) / NS), 3)


def _image_info(msgtype: str, msg: Any) -> dict[str, Any]:
    if msgtype == IMAGE:
        return {"encoding": str(msg.encoding), "width": int(msg.width), "height": int(msg.height)}
    import cv2

    data = np.asarray(msg.data, dtype=np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    info: dict[str, Any] = {"encoding": str(msg.format)}
    if img is None:
        info.update(width=None, height=None, error="first frame does not decode")
    else:
        info.update(width=int(img.shape[1]), height=int(img.shape[0]))
    return info


def inspect_log(log: LogFile, keep_going: bool = False) -> dict[str, Any]:
    """Storage, duration, message count and per-topic type/count/rate (and image encoding/size).

    Every message is counted as it is read and each topic's count compared with what the log declares;
    a difference is an error, or with ``keep_going`` a warning in the report's ``warnings``. A topic
    whose messages cannot be decoded (its type unusable, or its first message not decoding) is listed,
    counted and named in ``warnings``.
    """
    if log.storage == HDF5:
        return inspect_hdf5(log)
    warnings: list[str] = []
    with ExitStack() as stack:
        reader = open_message_log(log, stack)
        storage = reader.storage
        times: dict[str, list[int]] = defaultdict(list)
        firsts: dict[str, bytes] = {}
        try:
            for topic, log_ns, raw in reader.raw_messages(reader.topics):
                times[topic].append(log_ns)
                if topic not in firsts:
                    firsts[topic] = raw
            read = {t: len(v) for t, v in times.items()}
            warnings += checked_counts(
                log.path, reader.topics, read, reader.topics, keep_going, "shows the log with a warning"
            )
            topics = []
            for name, info in sorted(reader.topics.items()):
                msgtype = normalize_msgtype(info.msgtype)
                entry: dict[str, Any] = {
                    "name": name,
                    "type": msgtype,
                    "count": len(times[name]),
                    "declared": info.count,
                    "rate_hz": _rate(times[name]),
                }
                problem = info.problem
                if problem is None and name in firsts:
                    try:
                        first = reader.deserialize(name, firsts[name])
                    except Exception as err:  # the log's own definition does not fit its data
                        problem = f"its first message does not decode: {describe(err)}"
                    else:
                        if msgtype in IMAGE_TYPES:
                            entry.update(_image_info(msgtype, first))
                if problem:
                    entry["problem"] = problem
                    warnings.append(f"{log.path}: {name}: not decoded: {problem}")
                topics.append(entry)
        except ForgevlaError:
            raise
        except Exception as err:
            raise LogError(log.path, f"cannot read {log.storage} log: {describe(err)}") from err
    count = sum(len(t) for t in times.values())
    start = min((t[0] for t in times.values() if t), default=None)
    end = max((t[-1] for t in times.values() if t), default=None)
    return {
        "path": str(log.path),
        "kind": "log",
        "storage": storage,
        "duration_s": round((end - start) / NS, 3) if start is not None and end is not None else 0.0,
        "message_count": count,
        "start_ns": start,
        "end_ns": end,
        "topics": topics,
        "warnings": warnings,
    }


def inspect_hdf5(log: LogFile) -> dict[str, Any]:
    """Demos, samples and per-key shapes of a robomimic/LIBERO file."""
    path = log.path
    with hdf5._open(path) as f:
        names = hdf5.demo_names(path, f)
        fps = float(f["data"].attrs.get("fps", 20.0))
        counts: Counter[str] = Counter()
        kinds: dict[str, dict[str, Any]] = {}
        total = 0
        for name in names:
            demo = f["data"][name]
            keys = hdf5.demo_keys(demo)
            total += int(demo["actions"].shape[0]) if "actions" in demo else 0
            for key, kind in keys.items():
                ds = demo[key]
                counts[key] += int(ds.shape[0])
                entry: dict[str, Any] = {"type": f"{ds.dtype}{list(ds.shape[1:])}"}
                if kind == IMAGE:
                    entry.update(encoding="raw uint8", width=int(ds.shape[2]), height=int(ds.shape[1]))
                kinds.setdefault(key, entry)
        topics = [{"name": k, **kinds[k], "count": counts[k], "rate_hz": fps} for k in sorted(kinds)]
        return {
            "path": str(path),
            "kind": "log",
            "storage": log.storage,
            "duration_s": round(total / fps, 3),
            "message_count": sum(counts.values()),
            "demos": len(names),
            "samples": total,
            "instruction": hdf5.instruction(path, f),
            "topics": topics,
        }


STORAGE = {
    "v3": "LeRobot v3.0 (forgevla format 2)",
    "lerobot": "LeRobot v3.0 (written by another tool)",
    "legacy": "forgevla format 1 (before LeRobot v3.0; forgevla ingest DIR --out NEW converts it)",
}


def inspect_dataset(path: Path) -> dict[str, Any]:
    """Format, episodes, samples, cameras, dimensions and tasks of a dataset folder."""
    ds = open_dataset(path)
    tasks = Counter(r["task"] for r in ds.rows if r["task"] is not None)
    sources = {r["source_sha256"] for r in ds.rows}
    lengths = [r["length"] for r in ds.rows]
    duration = sum((r["end_ns"] - r["start_ns"]) / NS for r in ds.rows)
    return {
        "path": str(path),
        "kind": "dataset",
        "storage": STORAGE[ds.layout],
        "episodes": len(ds),
        "samples": ds.num_samples,
        "sources": len(sources),
        "fps": ds.fps,
        "duration_s": round(duration, 3),
        "episode_length": {"min": min(lengths), "max": max(lengths), "mean": round(float(np.mean(lengths)), 2)}
        if lengths
        else None,
        "cameras": ds.info["cameras"],
        "action_dim": ds.info["action_dim"],
        "state_dim": ds.info["state_dim"],
        "instructions": ds.instructions,
        "tasks": dict(tasks),
        "ingest": ds.info.get("ingest"),
    }


def inspect_paths(
    paths: Sequence[Path], on_item: Callable[[int], None] | None = None, keep_going: bool = False
) -> tuple[list[dict[str, Any]], list[ForgevlaError]]:
    """Reports for every dataset and log under ``paths``, and the errors (one line each, their cause
    chained for ``--debug``) of those that failed. ``keep_going``: see :func:`inspect_log`.

    ``on_item`` is called first with the number of items, then with 1 after each one.
    """
    items: list[Path | LogFile] = []
    errors: list[ForgevlaError] = []
    for path in paths:
        found: list[Path | LogFile] = [path] if is_dataset(path) else list(discover([path]))
        if not found:
            errors.append(ForgevlaError(f"{path}: not a forgevla dataset (no {INFO}) and holds no logs"))
        items.extend(found)
    if on_item:
        on_item(-len(items))
    reports: list[dict[str, Any]] = []
    for item in items:
        try:
            reports.append(inspect_dataset(item) if isinstance(item, Path) else inspect_log(item, keep_going))
        except ForgevlaError as err:
            errors.append(err)
        if on_item:
            on_item(1)
    return reports, errors
