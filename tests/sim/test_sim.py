"""Simulation end to end on short episodes: formats round-trip through ingest, labels stay out of the
logs, experts succeed, evaluation reports, bad input fails cleanly."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from forgevla_cli.dataset import open_dataset
from forgevla_cli.errors import SimulatorError, UsageError
from forgevla_cli.federated.checkpoint import fresh_checkpoint, load_checkpoint, save_checkpoint
from forgevla_cli.jobs.evaluate import EvalOptions, evaluate, evaluate_offline
from forgevla_cli.jobs.ingest import ingest
from forgevla_cli.jobs.simulate import SimulateOptions, sim_ingest_options, simulate
from forgevla_cli.logs.episode import ExtractOptions
from forgevla_cli.models.backbones import parse_backbone
from forgevla_cli.models.policy import policy_config
from forgevla_cli.sim.suites import get_suite
from tests.cli.test_cli import run

SUITE = "tabletop-reach"


def _sim(out: Path, fmt: str = "ros2-mcap", episodes: int = 2, tasks: tuple[int, ...] = (0, 7), **kw: object):
    return simulate(SimulateOptions(SUITE, tasks, episodes, out, fmt=fmt, **kw), workers=1)  # type: ignore[arg-type]


@pytest.mark.parametrize("fmt", ["ros2-mcap", "ros2-sqlite3", "ros1", "hdf5"])
def test_every_format_reads_back_through_ingest(tmp_path: Path, fmt: str) -> None:
    report = _sim(tmp_path / "logs", fmt)
    summary = report.to_dict()
    assert summary["episodes_written"] == 2 and summary["expert_success_rate"] == 1.0
    labels = json.loads((tmp_path / "logs" / "labels.json").read_text())
    assert [e["task"] for e in labels["episodes"]] == [0, 7]
    assert labels["episodes"][1]["instruction"] == "touch the blue ball"
    # complete logs under their final names only (rosbag2 names its storage file after the folder)
    assert not [p for p in (tmp_path / "logs").rglob(".*")]
    if fmt.startswith("ros2"):
        suffix = ".db3" if fmt == "ros2-sqlite3" else ".mcap"
        assert (tmp_path / "logs" / "episode_00001" / f"episode_00001{suffix}").is_file()
    # no instruction anywhere in the logs
    for path in (tmp_path / "logs").rglob("*"):
        if path.is_file() and path.name != "labels.json":
            data = path.read_bytes()
            assert b"touch the" not in data and b"red cube" not in data and b"blue ball" not in data
    if fmt == "hdf5":
        options = ExtractOptions(
            cameras=("taskview_rgb:taskview",), states=("joint_states", "gripper_states", "ee_pos", "ee_ori")
        )
    else:
        options = sim_ingest_options(SUITE)
    code, out, err = run("inspect", tmp_path / "logs", "--json")
    assert code == 0, err
    reports = json.loads(out)
    assert len(reports) == 2
    ingested = ingest([tmp_path / "logs"], tmp_path / "ds", options)
    assert ingested.to_dict()["files_ok"] == 2
    ds = open_dataset(tmp_path / "ds")
    lengths = [e["length"] for e in labels["episodes"]]
    assert [r["length"] for r in ds.rows] == lengths  # one sample per control step
    ep = ds.episode(0)
    assert ep.images["taskview"].shape == (lengths[0], 128, 128, 3)
    assert ep.states is not None and ep.states.shape == (lengths[0], 16)
    assert ep.actions.shape == (lengths[0], 7) and np.all(np.abs(ep.actions) <= 1.0)


def test_annotated_seed_set_and_determinism(tmp_path: Path) -> None:
    _sim(tmp_path / "a", annotated=True, seed=3)
    _sim(tmp_path / "b", annotated=True, seed=3)
    a, b = open_dataset(tmp_path / "a"), open_dataset(tmp_path / "b")
    assert [r["task"] for r in a.rows] == ["touch the red cube", "touch the blue ball"]
    assert a.instructions == ["touch the red cube", "touch the blue ball"]
    for x, y in zip(a.episodes(), b.episodes(), strict=True):
        assert np.array_equal(x.actions, y.actions) and np.array_equal(x.states, y.states)
    again = _sim(tmp_path / "a", annotated=True, seed=3)
    assert [e.status for e in again.episodes] == ["skipped", "skipped"]


def test_interrupt_keeps_finished_episodes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import forgevla_cli.jobs.simulate as sim_job

    real = sim_job._episode
    calls = {"n": 0}

    def interrupted(*args: object) -> object:
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(*args)  # type: ignore[arg-type]

    monkeypatch.setattr(sim_job, "_episode", interrupted)
    with pytest.raises(KeyboardInterrupt):
        _sim(tmp_path / "logs", episodes=4)
    labels = json.loads((tmp_path / "logs" / "labels.json").read_text())
    assert [e["log"] for e in labels["episodes"]] == ["episode_00000", "episode_00001"]
    monkeypatch.setattr(sim_job, "_episode", real)
    report = _sim(tmp_path / "logs", episodes=4)
    assert [e.status for e in report.episodes] == ["skipped", "skipped", "ok", "ok"]
    assert sorted(p.name for p in (tmp_path / "logs").iterdir()) == [
        "episode_00000",
        "episode_00001",
        "episode_00002",
        "episode_00003",
        "labels.json",
    ]


def _crash_on_step(monkeypatch: pytest.MonkeyPatch, env: object, n: int) -> None:
    """Make the simulator raise on its n-th step, as MuJoCo does on an unstable state."""
    real_step = env.step  # type: ignore[attr-defined]
    calls = {"n": 0}

    def flaky(action: np.ndarray) -> object:
        calls["n"] += 1
        if calls["n"] == n:
            raise RuntimeError("mjWARN_BADQACC: simulation unstable")
        return real_step(action)

    monkeypatch.setattr(env, "step", flaky)


def test_simulator_crash_fails_one_episode(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import forgevla_cli.jobs.simulate as sim_job

    _crash_on_step(monkeypatch, sim_job._env(SUITE), 3)
    report = _sim(tmp_path / "logs", episodes=2)
    first, second = report.episodes
    assert first.status == "failed" and "simulation unstable" in (first.error or "")
    assert second.status == "ok" and second.success


def test_expert_scores_through_the_evaluation_path(tmp_path: Path) -> None:
    report = evaluate("expert", EvalOptions(SUITE, (2, 9), 3, ks=(1, 2)), workers=1)
    assert report["success_rate"] == 1.0 and report["pass_at_k"] == {"1": 1.0, "2": 1.0}
    assert [t["episodes"] for t in report["per_task"]] == [3, 3]
    assert report["per_task"][1]["instruction"] == "touch the purple ball"


def test_goal_suite_expert_and_logs(tmp_path: Path) -> None:
    import forgevla_cli.jobs.evaluate as eval_job
    import forgevla_cli.jobs.simulate as sim_job

    eval_job._CACHE.clear()
    report = evaluate("expert", EvalOptions("tabletop-goal", (0, 15), 1), workers=1)
    assert report["success_rate"] == 1.0
    assert [t["instruction"] for t in report["per_task"]] == [
        "put the red block on the orange pad",
        "put the yellow block on the cyan pad",
    ]
    sim_job._ENV = None
    out = simulate(
        SimulateOptions("tabletop-goal", (6,), 1, tmp_path / "logs", fmt="ros1", object_state=True), workers=1
    )
    assert out.to_dict()["expert_success_rate"] == 1.0
    _code, text, _ = run("inspect", tmp_path / "logs", "--json")
    topics = {t["name"]: t for t in json.loads(text)[0]["topics"]}
    assert "/sim/object_state" in topics and topics["/camera/taskview/image_raw/compressed"]["width"] == 128
    sim_job._ENV = None
    eval_job._CACHE.clear()


def _random_checkpoint(path: Path, action_dim: int = 7, cameras: tuple[str, ...] = ("taskview",)) -> Path:
    suite = get_suite(SUITE)
    backbone = {**parse_backbone("compact"), "dim": 32, "layers": 1, "heads": 2}
    config = policy_config(backbone, 16, action_dim, cameras, chunk=4, decoder_hidden=16)
    norm = {
        "state_mean": [0.0] * 16,
        "state_std": [1.0] * 16,
        "action_mean": [0.0] * action_dim,
        "action_std": [0.1] * action_dim,
    }
    save_checkpoint(path, fresh_checkpoint([t.instruction for t in suite.tasks], config, norm, seed=0))
    return path


def test_evaluate_a_tiny_random_policy(tmp_path: Path) -> None:
    ckpt = _random_checkpoint(tmp_path / "global-0000.pt")
    code, out, err = run(
        "evaluate",
        ckpt,
        "--suite",
        SUITE,
        "--tasks",
        "0,1",
        "-n",
        "2",
        "--out",
        tmp_path / "eval.json",
        "--video",
        tmp_path / "videos",
        "-j",
        "1",
        "--json",
    )
    assert code == 0, err
    report = json.loads(out)
    assert json.loads((tmp_path / "eval.json").read_text()) == report
    assert set(report) >= {"success_rate", "pass_at_k", "per_task", "wall_s"}
    assert 0.0 <= report["success_rate"] <= 1.0 and report["episodes"] == 4
    assert [t["instruction"] for t in report["per_task"]] == ["touch the red cube", "touch the green cube"]
    video = cv2.VideoCapture(str(tmp_path / "videos" / "task_00.mp4"))
    assert int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == report["per_task"][0]["lengths"][0]
    offline = evaluate_offline(ckpt, Path(__file__).resolve().parents[2] / "samples" / "seed")
    assert len(offline["mse_per_dim"]) == 7 and offline["predictions"] > 0 and offline["mse"] > 0


def test_bad_inputs_are_one_line(tmp_path: Path) -> None:
    code, _, err = run("simulate", "--suite", "nope", "--episodes", "1", "--out", tmp_path / "x")
    known = "libero-goal, tabletop-goal, tabletop-goal-shuffled, tabletop-reach, tabletop-reach-shuffled"
    assert code == 2 and err.strip() == f"ERROR: unknown suite 'nope' (known: {known})"
    code, _, err = run("simulate", "--suite", SUITE, "--tasks", "3,12", "--episodes", "1", "--out", tmp_path / "x")
    assert code == 2 and err.strip() == "ERROR: suite tabletop-reach has no task 12 (tasks 0-9)"
    (tmp_path / "file").write_text("")
    code, _, err = run("simulate", "--suite", SUITE, "--episodes", "1", "--out", tmp_path / "file" / "logs")
    assert code == 2 and err.startswith(f"ERROR: {tmp_path / 'file' / 'logs'}: cannot write here")
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint")
    code, _, err = run("evaluate", garbage, "--suite", SUITE)
    assert code == 1 and err.startswith(f"ERROR: {garbage}: not a torch file, not a forgevla global checkpoint")
    other = tmp_path / "other.pt"
    torch.save({"format": {"name": "forgevla-update", "version": 1}}, other)
    code, _, err = run("evaluate", other, "--suite", SUITE)
    assert code == 1 and err.strip() == f"ERROR: {other}: is a 'forgevla-update' file, not a forgevla global checkpoint"
    wrong = _random_checkpoint(tmp_path / "wrong.pt", action_dim=6)
    code, _, err = run("evaluate", wrong, "--suite", SUITE)
    assert code == 2 and "action space (6-D) is not suite tabletop-reach's (7-D)" in err
    two = _random_checkpoint(tmp_path / "two.pt", cameras=("taskview", "wrist"))
    code, _, err = run("evaluate", two, "--suite", SUITE)
    assert code == 2 and "sees cameras taskview, wrist; suite tabletop-reach renders one" in err, err


def test_suites_lists_tasks() -> None:
    _code, out, _ = run("suites", "--json")
    suites = {s["name"]: s for s in json.loads(out)}
    for suite in suites.values():
        assert len(suite["tasks"]) >= 10
        assert len({t["instruction"] for t in suite["tasks"]}) == len(suite["tasks"])
    assert all(t["horizon"] < 80 for t in suites[SUITE]["tasks"])
    assert len(suites["tabletop-goal"]["tasks"]) == 16


def test_a_simulator_crash_stops_the_evaluation(monkeypatch: pytest.MonkeyPatch) -> None:
    """A lost episode is never scored as the policy's failure: the evaluation stops, naming the episode."""
    import forgevla_cli.jobs.evaluate as eval_job

    eval_job._CACHE.clear()
    env = get_suite(SUITE).make_env()
    _crash_on_step(monkeypatch, env, 2)
    eval_job._CACHE.update(env=env, env_key=(SUITE, "fast"))  # the worker's simulator, for this suite
    seed = eval_job.episode_seed(EvalOptions(SUITE, (4,), 3), 4, 0)
    with pytest.raises(SimulatorError, match=rf"tabletop-reach: task 4 episode 0 \(seed {seed}\): the simulator "
                       r"failed: RuntimeError: mjWARN_BADQACC: simulation unstable"):  # fmt: skip
        evaluate("expert", EvalOptions(SUITE, (4,), 3, ks=(1,)), workers=1)
    assert "env_key" not in eval_job._CACHE  # the next evaluation builds a new simulator
    eval_job._CACHE.clear()


