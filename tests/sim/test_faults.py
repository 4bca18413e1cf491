"""Infrastructure failures are errors, never results: a simulator worker that dies, hangs or speaks
garbage is classified (restart or stop), `forgevla evaluate` on such a worker exits non-zero with one
line and writes no report, a pool process killed or hung loses its job to the caller, a policy's
non-finite action never reaches MuJoCo, MuJoCo's warnings stay off stdout and out of the current folder,
and Ctrl-C says that nothing of an evaluation is kept. (A real LIBERO worker killed, stopped and
recovered: tests/sim/test_libero.py.)"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from forgevla_cli.errors import SimulatorError
from forgevla_cli.sim.remote import Worker, WorkerCrashed, WorkerDied, WorkerHung, wait_gone
from forgevla_cli.sim.workers import run_ordered
from tests.cli.test_cli import run

HERE = Path(__file__).resolve().parent
ECHO = HERE / "echo_worker.py"
FAULT = HERE / "fault_worker.py"


def test_a_dead_or_hung_worker_may_be_restarted_a_garbled_one_not() -> None:
    with Worker([sys.executable, str(ECHO)], env={**os.environ}, name="echo", timeout=1.0) as w:
        w.start()
        pid = w.pid
        assert pid is not None
        os.kill(pid, signal.SIGKILL)
        with pytest.raises(WorkerDied, match=r"echo: echo: the worker (stopped|is gone)") as died:
            w.call("echo", n=1)
        assert died.value.restartable and wait_gone(pid)
        w.start()
        pid = w.pid
        assert pid is not None
        os.kill(pid, signal.SIGSTOP)  # alive, but answers nothing
        with pytest.raises(WorkerHung, match=r"echo: echo: no reply in 1 s; killed") as hung:
            w.call("echo", n=1)
        assert hung.value.restartable and wait_gone(pid)
    garbled = Worker([sys.executable, str(FAULT), "garbage"], name="libero worker", timeout=5.0)
    with pytest.raises(
        WorkerCrashed, match=r"libero worker: make: the worker broke the protocol \(header is not"
    ) as bad:
        garbled.call("make")
    assert not bad.value.restartable and not garbled.alive()
    silent = Worker([sys.executable, str(FAULT), "silent"], name="libero worker", start_timeout=0.5)
    with pytest.raises(WorkerCrashed, match=r"libero worker: start: no reply in 0.5 s; killed") as never:
        silent.start()
    assert not never.value.restartable and not silent.alive()  # a start that hangs is not tried again


def _fake_libero_venv(tmp_path: Path, mode: str) -> Path:
    """A "LIBERO venv" whose python is the fault worker: the real client, the real pipes, a bad worker."""
    venv = tmp_path / f"venv-{mode}"
    (venv / "bin").mkdir(parents=True)
    python = venv / "bin" / "python"
    python.write_text(f'#!/bin/sh\nexec "{sys.executable}" "{FAULT}" {mode} "$@"\n')
    python.chmod(0o755)
    return venv


@pytest.mark.parametrize(
    ("mode", "problem"),
    [
        ("garbage", r"libero worker: make: the worker broke the protocol \(header is not JSON"),
        ("exit", r"libero worker: start: the worker stopped \(stream ended; exit 1\): .*No module named 'libero'"),
        ("silent", r"libero worker: start: no reply in 2 s; killed"),
        ("mute", r"libero worker: not started within 2 s \(libero worker: make: no reply in"),
        (
            "die",
            r"libero worker: reset: the worker stopped \(stream ended; exit -9\): killed while stepping "
            r"\(worker restarts used up: 2 allowed in a run\)$",
        ),
        (
            "hang",
            r"libero worker: reset: no reply in 1 s; killed \(pid \d+\) "
            r"\(worker restarts used up: 2 allowed in a run\)$",
        ),
    ],
)
def test_evaluate_on_a_broken_worker_is_one_line_and_no_report(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, mode: str, problem: str
) -> None:
    import re

    import forgevla_cli.sim.libero.client as client

    monkeypatch.setenv("FORGEVLA_LIBERO_VENV", str(_fake_libero_venv(tmp_path, mode)))
    monkeypatch.setattr(client, "STARTUP_LIMIT", 2.0)  # a minute in use; short here
    monkeypatch.setattr(client, "CALL_TIMEOUT", 1.0)  # 30 s in use
    out = tmp_path / "eval.json"
    started = time.monotonic()
    code, stdout, err = run("evaluate", "expert", "--suite", "libero-goal", "--tasks", "7", "-n", "2", "-j", "1",
                            "--json", "--out", out)  # fmt: skip
    assert code == 1 and stdout == "" and not out.exists(), (code, stdout, err)
    (line,) = err.splitlines()
    assert line.startswith("ERROR: task 7 episode 0 (init state 0): ") and re.search(problem, line), line
    assert "success" not in err and time.monotonic() - started < 30  # no 0% and no retry of a start


def _die_once(marker: str, k: int) -> int:
    """Job k of a pool: job 1 kills its own process the first time (as the OOM killer would)."""
    if k == 1 and not os.path.exists(marker):
        Path(marker).write_text(str(os.getpid()))
        os.kill(os.getpid(), signal.SIGKILL)
    return 10 * k


def _hang(marker: str, k: int) -> int:
    """Job 1 hangs (its pid written first)."""
    if k == 1:
        Path(marker).write_text(str(os.getpid()))
        time.sleep(600)
    return 10 * k


def test_a_pool_process_that_dies_or_hangs_loses_its_job_to_the_caller(tmp_path: Path) -> None:
    lost: list[tuple[int, str]] = []
    marker = str(tmp_path / "died")
    jobs = [(marker, k) for k in range(4)]
    assert list(run_ordered(_die_once, jobs, 2, on_lost=lambda i, why: lost.append((i, why)))) == [0, 10, 20, 30]
    # the first job without a result is named: job 1, or job 0 when its result had not come back yet
    assert len(lost) == 1 and lost[0][0] in (0, 1) and "a simulation worker process died" in lost[0][1]
    os.remove(marker)
    with pytest.raises(SimulatorError, match="a simulation worker process died"):
        list(run_ordered(_die_once, jobs, 2))  # no handler: the run stops
    hung = str(tmp_path / "hung")

    def refuse(i: int, why: str) -> None:
        raise SimulatorError(f"job {i}: {why}")

    with pytest.raises(SimulatorError, match=r"job 1: no result from its simulation worker process in 3 s"):
        list(run_ordered(_hang, [(hung, k) for k in range(3)], 2, timeout=3.0, on_lost=refuse))
    assert wait_gone(int(Path(hung).read_text()))  # the hung process was killed, not waited for


def _overflowing_checkpoint(path: Path) -> Path:
    """A checkpoint whose de-normalised actions overflow float32: a policy that gives infinity."""
    from forgevla_cli.federated.checkpoint import fresh_checkpoint, save_checkpoint
    from forgevla_cli.models.backbones import parse_backbone
    from forgevla_cli.models.policy import policy_config
    from forgevla_cli.sim.suites import get_suite

    suite = get_suite("tabletop-reach")
    backbone = {**parse_backbone("compact"), "dim": 32, "layers": 1, "heads": 2}
    config = policy_config(backbone, 16, 7, ("taskview",), chunk=4, decoder_hidden=16)
    norm = {"state_mean": [0.0] * 16, "state_std": [1.0] * 16, "action_mean": [3.4e38] * 7, "action_std": [3e38] * 7}
    save_checkpoint(path, fresh_checkpoint([t.instruction for t in suite.tasks], config, norm, seed=0))
    return path


def test_a_non_finite_action_stops_the_evaluation_before_mujoco(tmp_path: Path) -> None:
    ckpt = _overflowing_checkpoint(tmp_path / "global-0000.pt")
    work = tmp_path / "work"
    work.mkdir()
    code, stdout, err = run("evaluate", ckpt, "--suite", "tabletop-reach", "--tasks", "0", "-n", "1", "-j", "1",
                            "--json", "--out", work / "eval.json", cwd=work)  # fmt: skip
    assert code == 1 and stdout == "", (stdout, err)
    (line,) = err.splitlines()
    assert line.startswith(f"ERROR: {ckpt}: task 0 episode 0 (seed ") and "step 0: the policy's action holds" in line
    assert "infinity" in line and "stopped before the simulator" in line, line
    assert sorted(p.name for p in work.iterdir()) == []  # no report, no MUJOCO_LOG.TXT


def test_mujoco_warnings_go_to_stderr_never_stdout_or_a_log_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capfd: pytest.CaptureFixture[str]
) -> None:
    import mujoco

    from forgevla_cli.sim.backend import import_robosuite, route_mujoco_warnings

    monkeypatch.chdir(tmp_path)
    import_robosuite()
    model = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><body><joint name="j"/><geom size=".1"/></body></worldbody>'
        '<actuator><motor joint="j"/></actuator></mujoco>'
    )
    data = mujoco.MjData(model)
    data.ctrl[:] = np.nan  # what a policy's NaN would do, were it not stopped
    route_mujoco_warnings().take()
    mujoco.mj_step(model, data)
    out, err = capfd.readouterr()
    assert out == "" and "warning: MuJoCo: Nan, Inf or huge value in CTRL" in err
    assert route_mujoco_warnings().take() and not (tmp_path / "MUJOCO_LOG.TXT").exists()


def test_ctrl_c_during_evaluate_says_nothing_is_kept(tmp_path: Path) -> None:
    """A real SIGINT once the first episode is done (its video written): exit 130, the truth said."""
    out, videos = tmp_path / "eval.json", tmp_path / "videos"
    env = {**os.environ, "MUJOCO_GL": "egl", "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "forgevla_cli", "evaluate", "expert", "--suite", "tabletop-reach", "--tasks", "0,1,2",
         "-n", "3", "-j", "1", "--out", str(out), "--video", str(videos)],
        stderr=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while not (videos / "task_00.mp4").exists() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
        assert proc.poll() is None, proc.communicate()[1]
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert err.strip().splitlines()[-1] == (
        f"interrupted; nothing is kept: {out} is not written, and a re-run starts the evaluation over"
    )
    assert not out.exists()


def test_report_names_restarts_and_budget(tmp_path: Path) -> None:
    """A clean run's report says it needed no restart and what the budget was."""
    code, stdout, err = run("evaluate", "expert", "--suite", "tabletop-reach", "--tasks", "3", "-n", "1", "-j", "1",
                            "--json", "--out", tmp_path / "eval.json")  # fmt: skip
    assert code == 0, err
    report = json.loads(stdout)
    assert report["restarts"] == [] and report["restart_budget"] == 2 and "failed_episodes" not in report


