"""LIBERO-Goal through the worker in its own venv (`make setup-libero`, run by `make test`): the
benchmark's own task list against ours, a scripted episode that succeeds by LeRobot's protocol, frames
and state as a LIBERO-trained policy expects them, a worker killed by PID mid-episode and the next
episode on a fresh one, and `forgevla evaluate expert --suite libero-goal`'s JSON."""

from __future__ import annotations

import json
import os
import signal
import subprocess
from pathlib import Path

import numpy as np
import pytest

from forgevla_cli.sim.libero.client import LiberoEnv, libero_python, run_expert_episode, worker_env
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
    assert episode.success and 60 < episode.length < 300, episode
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


def _kill_at_step(monkeypatch: pytest.MonkeyPatch, step: int, times: int, sig: int = signal.SIGKILL) -> list[int]:
    """Send ``sig`` to the real worker at expert step ``step`` of its episode, in the first ``times``
    episodes run (each rerun counts): the pids signalled."""
    real = LiberoEnv.expert_step
    signalled: list[int] = []
    count = {"n": 0, "pid": None}

    def expert_step(self: LiberoEnv, render: bool = True) -> object:
        if self.worker.pid != count["pid"]:
            count.update(n=0, pid=self.worker.pid)
        count["n"] += 1
        if count["n"] == step and len(signalled) < times and self.worker.pid is not None:
            signalled.append(self.worker.pid)
            os.kill(self.worker.pid, sig)
        return real(self, render)

    monkeypatch.setattr(LiberoEnv, "expert_step", expert_step)
    return signalled


