"""An experiment's run log: the line that opens each invocation, the wall time read back from the log's
timestamps, and the machine a grid ran on (what the report states beside its figures)."""

from __future__ import annotations

import re
from collections.abc import Iterable
from datetime import datetime
from pathlib import Path
from typing import Any

STARTED = "run started"
"""The first line of each invocation in experiment.log."""

_THREADS = re.compile(r", (\d+) torch thread\(s\)$")


def started(what: str) -> str:
    """The line that opens an invocation, with the torch threads it trains on (a grid resumed on
    another thread count reports each, not only the last invocation's)."""
    import torch

    return f"{STARTED}: {what}, {torch.get_num_threads()} torch thread(s)"


def wall_time(log: str) -> dict[str, Any]:
    """The time spent running, from a log's timestamps: the sum over invocations (each begins with a
    "run started" line; an older log is one) of first to last line, so the hours a killed run sat
    stopped do not count."""
    spans: list[list[datetime]] = []
    threads: list[int | None] = []
    for line in log.splitlines():
        try:
            stamp = datetime.strptime(line[:19], "%Y-%m-%d %H:%M:%S")
        except ValueError:
            continue
        opens = line[20:].startswith(STARTED)
        if not spans or opens:
            spans.append([])
            m = _THREADS.search(line) if opens else None
            threads.append(int(m.group(1)) if m else None)
        spans[-1].append(stamp)
    if not spans:
        return {"wall_s": None, "invocations": 0, "started": None, "finished": None, "torch_threads": []}
    return {
        "wall_s": sum((s[-1] - s[0]).total_seconds() for s in spans),
        "invocations": len(spans),
        "started": spans[0][0].strftime("%Y-%m-%d %H:%M"),
        "finished": spans[-1][-1].strftime("%Y-%m-%d %H:%M"),
        "torch_threads": threads,
    }


def logs_wall_s(logs: Iterable[Path]) -> float | None:
    """Several logs' wall times summed (a grid's seeds: each seed folder's log holds every invocation
    that ran it, the per-seed processes' too, which the grid's log does not see); None when none
    logged a time."""
    times = [w for log in logs if log.exists() and (w := wall_time(log.read_text())["wall_s"]) is not None]
    return sum(times) if times else None


def round_seconds(log: str, method: str, rounds: int) -> float | None:
    """A method's training time: the sum of its rounds' times as the log records them ("<method> round
    r/E: ... (N s)"; a round logged twice counts its last line), so that a run resumed between rounds
    reports all of its rounds, not the last invocation's. None when a round is missing from the log."""
    pattern = re.compile(rf"^.{{19}} {re.escape(method)} round (\d+)/{rounds}: .*\((\d+) s\)$")
    seen: dict[int, float] = {}
    for line in log.splitlines():
        m = pattern.match(line)
        if m:
            seen[int(m.group(1))] = float(m.group(2))
    if any(r not in seen for r in range(1, rounds + 1)):
        return None
    return sum(seen[r] for r in range(1, rounds + 1))


def machine() -> dict[str, Any]:
    """What ran the grid (no host name): platform, cores, Python, torch and its threads if loaded."""
    import os
    import platform
    import sys

    torch = sys.modules.get("torch")
    return {
        "platform": platform.platform(terse=True),
        "machine": platform.machine(),
        "cores": os.cpu_count(),
        "usable_cores": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count(),
        "python": platform.python_version(),
        "torch": getattr(torch, "__version__", None),
        "torch_threads": torch.get_num_threads() if torch is not None else None,
    }