def test_an_interrupt_inside_compiled_code_stays_an_interrupt() -> None:
    """Ctrl-C landing in numba code (robosuite's controllers) surfaces as a SystemError caused by it."""
    from forgevla_cli.sim.rollout import raise_interrupt

    try:
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as interrupt:
            raise SystemError(
                "CPUDispatcher(<function opspace_matrices>) returned a result with an exception set"
            ) from (interrupt)
    except SystemError as err:
        with pytest.raises(KeyboardInterrupt):
            raise_interrupt(err)
    raise_interrupt(RuntimeError("mjWARN_BADQACC: simulation unstable"))  # a real failure is left to the caller


def test_simulate_stops_on_a_worker_that_cannot_start(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every demonstration would fail the same way: one line, exit 1, no episode, no minute per episode."""
    monkeypatch.setenv("FORGEVLA_LIBERO_VENV", str(_fake_libero_venv(tmp_path, "exit")))
    code, _, err = run("simulate", "--suite", "libero-goal", "--tasks", "7", "-n", "3", "-j", "1",
                       "--out", tmp_path / "demos")  # fmt: skip
    assert code == 1, err
    (line,) = err.splitlines()
    assert line.startswith("ERROR: episode 0 (task 7, seed 0): libero worker: start: the worker stopped"), line
    assert json.loads((tmp_path / "demos" / "labels.json").read_text())["episodes"] == []
