"""Image bytes as stored in datasets and logs (JPEG or PNG) <-> RGB arrays: the one JPEG round trip that
recording, ingest and rollouts share."""

from __future__ import annotations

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


def decode_image(data: bytes) -> npt.NDArray[np.uint8]:
    """Stored image bytes -> H x W x 3 RGB uint8."""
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
