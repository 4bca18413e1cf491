"""Decoding of the supported ROS message types into images and float vectors, with field selection."""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from forgevla_cli.imaging import STORE_JPEG_QUALITY, DecodeError, encode_jpeg_bgr, encoded_problem
from forgevla_cli.logs.readers import normalize_msgtype

__all__ = ["normalize_msgtype"]

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
IMAGE_TYPES = frozenset({IMAGE, COMPRESSED_IMAGE})

DEFAULT_FIELDS: dict[str, str] = {
    "sensor_msgs/msg/JointState": "position",
    "geometry_msgs/msg/Twist": "linear,angular",
    "geometry_msgs/msg/TwistStamped": "twist.linear,twist.angular",
    "geometry_msgs/msg/Pose": "position,orientation",
    "geometry_msgs/msg/PoseStamped": "pose.position,pose.orientation",
    "std_msgs/msg/Float32MultiArray": "data",
    "std_msgs/msg/Float64MultiArray": "data",
    "std_msgs/msg/Float32": "data",
    "std_msgs/msg/Float64": "data",
}
VECTOR_TYPES = frozenset(DEFAULT_FIELDS)

RAW_CHANNELS = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1}
JPEG_MAGIC = b"\xff\xd8"
PNG_MAGIC = b"\x89PNG"
PNG_LEVEL = 1

FloatArray = npt.NDArray[np.float32]
_FIELD_RE = re.compile(r"^(?P<path>[A-Za-z_][\w.]*)(?:\[(?P<lo>-?\d*):(?P<hi>-?\d*)\])?$")


def header_stamp_ns(msg: Any) -> int | None:
    """The header stamp in nanoseconds, or None when the message has no header or a zero stamp."""
    header = getattr(msg, "header", None)
    if header is None:
        return None
    stamp = header.stamp
    value = int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
    return value or None


# ---------------------------------------------------------------- images


@dataclass(frozen=True)
class EncodedImage:
    """An image as stored in a dataset: encoded bytes (JPEG or PNG) that decode to RGB."""

    data: bytes
    codec: str
    height: int
    width: int


def _codec_of(data: bytes) -> str | None:
    if data[:2] == JPEG_MAGIC:
        return "jpeg"
    if data[:4] == PNG_MAGIC:
        return "png"
    return None


_JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
_JPEG_STANDALONE = frozenset({0x01, *range(0xD0, 0xD9)})


def stored_as_rgb(data: bytes, codec: str) -> bool:
    """Whether an encoded frame's header declares 3 colour channels of 8 bits, so that any reader
    (LeRobot's included) decodes its bytes as kept to ``[h, w, 3]``; grey, alpha, palette and 16-bit
    PNGs and grey or CMYK JPEGs do not, and are converted to RGB."""
    if codec == "png":  # IHDR right after the signature: bit depth at 24, colour type at 25 (2 = RGB)
        return len(data) > 25 and data[12:16] == b"IHDR" and data[24] == 8 and data[25] == 2
    i = 2
    while i + 4 <= len(data):
        if data[i] != 0xFF:
            return False
        marker = data[i + 1]
        if marker == 0xFF:
            i += 1
        elif marker in _JPEG_STANDALONE:
            i += 2
        elif marker in _JPEG_SOF:  # length(2) precision(1) height(2) width(2) components(1)
            return i + 9 < len(data) and data[i + 4] == 8 and data[i + 9] == 3
        else:
            i += 2 + int.from_bytes(data[i + 2 : i + 4], "big")
    return False


def _encode(bgr: npt.NDArray[np.uint8], codec: str) -> bytes:
    if codec == "jpeg":
        return encode_jpeg_bgr(bgr, STORE_JPEG_QUALITY)
    ok, buf = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, PNG_LEVEL])
    if not ok:
        raise DecodeError(f"cannot encode image as {codec}")
    return buf.tobytes()