def test_a_worker_killed_mid_episode_is_restarted_and_the_episode_rerun(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """kill -9 of the real worker mid-episode: a new worker reruns the episode from its init state, the
    restart is said on stderr and in the report; past the run's budget, an error (the CLI's one line and
    no report for such an error: tests/sim/test_faults.py)."""
    from forgevla_cli.errors import SimulatorError
    from forgevla_cli.jobs.evaluate import EvalOptions, evaluate

    killed = _kill_at_step(monkeypatch, 30, times=1)
    out = tmp_path / "eval.json"
    args = ("evaluate", "expert", "--suite", "libero-goal", "--tasks", str(STOVE), "-n", "1", "-j", "1", "--json")
    code, stdout, err = run(*args, "--out", out)
    assert code == 0 and len(killed) == 1, err
    report = json.loads(stdout)
    (restart,) = report["restarts"]
    assert restart["task"] == STOVE and restart["episode"] == 0 and "the worker stopped" in restart["reason"]
    assert f"warning: task {STOVE} episode 0 (init state 0): libero worker: expert_step: the worker stopped" in err
    (task,) = report["per_task"]
    assert task["successes"] == 1 and task["mean_length"] > 30  # the rerun's own length, not 0 or a sum
    assert wait_gone(killed[0])
    killed = _kill_at_step(monkeypatch, 2, times=2)  # the first run and its one restart
    used_up = r"\(worker restarts used up: 1 allowed in a run\)$"
    with pytest.raises(SimulatorError, match=rf"^task {STOVE} episode 0 \(init state 0\): libero worker: "
                       rf"expert_step: the worker stopped .*{used_up}"):  # fmt: skip
        evaluate("expert", EvalOptions("libero-goal", (STOVE,), 1, restarts=1), 1)
    assert len(killed) == 2 and all(wait_gone(pid) for pid in killed)


def test_a_stopped_worker_is_a_hang_and_a_non_finite_action_never_reaches_it(
    env: LiberoEnv, monkeypatch: pytest.MonkeyPatch
) -> None:
    """SIGSTOP on the real worker mid-episode: killed at the call's timeout (short here), an error with
    no restart allowed; a policy's NaN is refused at its step before it is sent."""
    import forgevla_cli.jobs.evaluate as eval_job
    import forgevla_cli.sim.libero.client as client
    from forgevla_cli.errors import SimulatorError
    from forgevla_cli.jobs.evaluate import EvalOptions, evaluate
    from forgevla_cli.sim.libero.client import run_policy_episode
    from forgevla_cli.sim.rollout import ActionError
    from forgevla_cli.sim.suites import get_suite

    monkeypatch.setattr(client, "CALL_TIMEOUT", 2.0)  # 30 s in use
    stopped = _kill_at_step(monkeypatch, 5, times=1, sig=signal.SIGSTOP)
    eval_job._CACHE.clear()
    with pytest.raises(SimulatorError, match=r"task 7 episode 0 \(init state 0\): libero worker: expert_step: no "
                       r"reply in 2 s; killed \(pid \d+\) \(no worker restart allowed\)"):  # fmt: skip
        # soft resets: a hard one (a new simulation) takes longer than the 2 s allowed here
        evaluate("expert", EvalOptions("libero-goal", (STOVE,), 1, restarts=0, ks=(1,), hard_reset=False), 1)
    assert len(stopped) == 1 and wait_gone(stopped[0])

    class NaNPolicy:
        needs_images = True
        needs_object_state = False

        def reset(self, task: object, rng: object) -> None:
            pass

        def act(self, obs: object) -> np.ndarray:
            return np.full((4, 7), np.inf, np.float32)

    task = get_suite("libero-goal").task(STOVE)
    with pytest.raises(ActionError, match=r"step 0: the policy's action holds NaN or infinity \(\[inf,"):
        run_policy_episode(env, task, 0, NaNPolicy())
    assert env.worker.alive() and env.step(np.zeros(7, np.float32)).t == 1  # the worker never saw it


def test_render_quality_high_is_robosuites_own(env: LiberoEnv) -> None:
    """``--render-quality high`` on libero-goal: a worker of its own with robosuite's shadows and
    multisampling (the fast worker's frame of the same init state differs); a fast worker refuses it."""
    fast = env.reset(STOVE, 0).images["agentview"]
    with LiberoEnv(cameras=("agentview",), fast_render=False) as high:
        frame = high.reset(STOVE, 0).images["agentview"]
    assert frame.shape == fast.shape and np.abs(frame.astype(int) - fast.astype(int)).mean() > 1.0
    with pytest.raises(Exception, match="renders fast"):
        env.worker.call("make", task=STOVE, camera_size=128, cameras=["agentview"], fast=False)
    env.task = None  # the next reset makes its task afresh


def test_plate_expert_sweeps_the_cheese_then_pushes(env: LiberoEnv) -> None:
    """Task 5 on init state 3, where the plate rode onto the cream cheese jammed against the stove
    before the expert swept the cheese aside first."""
    episode = run_expert_episode(env, 5, 3)
    assert episode.success and episode.length < 280, episode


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
    code, _, err = run("simulate", "--suite", "libero-goal", "--out", tmp_path / "logs", "-n", "1", "--obs",
                       "image+object-state")  # fmt: skip
    assert code == 2 and "--obs image+object-state is for the tabletop suites" in err, err
    code, _, err = run("simulate", "--suite", "libero-goal", "--out", tmp_path / "logs", "-n", "1", "--noise", "2")
    assert code == 2 and "--noise 2: at most 1 on libero-goal" in err, err
    damaged = tmp_path / "demos" / "turn_on_the_stove_demo.hdf5"  # a task file cut short: refused, kept
    damaged.parent.mkdir()
    damaged.write_bytes(b"\x89HDF\r\n\x1a\n" + bytes(100))
    code, _, err = run("simulate", "--suite", "libero-goal", "--tasks", str(STOVE), "--out", damaged.parent, "-n", "1",
                       "--format", "hdf5")  # fmt: skip
    assert code == 2 and f"{damaged}: cannot read this LIBERO demo file" in err and len(err.splitlines()) == 1, err
    assert damaged.stat().st_size == 108 and not (damaged.parent / "labels.json").exists()


def test_simulate_logs_and_libero_demo_files(tmp_path: Path) -> None:
    """ROS logs with both cameras and no instruction; LIBERO's own <task>_demo.hdf5 layout, read back by
    forgevla's ingest as LIBERO's files are; a re-run resumes; demos from drawn placements, not init states."""
    import h5py

    code, _, err = run("-q", "simulate", "--suite", "libero-goal", "--tasks", str(STOVE), "-n", "1", "--format",
                       "ros2-mcap", "--out", tmp_path / "ros", "-j", "1")  # fmt: skip
    assert code == 0, err
    code, out, err = run("inspect", tmp_path / "ros" / "episode_00000", "--json")
    assert code == 0, err
    topics = {t["name"]: t for t in json.loads(out)[0]["topics"]}
    assert {"/camera/agentview/image_raw/compressed", "/camera/robot0_eye_in_hand/image_raw/compressed",
            "/joint_states", "/eef_pose", "/action", "/eef_state"} <= set(topics)  # fmt: skip
    assert topics["/eef_state"]["type"].endswith("Float32MultiArray")  # LeRobot's 8-D state, the default
    for f in (tmp_path / "ros" / "episode_00000").iterdir():  # the instruction is in labels.json alone
        assert b"turn on the stove" not in f.read_bytes()
    labels = json.loads((tmp_path / "ros" / "labels.json").read_text())["episodes"]
    assert labels[0]["instruction"] == "turn on the stove" and labels[0]["expert_success"]

    demos = tmp_path / "libero"
    args = ("-q", "simulate", "--suite", "libero-goal", "--tasks", f"{STOVE},1", "-n", "3", "--format", "hdf5",
            "--out", demos, "-j", "1", "--json")  # fmt: skip
    code, out, err = run(*args)
    assert code == 0, err
    assert json.loads(out)["episodes_written"] == 3
    stove = demos / "turn_on_the_stove_demo.hdf5"
    assert sorted(p.name for p in demos.iterdir()) == [
        "labels.json", "put_the_bowl_on_the_stove_demo.hdf5", stove.name]  # fmt: skip
    with h5py.File(stove, "r") as f:
        data = f["data"]
        assert json.loads(data.attrs["problem_info"])["language_instruction"] == "turn on the stove"
        assert sorted(data) == ["demo_0", "demo_1"] and data.attrs["num_demos"] == 2
        demo = data["demo_0"]
        n = int(demo.attrs["num_samples"])
        assert demo["obs/agentview_rgb"].shape == (n, 128, 128, 3) and demo["obs/eye_in_hand_rgb"].shape[0] == n
        shapes = {k: demo[k].shape for k in ("actions", "obs/joint_states", "obs/gripper_states", "obs/ee_states",
                                              "robot_states", "dones")}  # fmt: skip
        assert shapes == {"actions": (n, 7), "obs/joint_states": (n, 7), "obs/gripper_states": (n, 2),
                          "obs/ee_states": (n, 6), "robot_states": (n, 9), "dones": (n,)}  # fmt: skip
        assert demo["states"].shape[0] == n and demo["dones"][-1] == 1 and np.abs(demo["actions"][:]).max() <= 1
        # stored as LIBERO stores frames: upside down (the table, bright, at the top)
        first = demo["obs/agentview_rgb"][0]
        assert first[:32].mean() > first[96:].mean()
        assert np.array_equal(demo.attrs["init_state"], demo["states"][0])
        lengths = [int(data[d].attrs["num_samples"]) for d in ("demo_0", "demo_1")]
    assert lengths[0] != lengths[1] or not np.array_equal(  # two demos of one task differ
        h5py.File(stove)["data/demo_0/actions"][:], h5py.File(stove)["data/demo_1/actions"][:]
    )
    # LIBERO's own reader of its dataset files, in its venv: the demo list, lengths, instruction, env args
    reader = (
        "import sys; from libero.libero.utils.dataset_utils import get_dataset_info; "
        "get_dataset_info(sys.argv[1], verbose=False)"
    )
    done = subprocess.run([str(libero_python()), "-c", reader, str(stove)], capture_output=True, text=True,
                          env=worker_env(), timeout=120, check=False)  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    assert "total trajectories: 2" in done.stdout and "language instruction: turn on the stove" in done.stdout
    assert f"total transitions: {sum(lengths)}" in done.stdout and "observation key agentview_rgb" in done.stdout
    code, out, err = run(*args)  # resumes: nothing left to do
    assert code == 0 and json.loads(out)["episodes_skipped"] == 3, err
    code, out, err = run("-q", "ingest", demos, "--out", tmp_path / "ds", "--camera", "agentview_rgb", "--state",
                         "joint_states", "--rotate-180", "-j", "1", "--json")  # fmt: skip
    assert code == 0, err
    code, out, err = run("inspect", tmp_path / "ds", "--json")
    assert code == 0, err
    assert json.loads(out)[0]["tasks"] == {"turn on the stove": 2, "put the bowl on the stove": 1}


def test_demo_files_fold_in_new_parts(tmp_path: Path) -> None:
    """assemble() keeps the demos a task file holds and adds the new parts in demo order, atomically."""
    import h5py

    from forgevla_cli.sim.libero.demos import assemble, file_attrs, part_path, task_file, write_part
    from forgevla_cli.sim.rollout import EpisodeResult, StepLog

    def result(n: int, value: float) -> EpisodeResult:
        img = np.full((128, 128, 3), 10, np.uint8)
        steps = [StepLog(i, np.full(7, value, np.float32), np.zeros(9, np.float32), np.zeros(9, np.float32),
                         np.zeros(3, np.float32), np.array([0, 0, 0, 1], np.float32), None, img,
                         {"robot0_eye_in_hand": img}) for i in range(n)]  # fmt: skip
        return EpisodeResult(0, 0, True, n, 0.0, steps, None, [], [np.zeros(5)] * n)

    target = task_file(tmp_path, "open_the_middle_drawer_of_the_cabinet")
    attrs = file_attrs("open_the_middle_drawer_of_the_cabinet", "open the middle drawer of the cabinet")
    for k in (0, 2):
        write_part(part_path(tmp_path, k), result(3 + k, k / 10), {"index": k})
    assert assemble(target, [("demo_2", part_path(tmp_path, 2)), ("demo_0", part_path(tmp_path, 0))], attrs) == 2
    write_part(part_path(tmp_path, 1), result(4, 0.1), {"index": 1})
    assert assemble(target, [("demo_1", part_path(tmp_path, 1))], attrs) == 3
    with h5py.File(target, "r") as f:
        assert list(f["data"]) == ["demo_0", "demo_1", "demo_2"] and f["data"].attrs["total"] == 3 + 4 + 5
        assert [float(f[f"data/demo_{i}/actions"][0, 0]) for i in range(3)] == pytest.approx([0.0, 0.1, 0.2])
    assert not any(part_path(tmp_path, k).exists() for k in range(3))
    with pytest.raises(ValueError, match="both cameras"):
        bad = result(2, 0.0)
        bad.steps[1].more_frames = {}
        write_part(part_path(tmp_path, 5), bad, {})
    assert not part_path(tmp_path, 5).exists()


def test_checkpoint_rollout_on_libero_goal(tmp_path: Path) -> None:
    """A checkpoint made from a simulated LIBERO seed set (both cameras, the policy seeing the two) drives
    the benchmark's own environment through the worker (frames only when its chunk runs out); one trained
    elsewhere is refused upfront."""
    code, _, err = run("-q", "simulate", "--suite", "libero-goal", "--tasks", str(STOVE), "-n", "1", "--annotated",
                       "--out", tmp_path / "seed", "-j", "1")  # fmt: skip
    assert code == 0, err
    code, out, err = run("inspect", tmp_path / "seed", "--json")
    assert code == 0 and set(json.loads(out)[0]["cameras"]) == {"agentview", "robot0_eye_in_hand"}, (out, err)
    (tmp_path / "tasks.txt").write_text("turn on the stove\nput the bowl on the stove\n")
    ckpt = tmp_path / "global" / "global-0000.pt"
    init = ("-q", "init", "--instructions", tmp_path / "tasks.txt", "--seed-set", tmp_path / "seed", "--out", ckpt,
            "-j", "1", "--pretrain-epochs", "1", "--camera", "agentview", "--camera")  # fmt: skip
    code, _, err = run(*init, "agentview")
    assert code == 2 and "a camera is named twice" in err and not ckpt.exists(), err
    code, _, err = run(*init, "robot0_eye_in_hand")  # the scene and the wrist
    assert code == 0, err
    from forgevla_cli.federated.checkpoint import load_checkpoint

    assert load_checkpoint(ckpt).config["cameras"] == ["agentview", "robot0_eye_in_hand"]
    code, out, err = run("evaluate", ckpt, "--suite", "libero-goal", "--tasks", str(STOVE), "--episodes-per-task",
                         "1", "--json", "--out", tmp_path / "eval.json")  # fmt: skip
    assert code == 0, err
    report = json.loads(out)
    assert report["episodes"] == 1 and report["restarts"] == [], report
    (task,) = report["per_task"]
    assert 1 <= task["mean_length"] <= 300 and task["successes"] in (0, 1)
    code, _, err = run("-q", "simulate", "--suite", "tabletop-reach", "--tasks", "0", "-n", "1", "--annotated",
                       "--out", tmp_path / "reach", "-j", "1")  # fmt: skip
    assert code == 0, err
    (tmp_path / "reach.txt").write_text("touch the red cube\n")
    other = tmp_path / "reach.pt"
    code, _, err = run("-q", "init", "--instructions", tmp_path / "reach.txt", "--seed-set", tmp_path / "reach",
                       "--out", other, "-j", "1", "--pretrain-epochs", "0")  # fmt: skip
    assert code == 0, err
    code, _, err = run("evaluate", other, "--suite", "libero-goal", "--episodes-per-task", "1")
    assert code == 2 and "was not trained on libero-goal's logs" in err, err
