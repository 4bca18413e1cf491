"""The simulator worker's transport: the no-pickle wire format checked both ways, and a real worker
process that answers, refuses, hangs (killed by PID at its timeout), crashes (restarted on the next
call) and keeps its stdout chatter off the protocol."""

from __future__ import annotations

import io
import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest

from forgevla_cli.sim.remote import Worker, WorkerCrashed, WorkerError, wait_gone
from forgevla_cli.sim.wire import WireError, read_message, write_message

ECHO = Path(__file__).with_name("echo_worker.py")


def roundtrip(header: dict, arrays: dict) -> tuple[dict, dict]:  # type: ignore[type-arg]
    buf = io.BytesIO()
    write_message(buf, header, arrays)
    buf.seek(0)
    return read_message(buf)


def test_wire_roundtrip_and_refusals() -> None:
    frame = np.arange(2 * 4 * 3, dtype=np.uint8).reshape(2, 4, 3)
    header, arrays = roundtrip({"op": "step", "k": 1}, {"frame": frame, "q": np.array([0.5, -1.0], np.float32)})
    assert header == {"op": "step", "k": 1}
    assert np.array_equal(arrays["frame"], frame) and arrays["q"].dtype == np.float32
    with pytest.raises(WireError, match="NaN"):
        write_message(io.BytesIO(), {}, {"a": np.array([np.nan], np.float32)})
    with pytest.raises(WireError, match="dtype object"):
        write_message(io.BytesIO(), {}, {"a": np.array([{}], dtype=object)})
    with pytest.raises(WireError, match="header holds NaN"):
        write_message(io.BytesIO(), {"x": float("inf")})

    def raw(line: object, body: bytes = b"") -> bytes:
        return (line if isinstance(line, bytes) else json.dumps(line).encode()) + b"\n" + body

    for data, message in (
        (b"", "stream ended"),
        (raw(b"[1, 2]"), "not a JSON object"),
        (raw(b'{"x": NaN, "arrays": []}'), "not JSON"),
        (raw({"arrays": [{"name": "a", "dtype": "object", "shape": [1]}]}), "dtype 'object'"),
        (raw({"arrays": [{"name": "a", "dtype": "uint8", "shape": [-1]}]}), "shape"),
        (raw({"arrays": [{"name": "a", "dtype": "uint8", "shape": [1 << 30]}]}), "shape"),
        (raw({"arrays": [{"name": "a", "dtype": "uint8", "shape": [4]}]}, b"ab"), "2 bytes short"),
        (raw({"arrays": [{"name": "a", "dtype": "float32", "shape": [1]}]}, np.float32("nan").tobytes()), "NaN"),
        (raw({"arrays": [{"name": "a", "dtype": "uint8", "shape": [0]}] * 2}), "sent twice"),
        (b"{" * (2 << 20), "too long"),
    ):  # fmt: skip
        with pytest.raises(WireError, match=message):
            read_message(io.BytesIO(data))


def worker(timeout: float = 10.0) -> Worker:
    return Worker([sys.executable, str(ECHO)], env={**os.environ}, name="echo", start_timeout=30, timeout=timeout)


def test_worker_calls_refusals_timeouts_and_crashes() -> None:
    with worker(timeout=2.0) as w:
        header, arrays = w.call("echo", {"x": np.array([1.0, 2.0], np.float32)}, n=41)
        assert header["n"] == 42 and arrays["x"].tolist() == [2.0, 4.0]  # the print went to stderr, not here
        assert w.ready["pid"] == w.pid
        with pytest.raises(WorkerError, match="echo: fail: ValueError: no such task 99"):
            w.call("fail")
        assert w.call("echo", n=1)[0]["n"] == 2  # a refused request leaves the worker up
        assert w.call("prompt")[0]["answer"] is None  # a library's prompt reads end-of-file, not our requests
        assert w.call("echo", n=7)[0]["n"] == 8
        with pytest.raises(WorkerError, match="unknown op 'nope'"):
            w.call("nope")
        # a hang: killed by PID at the timeout, with its children (its own process group)
        child = w.call("child")[0]["child"]
        pid = w.pid
        assert pid is not None
        with pytest.raises(WorkerCrashed, match=r"echo: sleep: no reply in 0.5 s; killed"):
            w.call("sleep", s=30, timeout=0.5)
        assert wait_gone(pid) and wait_gone(child) and not w.alive()
        # the next call starts a new one
        assert w.call("echo", n=0)[0]["n"] == 1 and w.pid != pid and w.starts == 2
        # a crash: one clear error with the worker's last words, then a fresh worker again
        with pytest.raises(WorkerCrashed, match=r"echo: crash: the worker stopped .*exit 3.*about to crash"):
            w.call("crash")
        assert w.call("echo", n=5)[0]["n"] == 6 and w.starts == 3
        last = w.pid
    assert last is not None and wait_gone(last)


def test_worker_that_cannot_start() -> None:
    w = Worker(["/nonexistent/python"], name="libero")
    with pytest.raises(WorkerCrashed, match="libero: cannot start /nonexistent/python"):
        w.start()
    w = Worker([sys.executable, "-c", "import sys; sys.stderr.write('no module named libero\\n')"], name="libero")
    with pytest.raises(WorkerCrashed, match=r"libero: start: the worker stopped .*no module named libero"):
        w.start()
