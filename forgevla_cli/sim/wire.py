"""The message format between forgevla and a simulator worker in another venv (LIBERO's): no pickle.

A message is one JSON line (an object; ``arrays`` lists each array's name, dtype and shape) followed by
each array's raw bytes in C order. Both ends check what they read: the header's size, the dtypes (a
short allowlist), the shapes and the byte counts, and that every float is finite, so a worker that
misbehaves (or a stream out of step) is one clear error, never a wrong array. Standard library and numpy
only: the worker's venv imports this file and nothing else of forgevla."""

from __future__ import annotations

import json
import math
from typing import IO, Any

import numpy as np
import numpy.typing as npt

MAX_HEADER = 1 << 20
"""Bytes in a header line at most (the JSON of one call)."""
MAX_ARRAY = 64 << 20
"""Bytes in one array at most (a 512 x 512 RGB frame is 0.8 MB)."""
DTYPES = ("uint8", "float32", "float64", "int64", "bool")


class WireError(Exception):
    """The stream broke the format (or ended): the other end is gone or out of step."""


class StreamEnded(WireError):
    """The stream ended (at a message or inside one): the other end is gone, not out of step."""


def _finite(obj: Any) -> bool:
    if isinstance(obj, float):
        return math.isfinite(obj)
    if isinstance(obj, dict):
        return all(_finite(v) for v in obj.values())
    if isinstance(obj, list):
        return all(_finite(v) for v in obj)
    return True


def write_message(stream: IO[bytes], header: dict[str, Any], arrays: dict[str, npt.NDArray[Any]] | None = None) -> None:
    """Write one message and flush."""
    arrays = arrays or {}
    specs = []
    blobs = []
    for name, value in arrays.items():
        a = np.ascontiguousarray(value)
        if a.dtype.name not in DTYPES:
            raise WireError(f"array {name!r}: dtype {a.dtype} is not sent (one of {', '.join(DTYPES)})")
        if a.nbytes > MAX_ARRAY:
            raise WireError(f"array {name!r}: {a.nbytes} bytes, more than {MAX_ARRAY}")
        if a.dtype.kind == "f" and not np.isfinite(a).all():
            raise WireError(f"array {name!r}: holds NaN or infinity")
        specs.append({"name": name, "dtype": a.dtype.name, "shape": list(a.shape)})
        blobs.append(a.tobytes())
    if not _finite(header):
        raise WireError("header holds NaN or infinity")
    line = json.dumps({**header, "arrays": specs}, allow_nan=False).encode() + b"\n"
    if len(line) > MAX_HEADER:
        raise WireError(f"header of {len(line)} bytes, more than {MAX_HEADER}")
    stream.write(line)
    for blob in blobs:
        stream.write(blob)
    stream.flush()


def _read_exact(stream: IO[bytes], n: int) -> bytes:
    chunks = []
    left = n
    while left:
        chunk = stream.read(left)
        if not chunk:
            raise StreamEnded(f"stream ended {left} bytes short of an array")
        chunks.append(chunk)
        left -= len(chunk)
    return b"".join(chunks)


def read_message(stream: IO[bytes]) -> tuple[dict[str, Any], dict[str, npt.NDArray[Any]]]:
    """Read one message: its header (without ``arrays``) and its arrays by name."""
    line = stream.readline(MAX_HEADER + 1)
    if not line:
        raise StreamEnded("stream ended")
    if len(line) > MAX_HEADER or not line.endswith(b"\n"):
        raise WireError("header line too long or cut off")
    try:
        header = json.loads(line, parse_constant=_no_constant)
    except ValueError as err:
        raise WireError(f"header is not JSON: {err}") from err
    if not isinstance(header, dict) or not isinstance(header.get("arrays", []), list):
        raise WireError("header is not a JSON object with an 'arrays' list")
    arrays: dict[str, npt.NDArray[Any]] = {}
    for spec in header.pop("arrays", []):
        name, dtype, shape = _spec(spec)
        if name in arrays:
            raise WireError(f"array {name!r} sent twice")
        count = math.prod(shape)
        nbytes = count * np.dtype(dtype).itemsize
        if nbytes > MAX_ARRAY:
            raise WireError(f"array {name!r}: {nbytes} bytes, more than {MAX_ARRAY}")
        a = np.frombuffer(_read_exact(stream, nbytes), dtype=dtype).reshape(shape)
        if a.dtype.kind == "f" and not np.isfinite(a).all():
            raise WireError(f"array {name!r}: holds NaN or infinity")
        arrays[name] = a
    return header, arrays


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a number")


def _spec(spec: Any) -> tuple[str, str, tuple[int, ...]]:
    if not isinstance(spec, dict):
        raise WireError("an array spec is not an object")
    name, dtype, shape = spec.get("name"), spec.get("dtype"), spec.get("shape")
    if not isinstance(name, str) or not name or len(name) > 64:
        raise WireError(f"array name {name!r}")
    if dtype not in DTYPES:
        raise WireError(f"array {name!r}: dtype {dtype!r} is not accepted")
    if not isinstance(shape, list) or len(shape) > 8:
        raise WireError(f"array {name!r}: shape {shape!r}")
    if not all(isinstance(d, int) and not isinstance(d, bool) and 0 <= d <= MAX_ARRAY for d in shape):
        raise WireError(f"array {name!r}: shape {shape!r}")
    return name, str(dtype), tuple(shape)


Handler = Any  # (header, arrays) -> (reply header, reply arrays)


def serve(handlers: dict[str, Handler], ready: dict[str, Any] | None = None) -> None:
    """The worker's loop: the protocol on private copies of stdin and stdout; the process's own stdout
    (every print of the simulator) goes to stderr and its stdin is /dev/null. One reply per request; a
    handler's exception is an error reply and the loop goes on; ``close`` or the end of stdin ends it."""
    import os
    import sys

    out = os.fdopen(os.dup(1), "wb")
    stdin = os.fdopen(os.dup(0), "rb")
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    null = os.open(os.devnull, os.O_RDONLY)
    os.dup2(null, 0)  # a library that prompts (input()) reads end-of-file, never the protocol's bytes
    os.close(null)
    write_message(out, {"ok": True, "ready": True, **(ready or {})})
    while True:
        try:
            header, arrays = read_message(stdin)
        except WireError:
            return
        op = header.get("op")
        if op == "close":
            write_message(out, {"ok": True})
            return
        if op not in handlers:
            write_message(out, {"ok": False, "error": f"unknown op {op!r}"})
            continue
        try:
            reply, reply_arrays = handlers[op](header, arrays)
        except Exception as err:  # the request failed, the worker stays up
            write_message(out, {"ok": False, "error": f"{type(err).__name__}: {err}"})
            continue
        write_message(out, {"ok": True, **reply}, reply_arrays)
