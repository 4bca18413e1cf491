"""Image bytes as stored in datasets (JPEG or PNG) <-> RGB arrays. Shared by logs/ and dataset/."""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt


class DecodeError(ValueError):
    """Content that cannot be turned into an image or a vector."""


def decode_image(data: bytes) -> npt.NDArray[np.uint8]:
    """Stored image bytes -> H x W x 3 RGB uint8."""
    bgr = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise DecodeError("stored image does not decode")
    return np.asarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), dtype=np.uint8)
