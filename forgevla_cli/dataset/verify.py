"""An episode's data checked before anything is written from it or trained on it: timestamps that never go
back, finite states and actions, and stored frames that are what the metadata declares (codec, size,
channels), read from each frame's header without decoding it.

Each check returns the first problem as a short phrase (the caller names the file and the episode), or
None; nothing here raises.
"""

from __future__ import annotations

import hashlib
import struct
from collections.abc import Iterable

import numpy as np
import numpy.typing as npt

JPEG = "jpeg"
PNG = "png"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PNG_CHANNELS = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}
"""Channels of a PNG colour type as an image library returns them (a palette image is one index channel)."""
JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
"""Start-of-frame markers (baseline, progressive, lossless, ...); C4, C8 and CC are other segments."""
JPEG_NO_LENGTH = frozenset([0x01, *range(0xD0, 0xD8)])
MAX_JPEG_SEGMENTS = 256
"""A start-of-frame this deep into a JPEG's header is not looked for (a forged file may chain segments)."""


def image_header(data: bytes) -> tuple[str, int, int, int] | None:
    """``(codec, height, width, channels)`` of stored image bytes, from a PNG's IHDR chunk or a JPEG's
    start-of-frame segment (the bytes are sniffed, whatever the metadata says); None for anything else."""
    if data[:8] == PNG_SIGNATURE:
        if len(data) < 26 or data[12:16] != b"IHDR":
            return None
        width, height = struct.unpack(">II", data[16:24])
        channels = PNG_CHANNELS.get(data[25])
        return None if channels is None else (PNG, height, width, channels)
    if data[:2] != b"\xff\xd8":
        return None
    pos = 2
    for _ in range(MAX_JPEG_SEGMENTS):
        while pos < len(data) and data[pos] == 0xFF and pos + 1 < len(data) and data[pos + 1] == 0xFF:
            pos += 1  # fill bytes before a marker
        if pos + 4 > len(data) or data[pos] != 0xFF:
            return None
        marker = data[pos + 1]
        if marker in JPEG_NO_LENGTH:
            pos += 2
            continue
        if marker in (0xD9, 0xDA):  # end of image, start of scan: no frame header before it
            return None
        (length,) = struct.unpack(">H", data[pos + 2 : pos + 4])
        if marker in JPEG_SOF:
            if length < 8 or pos + 10 > len(data):
                return None
            height, width = struct.unpack(">HH", data[pos + 5 : pos + 9])
            return JPEG, height, width, data[pos + 9]
        pos += 2 + length
    return None


def frames_problem(
    camera: str, frames: Iterable[bytes], codec: str | None, height: int, width: int, channels: int | None = 3
) -> str | None:
    """Whether every frame of ``camera`` is a ``codec`` image (any of JPEG and PNG, all alike, when None) of
    ``height`` x ``width`` (and ``channels``, unless None)."""
    seen = codec
    for k, frame in enumerate(frames):
        head = image_header(frame)
        if head is None:
            return f"camera {camera!r} frame {k} is neither a JPEG nor a PNG image"
        kind, h, w, c = head
        if seen is None:
            seen = kind
        if kind != seen:
            said = "declares" if codec is not None else "has earlier frames in"
            return f"camera {camera!r} frame {k} is {kind.upper()}, the metadata {said} {seen.upper()}"
        if (h, w) != (height, width):
            return f"camera {camera!r} frame {k} is {w}x{h}, the metadata declares {width}x{height} (width x height)"
        if channels is not None and c != channels:
            return f"camera {camera!r} frame {k} has {c} channel(s), the metadata declares {channels}"
    return None


def timestamps_problem(stamps_ns: npt.NDArray[np.int64]) -> str | None:
    """Whether the frames' times never go back (equal times are allowed: two frames of one instant)."""
    back = np.flatnonzero(np.diff(stamps_ns) < 0)
    if back.size:
        k = int(back[0]) + 1
        return (
            f"timestamps decrease at frame {k} ({stamps_ns[k] / 1e9:.6f} s after {stamps_ns[k - 1] / 1e9:.6f} s); "
            "an episode's frames must be in time order"
        )
    return None


def finite_problem(name: str, values: npt.NDArray[np.floating]) -> str | None:
    """Whether every value of a T x D vector column is finite (NaN or infinity never reaches a file or a
    model)."""
    bad = np.argwhere(~np.isfinite(values))
    if bad.size:
        k, d = (int(x) for x in bad[0])
        return f"{name} is {values[k, d]} at frame {k} (component {d}); every value must be finite"
    return None


def episode_sha256(
    index: int,
    timestamps: npt.NDArray[np.int64],
    actions: npt.NDArray[np.float32],
    states: npt.NDArray[np.float32] | None,
    images: dict[str, list[bytes]],
) -> str:
    """An episode's identity from its content and its place in its dataset (index, times, actions, states,
    every camera's frames): another writer's episode is known again by it whatever else of its dataset's
    metadata changed, and a dataset grown by new episodes adds only those."""
    h = hashlib.sha256(b"forgevla-episode-content-1\0")
    h.update(struct.pack("<qq", index, timestamps.size))
    for part in (timestamps.astype("<i8"), actions.astype("<f4")) + (() if states is None else (states.astype("<f4"),)):
        h.update(struct.pack("<q", part.size))
        h.update(np.ascontiguousarray(part).tobytes())
    for cam in sorted(images):
        h.update(cam.encode() + b"\0")
        for frame in images[cam]:
            h.update(struct.pack("<q", len(frame)))
            h.update(frame)
    return h.hexdigest()
