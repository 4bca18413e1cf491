"""One log file -> time-aligned vision-action episodes (in memory, images still encoded)."""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from forgevla_cli.dataset.episode import Episode
from forgevla_cli.errors import LogError
from forgevla_cli.imaging import DecodeError, decoder_messages
from forgevla_cli.logs import align
from forgevla_cli.logs.episode import ExtractOptions, ExtractResult
from forgevla_cli.logs.mapping import StreamSpec, resolve_mapping
from forgevla_cli.logs.messages import (
    IMAGE_TYPES,
    EncodedImage,
    ImagePreparer,
    normalize_msgtype,
    vector_getter,
)
from forgevla_cli.logs.readers import HDF5, LogFile, checked_counts, open_message_log

NS = 1_000_000_000


def fmt_stamp(ns: int) -> str:
    """Nanoseconds as exact seconds (floats lose the last digits at epoch scale)."""
    return f"{int(ns) // NS}.{int(ns) % NS:09d}"


@dataclass
class _Stream:
    spec: StreamSpec
    stamps: list[int] = field(default_factory=list)
    header: bool = False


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


def _stack_vectors(path: Path, stream: _Stream, rows: list[npt.NDArray[np.float32]]) -> npt.NDArray[np.float32]:
    sizes = {r.size for r in rows}
    if len(sizes) > 1:
        raise LogError(path, f"{stream.spec.label()}: vector length changes within the log ({sorted(sizes)})")
    if sizes == {0}:
        raise LogError(path, f"{stream.spec.label()}: selected field is empty")
    return np.stack(rows).astype(np.float32, copy=False)


def extract_messages(log: LogFile, options: ExtractOptions, keep_going: bool = False) -> ExtractResult:
    """Read a bag-like log, align every mapped stream on the reference, split, and return episodes.

    Each mapped topic's messages are counted as they are read and compared with what the log declares:
    a difference is an error, or a warning with ``keep_going``. A mapped topic whose type cannot be
    decoded is an error; an unmapped one is named in the warnings.
    """
    path = log.path
    warnings: list[str] = []
    with ExitStack() as stack:
        reader = open_message_log(log, stack)
        topics = {name: normalize_msgtype(t.msgtype) for name, t in reader.topics.items()}
        if not reader.topics or sum(t.count for t in reader.topics.values()) == 0:
            raise LogError(path, "log holds no messages")
        mapping = resolve_mapping(str(path), topics, options.cameras, options.actions, options.states, options.no_state)
        mapped = {s.topic for s in (*mapping.cameras, *mapping.actions, *mapping.states)}
        for name, info in sorted(reader.topics.items()):
            if info.problem and name in mapped:
                raise LogError(path, f"{name}: cannot decode: {info.problem}")
            if info.problem:
                warnings.append(f"{path}: {name}: skipped (not mapped), cannot decode: {info.problem}")
        streams: dict[str, list[_Stream]] = {}
        all_streams: list[_Stream] = []
        getters: list[Callable[[Any], Any] | None] = []
        for spec in (*mapping.cameras, *mapping.actions, *mapping.states):
            stream = _Stream(spec)
            streams.setdefault(spec.topic, []).append(stream)
            all_streams.append(stream)
            msgtype = topics[spec.topic]
            try:
                getters.append(None if msgtype in IMAGE_TYPES else vector_getter(msgtype, spec.field))
            except DecodeError as err:
                raise LogError(path, f"{spec.topic}: {err}") from err
        # Pass 1: raw bytes and stamps only (header stamps read without a full deserialisation).
        raws: dict[str, list[bytes]] = {topic: [] for topic in streams}
        stamps_by_topic: dict[str, list[int]] = {topic: [] for topic in streams}
        try:
            decoders = {t: reader.header_decoder(t) if options.time == "header" else None for t in streams}
            header_topics: set[str] = set()
            for topic, log_ns, raw in reader.raw_messages(streams):
                stamp = log_ns
                decoder = decoders[topic]
                if decoder is not None:
                    value = decoder(raw)
                    if not raws[topic]:  # a zero stamp on the first message: the driver sets none
                        if value:
                            header_topics.add(topic)
                        else:
                            decoders[topic] = None
                    if topic in header_topics:
                        stamp = value
                raws[topic].append(raw)
                stamps_by_topic[topic].append(stamp)
            read = {t: len(r) for t, r in raws.items()}
            warnings += checked_counts(
                path, reader.topics, read, raws, keep_going, "ingests what was read, with a warning"
            )
            for topic, group in streams.items():
                for stream in group:
                    stream.stamps = stamps_by_topic[topic]
                    stream.header = topic in header_topics
            deserialize = reader.deserialize
            # Pass 2 (below) deserialises only the messages that samples use.
            n_cam = len(mapping.cameras)
            cam_streams, vec_streams = all_streams[:n_cam], all_streams[n_cam:]
            stamps = [_check_order(path, st) for st in all_streams]
            for stream, st in zip(all_streams, stamps, strict=True):
                if st.size == 0:
                    raise LogError(path, f"{stream.spec.topic}: no messages")
            episodes, dropped = _episodes(
                path,
                options,
                topics,
                all_streams,
                cam_streams,
                vec_streams,
                stamps,
                getters,
                raws,
                deserialize,
                len(mapping.actions),
            )
        except (LogError, DecodeError) as err:
            raise LogError(path, str(err).removeprefix(f"{path}: ")) from err
        except Exception as err:
            from forgevla_cli.logs.readers import describe

            raise LogError(path, f"cannot read {log.storage} log: {describe(err)}") from err
    return ExtractResult(log, episodes, mapping, dropped, warnings=warnings)


