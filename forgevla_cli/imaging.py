"""Image bytes as stored in datasets and logs (JPEG or PNG) <-> RGB arrays: the one JPEG round trip that
recording, ingest and rollouts share.

Decoding is strict where a frame is used: truncated data is refused from its markers, and the warnings
libjpeg and libpng print on file descriptor 2 for corrupt data (OpenCV gives no other way to see them,
and returns an image anyway) are captured by :func:`decoder_messages` and turned into a
:class:`DecodeError`, so they never reach the user's terminal as stray lines.
"""

from __future__ import annotations

import os
import re
import sys
import tempfile
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import TypeVar

import cv2
import numpy as np
import numpy.typing as npt

CAMERA_JPEG_QUALITY = 90
"""What the simulated camera writes into logs; a rollout encodes its live frames the same way, so the
policy sees at run time the compression it was trained on."""
STORE_JPEG_QUALITY = 95
"""What ingest uses when it has to re-encode a JPEG frame (after a resize or a rotation)."""


class DecodeError(ValueError):
    """Content that cannot be turned into an image or a vector."""


JPEG_SOI = b"\xff\xd8"
JPEG_EOI = b"\xff\xd9"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PNG_END = b"IEND\xaeB`\x82"
DECODER_LINE = re.compile(
    r"(Corrupt JPEG data|Premature end of JPEG|Invalid JPEG|Invalid SOS|Inconsistent progression|Bogus |"
    r"Unsupported (JPEG|marker)|Warning: |JPEG datastream|Not a JPEG|libpng (warning|error)|\[ *WARN:)"
)
"""How libjpeg's, libpng's and OpenCV's own messages begin (any other captured text is passed on)."""
_CAPTURE = threading.RLock()
T = TypeVar("T")


def encoded_problem(data: bytes) -> str | None:
    """Why ``data`` is not a whole JPEG or PNG, from its first and last bytes (no decoding, so it costs
    nothing): libjpeg decodes a truncated file with a warning, and the frame is grey below the cut."""
    if data[:2] == JPEG_SOI:
        if data[-2:] == JPEG_EOI or data.rstrip(b"\0")[-2:] == JPEG_EOI:
            return None
        return "truncated JPEG (no end-of-image marker)"
    if data[:8] == PNG_SIGNATURE:
        return None if data[-8:] == PNG_END else "truncated PNG (no IEND chunk)"
    return "stored image is neither JPEG nor PNG"


@contextmanager
def decoder_messages() -> Iterator[list[str]]:
    """Send file descriptor 2 to a temp file for the block; the list is filled, on exit, with the lines the
    image decoders printed (anything else written there meanwhile goes on to the real stderr).

    Process-wide: hold it around decodes on any thread, one capture at a time (nesting in one thread is
    fine)."""
    found: list[str] = []
    with _CAPTURE, tempfile.TemporaryFile() as tmp:
        sys.stderr.flush()
        saved = os.dup(2)
        os.dup2(tmp.fileno(), 2)
        try:
            yield found
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            lines = tmp.read().decode("utf-8", "replace").splitlines(keepends=True)
            found.extend(ln.strip() for ln in lines if DECODER_LINE.match(ln))
            other = "".join(ln for ln in lines if not DECODER_LINE.match(ln))
            if other:
                os.write(2, other.encode())


def strictly(decode: Callable[..., T], *args: object) -> T:
    """``decode(*args)`` with the decoders' warnings captured: any warning is a :class:`DecodeError`."""
    with decoder_messages() as messages:
        out = decode(*args)
    if messages:
        raise DecodeError(messages[0])
    return out


def decode_image(data: bytes) -> npt.NDArray[np.uint8]:
    """Stored image bytes -> H x W x 3 RGB uint8 (truncated data refused)."""
    problem = encoded_problem(data)
    if problem:
        raise DecodeError(problem)
    bgr = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise DecodeError("stored image does not decode")
    return np.asarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), dtype=np.uint8)


def encode_jpeg_bgr(bgr: npt.NDArray[np.uint8], quality: int) -> bytes:
    """An H x W x 3 BGR array (OpenCV's order) as JPEG bytes."""
    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(bgr), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise DecodeError("cannot encode image as jpeg")
    return bytes(buf.tobytes())


def encode_jpeg(rgb: npt.NDArray[np.uint8], quality: int = CAMERA_JPEG_QUALITY) -> bytes:
    """An H x W x 3 RGB frame as JPEG bytes (the camera's quality unless told)."""
    return encode_jpeg_bgr(rgb[..., ::-1], quality)
