"""One log file -> time-aligned vision-action episodes (in memory, images still encoded)."""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from forgevla_cli.errors import LogError
from forgevla_cli.imaging import DecodeError
from forgevla_cli.logs import align
from forgevla_cli.logs.episode import Episode, ExtractOptions, ExtractResult
from forgevla_cli.logs.mapping import StreamSpec, resolve_mapping
from forgevla_cli.logs.messages import (
    IMAGE_TYPES,
    EncodedImage,
    ImagePreparer,
    header_stamp_ns,
    normalize_msgtype,
    vector_getter,
)
from forgevla_cli.logs.readers import HDF5, LogFile, open_message_log

NS = 1_000_000_000


def fmt_stamp(ns: int) -> str:
    """Nanoseconds as exact seconds (floats lose the last digits at epoch scale)."""
    return f"{int(ns) // NS}.{int(ns) % NS:09d}"


@dataclass
class _Stream:
    spec: StreamSpec
    stamps: list[int] = field(default_factory=list)
    values: list[Any] = field(default_factory=list)
    header: bool | None = None


def _stamp(stream: _Stream, msg: Any, log_ns: int, use_header: bool) -> int:
    if stream.header is None:
        stream.header = use_header and header_stamp_ns(msg) is not None
    if stream.header:
        value = header_stamp_ns(msg)
        return log_ns if value is None else value
    return log_ns


def _check_order(path: Path, stream: _Stream) -> npt.NDArray[np.int64]:
    stamps = np.asarray(stream.stamps, dtype=np.int64)
    bad = align.first_unordered(stamps)
    if bad is not None:
        kind = "duplicate" if stamps[bad] == stamps[bad - 1] else "out-of-order"
        source = "header" if stream.header else "log"
        raise LogError(
            path,
            f"{stream.spec.topic}: {kind} {source} timestamp {fmt_stamp(stamps[bad])} s "
            f"at message {bad} (previous {fmt_stamp(stamps[bad - 1])} s)",
        )
    return stamps


def _stack_vectors(path: Path, stream: _Stream, index: npt.NDArray[np.int64]) -> npt.NDArray[np.float32]:
    rows = [stream.values[i] for i in index.tolist()]
    sizes = {r.size for r in rows}
    if len(sizes) > 1:
        raise LogError(path, f"{stream.spec.label()}: vector length changes within the log ({sorted(sizes)})")
    if sizes == {0}:
        raise LogError(path, f"{stream.spec.label()}: selected field is empty")
    return np.stack(rows).astype(np.float32, copy=False)