def _camera_frames(
    path: Path,
    stream: _Stream,
    indices: list[int],
    preparer: ImagePreparer,
    cache: dict[int, EncodedImage],
    message: Callable[[int], Any],
) -> tuple[list[bytes], tuple[int, int], str]:
    """One camera's encoded frames at the aligned message indices (each message prepared once), their
    size and codec, which must not change within a log."""
    with decoder_messages() as warned:  # libjpeg warns on stderr and decodes a damaged frame anyway
        frames, shape, codec = _prepared_frames(path, stream, indices, preparer, cache, message)
    if warned:
        raise LogError(path, f"{stream.spec.topic}: a frame does not decode cleanly: {warned[0]}")
    return frames, shape, codec


def _prepared_frames(
    path: Path,
    stream: _Stream,
    indices: list[int],
    preparer: ImagePreparer,
    cache: dict[int, EncodedImage],
    message: Callable[[int], Any],
) -> tuple[list[bytes], tuple[int, int], str]:
    frames: list[bytes] = []
    shape: tuple[int, int] | None = None
    codec = ""
    for i in indices:
        enc = cache.get(i)
        if enc is None:
            try:
                enc = preparer(message(i))
            except DecodeError as err:
                raise LogError(
                    path, f"{stream.spec.topic}: message {i} at {fmt_stamp(stream.stamps[i])} s: {err}"
                ) from err
            cache[i] = enc
        if shape is None:
            shape, codec = (enc.height, enc.width), enc.codec
        elif shape != (enc.height, enc.width):
            raise LogError(
                path,
                f"{stream.spec.topic}: frame size changes from {shape[1]}x{shape[0]} "
                f"to {enc.width}x{enc.height}; use --image-size",
            )
        elif enc.codec != codec:
            raise LogError(path, f"{stream.spec.topic}: image codec changes within the log")
        frames.append(enc.data)
    assert shape is not None
    return frames, shape, codec


def _episodes(
    path: Path,
    options: ExtractOptions,
    topics: dict[str, str],
    all_streams: list[_Stream],
    cam_streams: list[_Stream],
    vec_streams: list[_Stream],
    stamps: list[npt.NDArray[np.int64]],
    getters: list[Callable[[Any], Any] | None],
    raws: dict[str, list[bytes]],
    deserialize: Callable[[str, bytes], Any],
    n_act: int,
) -> tuple[list[Episode], Counter[str]]:
    """Align, split and materialise episodes, deserialising each used message once."""
    messages: dict[tuple[str, int], Any] = {}

    def message(topic: str, i: int) -> Any:
        key = (topic, i)
        msg = messages.get(key)
        if msg is None:
            msg = messages[key] = deserialize(topic, raws[topic][i])
        return msg

    n_cam = len(cam_streams)

    max_age = round(options.max_age * NS)
    gap = round(options.split_gap * NS) if options.split_gap else None
    ref_stream = stamps[0]
    preparers = [ImagePreparer(topics[s.spec.topic], options.image_size, options.rotate_180) for s in cam_streams]
    image_cache: list[dict[int, EncodedImage]] = [{} for _ in cam_streams]
    dropped: Counter[str] = Counter()
    episodes: list[Episode] = []
    for seg_no, (lo, hi) in enumerate(align.split_on_gaps(ref_stream, gap)):
        if options.rate:
            # the grid spans the segment's frames, plus what the last frame may still serve (max-age)
            first = max(int(ref_stream[lo]), *(int(s[0]) for s in stamps))
            last = min(int(ref_stream[hi - 1]) + max_age, max(int(s[-1]) for s in stamps))
            reference = align.rate_grid(first, last, options.rate)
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
            frames, shape, codec = _camera_frames(
                path,
                stream,
                kept[c].tolist(),
                preparers[c],
                image_cache[c],
                partial(message, stream.spec.topic),
            )
            images[stream.spec.name], shapes[stream.spec.name], codecs[stream.spec.name] = frames, shape, codec
        vecs = [
            _stack_vectors(path, st, [getter(message(st.spec.topic, i)) for i in k.tolist()])  # type: ignore[misc]
            for st, getter, k in zip(vec_streams, getters[n_cam:], kept[n_cam:], strict=True)
        ]
        actions = np.concatenate(vecs[:n_act], axis=1)
        states = np.concatenate(vecs[n_act:], axis=1) if len(vecs) > n_act else None
        episodes.append(
            Episode(images, codecs, shapes, actions, states, reference[keep].astype(np.int64), segment=str(seg_no))
        )
    return episodes, dropped


def extract(log: LogFile, options: ExtractOptions, keep_going: bool = False) -> ExtractResult:
    """Episodes of one log of any supported kind (``keep_going``: see :func:`extract_messages`)."""
    if log.storage == HDF5:
        from forgevla_cli.logs.hdf5 import extract_hdf5

        return extract_hdf5(log, options)
    return extract_messages(log, options, keep_going)
