"""A simulator worker that misbehaves as a broken one does, for the tests of what a run makes of it:
run by path with any Python that has numpy (it imports only forgevla_cli.sim.wire). ``MODE``:

- ``garbage``: says it is ready, then answers the first request with bytes that are not the protocol;
- ``silent``: never says it is ready (a start that hangs);
- ``mute``: says it is ready, then never answers (a worker that hangs on its first request);
- ``exit``: dies at once with a last word on stderr (a venv that cannot import its simulator);
- ``die``: starts and builds its task, then is killed (SIGKILL, as the OOM killer does) at the next
  request, every time it is started;
- ``hang``: starts and builds its task, then never answers the next request.

Usage: ``python fault_worker.py MODE [ignored...]`` (the LIBERO client appends its worker's path)."""

from __future__ import annotations

import os
import signal
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from forgevla_cli.sim.wire import read_message, write_message


def main() -> None:
    mode = sys.argv[1]
    out, stdin = sys.stdout.buffer, sys.stdin.buffer
    if mode == "exit":
        sys.stderr.write("ModuleNotFoundError: No module named 'libero'\n")
        sys.exit(1)
    if mode == "silent":
        time.sleep(600)
        return
    write_message(out, {"ok": True, "ready": True})
    first, _ = read_message(stdin)
    if mode == "garbage":
        out.write(b"\x00\x01 Traceback (most recent call last): this is not the protocol\n")
        out.flush()
    if mode in ("die", "hang"):
        write_message(out, {"ok": True, "task": first.get("task"), "name": "made", "init_states": 50})
        read_message(stdin)
        if mode == "die":
            sys.stderr.write("killed while stepping\n")
            sys.stderr.flush()
            os.kill(os.getpid(), signal.SIGKILL)
    time.sleep(600)


if __name__ == "__main__":
    main()
