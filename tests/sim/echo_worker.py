"""A worker for the transport tests: run by path with any Python that has numpy (it imports only
forgevla_cli.sim.wire, as the LIBERO worker does)."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import numpy as np

from forgevla_cli.sim.wire import serve


def echo(header: dict[str, Any], arrays: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    print("noise on stdout that must not reach the protocol")  # a simulator's chatter
    return {"n": header.get("n", 0) + 1}, {k: np.asarray(v) * 2 for k, v in arrays.items()}


def sleep(header: dict[str, Any], arrays: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    time.sleep(float(header["s"]))
    return {}, {}


def crash(header: dict[str, Any], arrays: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    sys.stderr.write("about to crash\n")
    sys.stderr.flush()
    os._exit(3)


def prompt(header: dict[str, Any], arrays: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    try:
        answer = input("Do you want to specify a custom path for the dataset folder? (Y/N): ")
    except EOFError:
        answer = None
    return {"answer": answer}, {}


def fail(header: dict[str, Any], arrays: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    raise ValueError("no such task 99")


def child(header: dict[str, Any], arrays: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    import subprocess

    proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    return {"child": proc.pid}, {}


if __name__ == "__main__":
    serve(
        {"echo": echo, "sleep": sleep, "crash": crash, "fail": fail, "prompt": prompt, "child": child},
        {"pid": os.getpid()},
    )
