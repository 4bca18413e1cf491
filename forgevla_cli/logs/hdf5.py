"""robomimic / LIBERO demo files: ``data/demo_N/{obs/<key>, actions, states, ...}``, one episode per demo."""

from __future__ import annotations

import json
import re
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from forgevla_cli.dataset.episode import Episode
from forgevla_cli.errors import LogError
from forgevla_cli.logs.episode import ExtractOptions, ExtractResult
from forgevla_cli.logs.mapping import StreamMapping, StreamSpec, resolve_mapping
from forgevla_cli.logs.messages import IMAGE, encode_array
from forgevla_cli.logs.readers import LogFile

NS = 1_000_000_000
VECTOR = "std_msgs/msg/Float32MultiArray"
_DEMO = re.compile(r"^demo_(\d+)$")


@contextmanager
def _open(path: Path) -> Iterator[Any]:
    """The open file; what h5py raises on a damaged file, at open or later in the block (a forged
    address or length shows only when a group is read), becomes one :class:`LogError`."""
    import h5py

    if path.stat().st_size == 0:
        raise LogError(path, "empty file")
    try:
        with h5py.File(path, "r") as f:
            yield f
    except (OSError, RuntimeError, KeyError, ValueError) as err:
        raise LogError(path, f"cannot read HDF5 file: {' '.join(str(err).split())[:300]}") from err


def demo_names(path: Path, f: Any) -> list[str]:
    """``data/demo_N`` groups in numeric order."""
    data = f.get("data")
    if data is None or not hasattr(data, "keys"):
        raise LogError(path, "not a robomimic/LIBERO demo file: no 'data' group")
    names = sorted((k for k in data if _DEMO.match(k)), key=lambda k: int(k.split("_")[1]))
    if not names:
        raise LogError(path, "no data/demo_N groups")
    return names


def demo_keys(demo: Any) -> dict[str, str]:
    """Stream names of one demo -> pseudo message type (image or vector), as the mapping expects."""
    out: dict[str, str] = {}
    obs = demo.get("obs")
    if obs is not None:
        for key, ds in obs.items():
            if not hasattr(ds, "shape"):
                continue
            is_image = ds.ndim == 4 and ds.dtype == np.uint8 and ds.shape[-1] in (1, 3)
            out[f"obs/{key}"] = IMAGE if is_image else VECTOR
    for key in ("actions", "states", "robot_states"):
        if key in demo and hasattr(demo[key], "shape"):
            out[key] = VECTOR
    return out


def instruction(path: Path, f: Any) -> str | None:
    """The task instruction: LIBERO's ``problem_info``, else a ``<task>_demo.hdf5`` file name."""
    info = f["data"].attrs.get("problem_info")
    if info is not None:
        try:
            text = json.loads(info).get("language_instruction")
            if isinstance(text, str) and text.strip():
                return " ".join(text.split())
        except (ValueError, AttributeError):
            pass
    if path.stem.endswith("_demo"):
        return path.stem[: -len("_demo")].replace("_", " ").strip() or None
    return None


def _key(text: str) -> str:
    topic, _, rest = text.partition(":")
    topic = topic.strip("/")
    if not topic.startswith("obs/") and topic not in ("actions", "states", "robot_states"):
        topic = f"obs/{topic}"
    return f"{topic}:{rest}" if rest else topic


def extract_hdf5(log: LogFile, options: ExtractOptions) -> ExtractResult:
    """All demos of one HDF5 file as episodes at ``options.hdf5_fps`` (the file's ``fps`` attribute wins)."""
    path: Path = log.path
    with _open(path) as f:
        names = demo_names(path, f)
        data = f["data"]
        fps = float(data.attrs.get("fps", options.hdf5_fps))
        task = instruction(path, f)
        episodes = []
        mapping: StreamMapping | None = None
        for name in names:
            demo = data[name]
            keys = demo_keys(demo)
            m = resolve_mapping(
                f"{path}#{name}",
                keys,
                [_key(c) for c in options.cameras],
                [_key(a) for a in options.actions],
                [_key(s) for s in options.states],
                options.no_state,
            )
            mapping = mapping or m
            if m != mapping:
                raise LogError(path, f"{name}: streams differ from the first demo's")
            try:
                arrays = {s.topic: np.asarray(demo[s.topic]) for s in (*m.cameras, *m.actions, *m.states)}
            except (OSError, KeyError) as err:
                raise LogError(path, f"{name}: cannot read: {' '.join(str(err).split())}") from err
            lengths = {k: a.shape[0] for k, a in arrays.items()}
            if len(set(lengths.values())) != 1:
                raise LogError(path, f"{name}: streams have different lengths {lengths}")
            length = next(iter(lengths.values()))
            if length == 0:
                continue
            images, codecs, shapes = {}, {}, {}
            for cam in m.cameras:
                frames = []
                for frame in arrays[cam.topic]:
                    bgr = np.ascontiguousarray(frame[..., ::-1]) if frame.shape[-1] == 3 else frame
                    enc = encode_array(bgr, options.image_size, options.rotate_180)
                    frames.append(enc.data)
                images[cam.name] = frames
                codecs[cam.name] = "png"
                shapes[cam.name] = (enc.height, enc.width)

            def vectors(specs: tuple[StreamSpec, ...], arrays: dict[str, Any] = arrays, length: int = length) -> Any:
                cols = []
                for s in specs:
                    with np.errstate(over="ignore"):  # a value past float32 becomes inf, refused by name later
                        a = arrays[s.topic].reshape(length, -1).astype(np.float32)
                    if s.field:
                        lo, _, hi = s.field.strip("[]").partition(":")
                        a = a[:, int(lo) if lo else None : int(hi) if hi else None]
                    cols.append(a)
                return np.concatenate(cols, axis=1) if cols else None

            stamps = (np.arange(length, dtype=np.float64) * (NS / fps)).round().astype(np.int64)
            episodes.append(
                Episode(images, codecs, shapes, vectors(m.actions), vectors(m.states), stamps, segment=name, task=task)
            )
    assert mapping is not None
    return ExtractResult(log, episodes, mapping, Counter())