def raw_image_to_bgr(
    encoding: str, height: int, width: int, step: int, data: npt.NDArray[np.uint8]
) -> npt.NDArray[np.uint8]:
    """A ``sensor_msgs/Image`` buffer as an H x W x 3 BGR array (what OpenCV encodes)."""
    channels = RAW_CHANNELS.get(encoding)
    if channels is None:
        raise DecodeError(f"unsupported image encoding {encoding!r} (supported: {', '.join(RAW_CHANNELS)})")
    row = width * channels
    if step < row or data.size < step * height:
        raise DecodeError(f"image buffer of {data.size} bytes is too small for {width}x{height} {encoding}")
    pixels = np.asarray(data[: step * height], dtype=np.uint8).reshape(height, step)[:, :row]
    pixels = pixels.reshape(height, width, channels)
    if encoding == "rgb8":
        return np.asarray(cv2.cvtColor(pixels, cv2.COLOR_RGB2BGR), dtype=np.uint8)
    if encoding == "rgba8":
        return np.asarray(cv2.cvtColor(pixels, cv2.COLOR_RGBA2BGR), dtype=np.uint8)
    if encoding == "bgra8":
        return np.asarray(cv2.cvtColor(pixels, cv2.COLOR_BGRA2BGR), dtype=np.uint8)
    if encoding == "mono8":
        return np.asarray(cv2.cvtColor(pixels, cv2.COLOR_GRAY2BGR), dtype=np.uint8)
    return np.ascontiguousarray(pixels)


def _resize(bgr: npt.NDArray[np.uint8], size: tuple[int, int] | None, rotate_180: bool) -> npt.NDArray[np.uint8]:
    if rotate_180:
        bgr = np.ascontiguousarray(bgr[::-1, ::-1])
    if size is not None and (bgr.shape[1], bgr.shape[0]) != size:
        interp = cv2.INTER_AREA if size[0] < bgr.shape[1] else cv2.INTER_LINEAR
        bgr = np.asarray(cv2.resize(bgr, size, interpolation=interp), dtype=np.uint8)
    return bgr


def encode_array(
    bgr: npt.NDArray[np.uint8], size: tuple[int, int] | None = None, rotate_180: bool = False
) -> EncodedImage:
    """Store a raw BGR frame losslessly as PNG (after the optional resize)."""
    bgr = _resize(bgr, size, rotate_180)
    return EncodedImage(_encode(bgr, "png"), "png", bgr.shape[0], bgr.shape[1])


