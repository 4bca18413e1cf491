"""A simulator worker in another process (and venv): started on demand, one request at a time over
pipes in the format of ``wire``, a timeout per call, killed by PID (its whole process group) when it
hangs, and started afresh on the next call after a crash. Each failure says whether a restart is sound:
a worker that died or hung after its start may be restarted by the caller; one that cannot start or
breaks the protocol would do it again."""

from __future__ import annotations

import collections
import contextlib
import os
import queue
import signal
import subprocess
import threading
import time
from pathlib import Path
from typing import Any

import numpy.typing as npt

from forgevla_cli.errors import ForgevlaError, SimulatorError
from forgevla_cli.sim.wire import StreamEnded, WireError, read_message, write_message

Arrays = dict[str, npt.NDArray[Any]]


class WorkerError(SimulatorError):
    """The worker refused a request (it stays up)."""


class WorkerCrashed(SimulatorError):
    """The worker could not start or broke the protocol; it is gone (the next call starts a new one).
    ``restartable`` is False: a new worker would fail the same way."""

    restartable = False


class WorkerDied(WorkerCrashed):
    """The worker's process ended (or closed its pipes) after its start: killed, crashed, out of memory.
    A new worker may rerun what it was doing."""

    restartable = True


class WorkerHung(WorkerCrashed):
    """The worker gave no reply within the call's timeout after its start; it was killed."""

    restartable = True


class Worker:
    """``argv`` started with ``env``; ``start_timeout`` for its ready message, ``timeout`` per call."""

    def __init__(
        self,
        argv: list[str],
        env: dict[str, str] | None = None,
        name: str = "worker",
        start_timeout: float = 60.0,
        timeout: float = 60.0,
        cwd: Path | None = None,
    ) -> None:
        self.argv = argv
        self.env = env
        self.name = name
        self.start_timeout = start_timeout
        self.timeout = timeout
        self.cwd = cwd
        self.proc: subprocess.Popen[bytes] | None = None
        self.ready: dict[str, Any] = {}
        self.starts = 0
        self._replies: queue.Queue[tuple[dict[str, Any], Arrays] | BaseException] = queue.Queue()
        self._stderr: collections.deque[str] = collections.deque(maxlen=40)
        self._drain = threading.Thread()

    # -- process ----------------------------------------------------------------------------------------
    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc is not None else None

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def start(self) -> dict[str, Any]:
        """Start the process and wait for its ready message (what it says about itself)."""
        self.kill()
        self._replies = queue.Queue()
        self._stderr.clear()
        try:
            proc = subprocess.Popen(
                self.argv,
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                env=self.env,
                cwd=self.cwd,
                start_new_session=True,  # its own process group: a kill takes its children too
            )
        except OSError as err:
            raise WorkerCrashed(f"{self.name}: cannot start {self.argv[0]}: {err.strerror or err}") from err
        self.proc = proc
        self.starts += 1
        threading.Thread(target=self._read_replies, args=(proc,), daemon=True).start()
        self._drain = threading.Thread(target=self._drain_stderr, args=(proc,), daemon=True)
        self._drain.start()
        try:
            ready = self._reply("start", self.start_timeout)[0]
        except SimulatorError as err:  # a worker that cannot start would not start the next time either
            self.kill()
            raise WorkerCrashed(str(err)) from None
        if ready.get("ready") is not True:
            self.kill()
            raise WorkerCrashed(f"{self.name}: start: the worker broke the protocol (its first message is not 'ready')")
        self.ready = ready
        return ready

    def _read_replies(self, proc: subprocess.Popen[bytes]) -> None:
        assert proc.stdout is not None
        replies = self._replies
        while True:
            try:
                replies.put(read_message(proc.stdout))
            except (WireError, OSError, ValueError) as err:
                replies.put(err)
                return

    def _drain_stderr(self, proc: subprocess.Popen[bytes]) -> None:
        assert proc.stderr is not None
        lines = self._stderr
        for raw in proc.stderr:
            lines.append(raw.decode(errors="replace").rstrip())

    def stderr_tail(self, n: int = 5) -> str:
        return " | ".join(list(self._stderr)[-n:])

    def kill(self) -> None:
        """SIGKILL to the worker's process group, then reap it."""
        proc, self.proc = self.proc, None
        if proc is None:
            return
        if proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        for stream in (proc.stdin, proc.stdout, proc.stderr):
            if stream is not None:
                stream.close()

    def close(self) -> None:
        """Ask the worker to exit; kill it if it does not within a few seconds."""
        if self.alive():
            try:
                self.call("close", timeout=5.0)
                assert self.proc is not None
                self.proc.wait(timeout=5.0)
            except (ForgevlaError, subprocess.TimeoutExpired):
                pass
        self.kill()

    def __enter__(self) -> Worker:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- calls ----------------------------------------------------------------------------------------
    def _reply(self, op: str, timeout: float) -> tuple[dict[str, Any], Arrays]:
        try:
            got = self._replies.get(timeout=timeout)
        except queue.Empty:
            pid = self.pid
            self.kill()
            raise WorkerHung(f"{self.name}: {op}: no reply in {timeout:g} s; killed (pid {pid})") from None
        if isinstance(got, BaseException):
            ended = isinstance(got, (StreamEnded, OSError))
            code = None
            if self.proc is not None and ended:  # gone, or going: it gets a moment, then the kill below
                with contextlib.suppress(subprocess.TimeoutExpired):
                    code = self.proc.wait(timeout=2.0)
            elif self.proc is not None:
                code = self.proc.poll()
            self._drain.join(timeout=2.0 if ended else 0.2)  # its last words, before they are read out
            tail = self.stderr_tail()
            pid = self.pid
            self.kill()
            if not ended:  # bytes that are not the protocol: a worker out of step, never a reply
                raise WorkerCrashed(
                    f"{self.name}: {op}: the worker broke the protocol ({got}); killed (pid {pid})"
                    + (f": {tail}" if tail else "")
                )
            raise WorkerDied(
                f"{self.name}: {op}: the worker stopped ({got}; exit {code})" + (f": {tail}" if tail else "")
            )
        header, arrays = got
        if not header.get("ok"):
            raise WorkerError(f"{self.name}: {op}: {header.get('error', 'failed')}")
        return header, arrays

    def call(
        self, op: str, arrays: Arrays | None = None, timeout: float | None = None, **fields: Any
    ) -> tuple[dict[str, Any], Arrays]:
        """One request and its reply; starts the worker first if it is not running."""
        if not self.alive():
            self.start()
        assert self.proc is not None and self.proc.stdin is not None
        try:
            write_message(self.proc.stdin, {"op": op, **fields}, arrays)
        except WireError as err:  # refused before a byte was sent: the worker is still in step
            raise WorkerError(f"{self.name}: {op}: not sent: {err}") from err
        except (BrokenPipeError, OSError) as err:
            tail = self.stderr_tail()
            self.kill()
            raise WorkerDied(f"{self.name}: {op}: the worker is gone ({err})" + (f": {tail}" if tail else "")) from err
        return self._reply(op, self.timeout if timeout is None else timeout)


def wait_gone(pid: int, timeout: float = 5.0) -> bool:
    """True once no process has ``pid`` (for tests and callers that kill by PID)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.02)
    return False