def extract_messages(log: LogFile, options: ExtractOptions) -> ExtractResult:
    """Read a bag-like log, align every mapped stream on the reference, split, and return episodes."""
    path = log.path
    with ExitStack() as stack:
        reader = open_message_log(log, stack)
        topics = {name: normalize_msgtype(t.msgtype) for name, t in reader.topics.items()}
        if not reader.topics or sum(t.count for t in reader.topics.values()) == 0:
            raise LogError(path, "log holds no messages")
        mapping = resolve_mapping(str(path), topics, options.cameras, options.actions, options.states, options.no_state)
        streams: dict[str, list[_Stream]] = {}
        converters: dict[int, Callable[[Any], Any]] = {}
        all_streams: list[_Stream] = []
        for spec in (*mapping.cameras, *mapping.actions, *mapping.states):
            stream = _Stream(spec)
            streams.setdefault(spec.topic, []).append(stream)
            all_streams.append(stream)
            msgtype = topics[spec.topic]
            try:
                if msgtype in IMAGE_TYPES:
                    converters[id(stream)] = lambda msg: msg  # decoded later, only for frames used
                else:
                    converters[id(stream)] = vector_getter(msgtype, spec.field)
            except DecodeError as err:
                raise LogError(path, f"{spec.topic}: {err}") from err
        use_header = options.time == "header"
        try:
            for topic, log_ns, msg in reader.messages(streams):
                for stream in streams[topic]:
                    stream.stamps.append(_stamp(stream, msg, log_ns, use_header))
                    stream.values.append(converters[id(stream)](msg))
        except (LogError, DecodeError) as err:
            raise LogError(path, str(err)) from err
        except Exception as err:
            from forgevla_cli.logs.readers import describe

            raise LogError(path, f"cannot read {log.storage} log: {describe(err)}") from err

    n_cam = len(mapping.cameras)
    cam_streams, vec_streams = all_streams[:n_cam], all_streams[n_cam:]
    stamps = [_check_order(path, s) for s in all_streams]
    for stream, st in zip(all_streams, stamps, strict=True):
        if st.size == 0:
            raise LogError(path, f"{stream.spec.topic}: no messages")

    max_age = round(options.max_age * NS)
    gap = round(options.split_gap * NS) if options.split_gap else None
    ref_stream = stamps[0]
    preparers = [ImagePreparer(topics[s.spec.topic], options.image_size, options.rotate_180) for s in cam_streams]
    image_cache: list[dict[int, EncodedImage]] = [{} for _ in cam_streams]
    dropped: Counter[str] = Counter()
    episodes: list[Episode] = []
    for seg_no, (lo, hi) in enumerate(align.split_on_gaps(ref_stream, gap)):
        if options.rate:
            first = max(ref_stream[lo], *(int(s[0]) for s in stamps))
            reference = align.rate_grid(first, int(ref_stream[hi - 1]), options.rate)
        else:
            reference = ref_stream[lo:hi]
        indices = [align.latest_at_or_before(st, reference, max_age) for st in stamps]
        keep = np.ones(reference.size, dtype=bool)
        for stream, idx in zip(all_streams, indices, strict=True):
            missing, stale = idx == align.MISSING, idx == align.STALE
            for bad, why in ((missing & keep, "no message yet"), (stale & keep, f"older than {options.max_age:g} s")):
                if bad.any():
                    dropped[f"{stream.spec.label()}: {why}"] += int(bad.sum())
            keep &= idx >= 0
        if not keep.any():
            continue
        kept = [idx[keep] for idx in indices]
        images: dict[str, list[bytes]] = {}
        codecs: dict[str, str] = {}
        shapes: dict[str, tuple[int, int]] = {}
        for c, stream in enumerate(cam_streams):
            frames: list[bytes] = []
            shape: tuple[int, int] | None = None
            for i in kept[c].tolist():
                enc = image_cache[c].get(i)
                if enc is None:
                    try:
                        enc = preparers[c](stream.values[i])
                    except DecodeError as err:
                        raise LogError(
                            path, f"{stream.spec.topic}: message {i} at {fmt_stamp(stream.stamps[i])} s: {err}"
                        ) from err
                    image_cache[c][i] = enc
                if shape is None:
                    shape = (enc.height, enc.width)
                    codecs[stream.spec.name] = enc.codec
                elif shape != (enc.height, enc.width):
                    raise LogError(
                        path,
                        f"{stream.spec.topic}: frame size changes from {shape[1]}x{shape[0]} "
                        f"to {enc.width}x{enc.height}; use --image-size",
                    )
                elif enc.codec != codecs[stream.spec.name]:
                    raise LogError(path, f"{stream.spec.topic}: image codec changes within the log")
                frames.append(enc.data)
            images[stream.spec.name] = frames
            assert shape is not None
            shapes[stream.spec.name] = shape
        n_act = len(mapping.actions)
        vecs = [_stack_vectors(path, s, k) for s, k in zip(vec_streams, kept[n_cam:], strict=True)]
        actions = np.concatenate(vecs[:n_act], axis=1)
        states = np.concatenate(vecs[n_act:], axis=1) if len(vecs) > n_act else None
        episodes.append(
            Episode(images, codecs, shapes, actions, states, reference[keep].astype(np.int64), segment=str(seg_no))
        )
    return ExtractResult(log, episodes, mapping, dropped)


def extract(log: LogFile, options: ExtractOptions) -> ExtractResult:
    """Episodes of one log of any supported kind."""
    if log.storage == HDF5:
        from forgevla_cli.logs.hdf5 import extract_hdf5

        return extract_hdf5(log, options)
    return extract_messages(log, options)
