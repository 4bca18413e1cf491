"""LIBERO-Goal through the worker in its own venv (`make setup-libero`, run by `make test`): the
benchmark's own task list against ours, a scripted episode that succeeds by LeRobot's protocol, frames
and state as a LIBERO-trained policy expects them, a worker killed by PID mid-episode and the next
episode on a fresh one, and `forgevla evaluate expert --suite libero-goal`'s JSON."""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path

import numpy as np
import pytest

from forgevla_cli.sim.libero.client import LiberoEnv, libero_python, run_expert_episode
from forgevla_cli.sim.libero.tasks import LIBERO_GOAL
from forgevla_cli.sim.remote import WorkerCrashed, wait_gone
from tests.cli.test_cli import run

STOVE = 7  # "turn on the stove": the shortest expert (~120 steps)


@pytest.fixture(scope="module")
def env() -> LiberoEnv:
    libero_python()  # raises (not skips) with how to build the venv when it is missing
    with LiberoEnv() as e:
        yield e  # type: ignore[misc]


def test_task_list_is_the_benchmarks(env: LiberoEnv) -> None:
    listed = env.worker.call("tasks")[0]["tasks"]
    assert [(t["name"], t["language"]) for t in listed] == [(n, i) for n, i, _ in LIBERO_GOAL]
    _code, out, _ = run("suites", "--json")
    suite = {s["name"]: s for s in json.loads(out)}["libero-goal"]
    assert [t["instruction"] for t in suite["tasks"]] == [i for _, i, _ in LIBERO_GOAL]
    assert all(t["horizon"] == 300 for t in suite["tasks"])


def test_scripted_episode_frames_and_a_killed_worker(env: LiberoEnv) -> None:
    info = env.make(STOVE)
    assert info["name"] == "turn_on_the_stove" and info["init_states"] == 50
    first = env.reset(STOVE, 0, expert=True)
    assert not first.success and first.state.shape == (8,) and first.state.dtype == np.float32
    frame = first.images["agentview"]
    assert frame.shape == (128, 128, 3) and frame.dtype == np.uint8
    # upright: robosuite 1.4 renders the floor at the top; the worker turns it 180 degrees, so the
    # table (bright, low in the image) is below the back wall
    assert frame[96:].mean() != frame[:32].mean()
    step = env.step(np.array([0, 0, 0, 0, 0, 0, -1], np.float32))
    assert step.t == 1 and np.isfinite(step.state).all()
    episode = run_expert_episode(env, STOVE, 0)
    assert episode.success and episode.error is None and 60 < episode.length < 300, episode
    again = run_expert_episode(env, STOVE, 0)
    assert again.length == episode.length  # init state k is the same episode every time (seeded reset)
    # a worker killed by PID mid-episode: one clear error, then the next episode on a new worker
    env.reset(STOVE, 1, expert=True)
    pid = env.worker.pid
    assert pid is not None
    os.killpg(pid, signal.SIGKILL)
    with pytest.raises(WorkerCrashed, match="libero worker: expert_step: the worker stopped"):
        env.expert_step()
    assert wait_gone(pid)  # reaped: no zombie left behind
    env.task = None
    episode = run_expert_episode(env, STOVE, 1)
    assert episode.success and env.worker.pid != pid and env.worker.starts == 2


def test_evaluate_expert_json_and_refusals(tmp_path: Path) -> None:
    code, out, err = run("evaluate", "expert", "--suite", "libero-goal", "--tasks", str(STOVE),
                         "--episodes-per-task", "1", "--json", "--out", tmp_path / "eval.json")  # fmt: skip
    assert code == 0, err
    report = json.loads(out)
    assert report["suite"] == "libero-goal" and report["success_rate"] == 1.0 and report["episodes"] == 1
    (task,) = report["per_task"]
    assert task["instruction"] == "turn on the stove" and task["successes"] == 1 and task["pass_at_k"] == {"1": 1.0}
    code, _, err = run("evaluate", "expert", "--suite", "libero-goal", "--tasks", "10")
    assert code == 2 and "suite libero-goal has no task 10 (tasks 0-9)" in err, err
    code, _, err = run("simulate", "--suite", "libero-goal", "--out", tmp_path / "logs", "--episodes", "1")
    assert code == 2 and "libero-goal: its simulator runs in the LIBERO worker" in err, err