class ImagePreparer:
    """Turns one camera's messages into :class:`EncodedImage`, checking that every frame decodes.

    Compressed JPEG/PNG frames keep their bytes when no resize or rotation is asked (no generation
    loss) and their header declares 8-bit RGB; other frames (grey, alpha, palette, 16-bit, CMYK) are
    converted to RGB and re-encoded in their codec, so that every stored frame decodes to
    ``[h, w, 3]`` as the dataset declares. All are decoded, the first in full and the rest at 1/8
    scale (which runs libjpeg's whole entropy decoder at a fraction of the cost), so that a frame that
    will not decode is an error at ingest and not at training time. Raw frames are stored as PNG.
    """

    def __init__(self, msgtype: str, size: tuple[int, int] | None, rotate_180: bool) -> None:
        self.msgtype = msgtype
        self.size = size
        self.rotate_180 = rotate_180
        self._full: tuple[int, int] | None = None
        self._reduced: tuple[int, int] | None = None

    def __call__(self, msg: Any) -> EncodedImage:
        if self.msgtype == IMAGE:
            bgr = raw_image_to_bgr(str(msg.encoding), int(msg.height), int(msg.width), int(msg.step), msg.data)
            return encode_array(bgr, self.size, self.rotate_180)
        data = msg.data.tobytes() if hasattr(msg.data, "tobytes") else bytes(msg.data)
        codec = _codec_of(data)
        if codec is None:
            raise DecodeError(f"image data is neither JPEG nor PNG (format {msg.format!r})")
        problem = encoded_problem(data)  # a truncated frame: refused from its markers, before decoding
        if problem:
            raise DecodeError(problem)
        buf = np.frombuffer(data, dtype=np.uint8)
        passthrough = self.size is None and not self.rotate_180 and stored_as_rgb(data, codec)
        if passthrough and codec == "jpeg" and self._full is not None:
            small = cv2.imdecode(buf, cv2.IMREAD_REDUCED_GRAYSCALE_8)
            if small is None:
                raise DecodeError("jpeg image does not decode")
            if small.shape[:2] == self._reduced:
                return EncodedImage(data, codec, *self._full)
        decoded = cv2.imdecode(buf, cv2.IMREAD_COLOR)
        if decoded is None:
            raise DecodeError(f"{codec} image does not decode")
        bgr = np.asarray(decoded, dtype=np.uint8)
        if passthrough:
            height, width = int(bgr.shape[0]), int(bgr.shape[1])
            if self._full is None:
                self._full = (height, width)
                self._reduced = ((height + 7) // 8, (width + 7) // 8)
            return EncodedImage(data, codec, height, width)
        if self.size is None and not self.rotate_180:  # not RGB as stored: converted, size kept
            return EncodedImage(_encode(bgr, codec), codec, bgr.shape[0], bgr.shape[1])
        bgr = _resize(bgr, self.size, self.rotate_180)
        return EncodedImage(_encode(bgr, codec), codec, bgr.shape[0], bgr.shape[1])


# ---------------------------------------------------------------- vectors


def _flatten(value: Any, out: list[float]) -> None:
    if isinstance(value, np.ndarray):
        out.extend(value.astype(np.float64).ravel().tolist())
    elif isinstance(value, bool | int | float | np.number):
        out.append(float(value))
    elif isinstance(value, list | tuple):
        for item in value:
            _flatten(item, out)
    elif hasattr(value, "__dataclass_fields__"):
        for name in value.__dataclass_fields__:
            if name not in ("header", "__msgtype__", "layout"):
                _flatten(getattr(value, name), out)
    else:
        raise DecodeError(f"field of type {type(value).__name__} is not numeric")


def vector_getter(msgtype: str, field: str | None) -> Callable[[Any], FloatArray]:
    """A function from a message to its selected fields as one float32 vector.

    ``field`` is a comma list of dotted paths with an optional slice, e.g. ``position``,
    ``twist.linear``, ``data[0:7]``, ``position,velocity``; None takes the type's default.
    """
    if msgtype not in VECTOR_TYPES:
        raise DecodeError(
            f"unsupported message type {msgtype} for actions/states "
            f"(supported: {', '.join(sorted(t.rsplit('/', 1)[-1] for t in VECTOR_TYPES))})"
        )
    spec = field or DEFAULT_FIELDS[msgtype]
    parts: list[tuple[list[str], slice | None]] = []
    for item in spec.split(","):
        match = _FIELD_RE.match(item.strip())
        if match is None:
            raise DecodeError(f"bad field {item!r} (expected e.g. position, twist.linear, data[0:7])")
        lo, hi = match.group("lo"), match.group("hi")
        sl = None if lo is None else slice(int(lo) if lo else None, int(hi) if hi else None)
        parts.append((match.group("path").split("."), sl))
    wrapper = "twist" if "Twist" in msgtype else "pose" if "Pose" in msgtype else None

    def resolve(msg: Any, path: list[str]) -> Any:
        value = msg
        for i, name in enumerate(path):
            if not hasattr(value, name) and i == 0 and wrapper and hasattr(value, wrapper):
                value = getattr(value, wrapper)
            if not hasattr(value, name):
                raise DecodeError(f"{msgtype} has no field {'.'.join(path)!r}")
            value = getattr(value, name)
        return value

    def get(msg: Any) -> FloatArray:
        out: list[float] = []
        for path, sl in parts:
            piece: list[float] = []
            _flatten(resolve(msg, path), piece)
            out.extend(piece[sl] if sl is not None else piece)
        return np.asarray(out, dtype=np.float32)

    return get