def test_a_non_finite_action_is_stopped_at_its_step() -> None:
    """Any policy (here the expert, its action at step 5 made NaN): the step named, the simulator untouched."""
    from forgevla_cli.sim.experts import expert_for
    from forgevla_cli.sim.rollout import ActionError, run_episode

    class Faulty:
        def __init__(self) -> None:
            self.expert = expert_for(SUITE)
            self.needs_images = self.expert.needs_images
            self.needs_object_state = self.expert.needs_object_state

        def reset(self, task: object, rng: np.random.Generator) -> None:
            self.expert.reset(task, rng)  # type: ignore[arg-type]

        def act(self, obs: object) -> np.ndarray:
            chunk = np.asarray(self.expert.act(obs), dtype=np.float32)  # type: ignore[arg-type]
            return np.full_like(chunk, np.nan) if obs.step == 5 else chunk  # type: ignore[attr-defined]

    suite = get_suite(SUITE)
    env = suite.make_env()
    task = suite.task(0)
    with pytest.raises(ActionError, match=r"step 5: the policy's action holds NaN or infinity \(\[nan, "):
        run_episode(env, suite, task, 3, Faulty())
    assert env.timestep == 5 and np.isfinite(env.sim.data.qpos).all()  # steps 0-4 ran, step 5 never did
    with pytest.raises(ActionError, match=r"step 0: the policy returned actions of shape \(3,\), not k x 7"):
        run_episode(env, suite, task, 3, type("Short", (Faulty,), {"act": lambda self, obs: np.zeros(3)})())


def test_one_process_evaluating_two_checkpoints_rolls_out_each(tmp_path: Path) -> None:
    """Inline evaluation (one worker) caches the policy per checkpoint file, not once per process."""
    first = _random_checkpoint(tmp_path / "a" / "global-0000.pt")
    other = tmp_path / "b" / "global-0000.pt"
    ckpt = load_checkpoint(first)
    unknown = tuple(f"do task {i}" for i in range(len(ckpt.instructions)))  # knows no suite task
    save_checkpoint(other, replace(ckpt, instructions=unknown))
    options = EvalOptions(SUITE, (0,), 1)
    assert evaluate(str(first), options, 1)["episodes"] == 1
    with pytest.raises(UsageError, match="does not know the instruction"):
        evaluate(str(other), options, 1)
