"""SIGTERM (a supervisor stopping a run, ``kill PID``) is handled as Ctrl-C: the run cleans up its staging
folder, locks and temp files and exits 143, what a shell reports for a process its SIGTERM ended."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from forgevla_cli.errors import EXIT_TERMINATED
from tests.conftest import write_task_logs


def _leftovers(folder: Path) -> list[str]:
    """What a clean stop leaves nowhere: staging folders, lock files, temp files."""
    names = [p.relative_to(folder) for p in folder.rglob("*")]
    return [str(n) for n in names if ".staging" in n.parts or n.name.endswith((".lock", ".tmp"))]


@pytest.mark.parametrize("workers", ["1", "2"])
def test_sigterm_during_ingest_cleans_up_like_ctrl_c(tmp_path: Path, workers: str) -> None:
    """A real ingest (with forked workers at -j 2) sent SIGTERM while episodes are staged: exit 143, one
    line saying what is kept, no staging folder or lock left; a re-run then finishes the dataset."""
    logs = write_task_logs(tmp_path / "logs", tasks=2, per_task=20, frames=40).parent
    out = tmp_path / "episodes"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "FORGEVLA_TORCH_THREADS": "1"}
    cmd = [sys.executable, "-m", "forgevla_cli", "ingest", str(logs), "--out", str(out), "-j", workers]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not (out / ".staging").exists():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "the staging folder never appeared"
        time.sleep(0.01)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == EXIT_TERMINATED, err
    assert "Traceback" not in err, err
    assert err.strip().splitlines()[-1] == "terminated (SIGTERM); finished work is kept and a re-run resumes"
    assert _leftovers(tmp_path) == []
    again = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    assert (out / "meta" / "info.json").is_file() and _leftovers(tmp_path) == []


def test_sigterm_handler_is_the_commands_only(tmp_path: Path) -> None:
    """The handler lives while a command runs and is given back after it (a library caller or a test
    runner keeps its own)."""
    from tests.cli.test_cli import run

    before = signal.getsignal(signal.SIGTERM)
    assert run("--version")[0] == 0
    assert signal.getsignal(signal.SIGTERM) is before


def _sleep() -> None:
    time.sleep(60)


def test_a_forked_worker_dies_of_sigterm_as_before() -> None:
    """A worker forked while the handler is installed (ingest's pool) inherits it, but ends as SIGTERM
    asks (a pool's terminate(), a signal to the process group) instead of raising in its task."""
    import multiprocessing

    from forgevla_cli.cli.common import terminate_as_interrupt

    restore = terminate_as_interrupt()
    try:
        child = multiprocessing.get_context("fork").Process(target=_sleep)
        child.start()
    finally:
        restore()
    time.sleep(0.5)
    os.kill(child.pid, signal.SIGTERM)  # type: ignore[arg-type]
    child.join(30)
    assert child.exitcode == -signal.SIGTERM
