"""The experiment driver on a tiny grid: killed mid-run, a re-run continues and gives what an uninterrupted
run gives; a changed config is refused; two runs on one folder at once are refused."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from forgevla_cli.fsutil import hash_files
from tests.cli.test_cli import run

TINY = """\
suite = "tabletop-reach"
seed = 3
tasks = [0, 1]
[data]
episodes_per_task = 2
seed_fraction = 0.5
held_out_per_task = 1
[partition]
clients = 2
tasks_per_client = 1
[federation]
rounds = 3
local_epochs = 1
max_steps = 2
batch_size = 8
[methods]
run = ["centralized", "fedavg", "forgevla"]
[evaluate]
rollouts = {rollouts}
episodes_per_task = 1
ks = [1]
tsne = false
workers = 1
"""


def start(config: Path, out: Path) -> subprocess.Popen[str]:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.Popen([sys.executable, "-m", "forgevla_cli", "-q", "experiment", str(config), "--out", str(out)],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip


def wait_for(path: Path, proc: subprocess.Popen[str], timeout: float = 300) -> None:
    end = time.monotonic() + timeout
    while not path.exists():
        assert proc.poll() is None, proc.communicate()[1]
        assert time.monotonic() < end, f"{path} did not appear"
        time.sleep(0.02)


def checkpoints(out: Path) -> dict[str, str]:
    return {
        str(p.relative_to(out)): hash_files([p], with_names=False) for p in sorted(out.glob("methods/*/global/*.pt"))
    }


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("exp")
    (root / "tiny.toml").write_text(TINY.format(rollouts="true"))
    code, out, err = run("experiment", root / "tiny.toml", "--out", root / "run")
    assert code == 0, err
    assert "## Ablation (Table 5)" in out
    return root


def test_results_of_a_run(uninterrupted: Path) -> None:
    out = uninterrupted / "run"
    results = json.loads((out / "results.json").read_text())
    assert list(results["methods"]) == ["centralized", "fedavg", "forgevla"]
    for name, r in results["methods"].items():
        assert 0.0 <= r["success_rate"] <= 1.0 and set(r["pass_at_k"]) == {"1"}, name
        assert r["action_error"] > 0 and r["margin"] > 0 and len(r["rounds"]) == 3
        assert (out / "methods" / name / "global" / "global-0003.pt").is_file()
        assert (out / "methods" / name / "diagnose" / "distances.png").is_file()
    assert results["methods"]["forgevla"]["cp"] and results["methods"]["forgevla"]["ag"]
    assert not results["methods"]["fedavg"]["cp"] and not results["methods"]["fedavg"]["ag"]
    partition = json.loads((out / "partition.json").read_text())
    assert partition == {"client-00": {"0": 1}, "client-01": {"1": 1}}
    for plot in ("success.png", "loss.png", "margin.png", "action-error.png"):
        assert (out / "plots" / plot).is_file()
    assert "| forgevla |" in (out / "RESULTS.md").read_text()


def test_killed_run_continues(uninterrupted: Path, tmp_path: Path) -> None:
    config = tmp_path / "tiny.toml"
    config.write_text(TINY.format(rollouts="true"))
    out = tmp_path / "run"
    shutil.copytree(uninterrupted / "run" / "data", out / "data")  # the same simulated data, without re-simulating
    proc = start(config, out)
    marker = out / "methods" / "fedavg" / "global" / "global-0001.pt"
    try:
        wait_for(marker, proc)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait(timeout=60)
    assert not (out / "results.json").exists(), "the run ended before it was killed"
    kept = checkpoints(out)
    # another run on the folder while one holds it is refused
    proc = start(config, out)
    try:
        wait_for(out / "methods" / "fedavg" / "global" / "global-0002.pt", proc)
        code, _, err = run("experiment", config, "--out", out)
        assert code == 2 and "holds its lock; refused" in err
    finally:
        assert proc.wait(timeout=300) == 0, proc.communicate()[1]
    done = checkpoints(out)
    assert all(done[k] == v for k, v in kept.items())  # nothing done before the kill was redone differently
    assert done == checkpoints(uninterrupted / "run")  # and the result is the uninterrupted run's
    ours = json.loads((out / "results.json").read_text())["methods"]
    theirs = json.loads((uninterrupted / "run" / "results.json").read_text())["methods"]
    for name in theirs:
        assert ours[name]["action_error"] == pytest.approx(theirs[name]["action_error"], abs=1e-6)
        assert ours[name]["success_rate"] == theirs[name]["success_rate"]


def test_config_errors(uninterrupted: Path, tmp_path: Path) -> None:
    other = tmp_path / "other.toml"
    other.write_text(TINY.format(rollouts="true").replace("rounds = 3", "rounds = 4"))
    code, _, err = run("experiment", other, "--out", uninterrupted / "run")
    assert code == 2 and "another config (rounds)" in err
    bad = tmp_path / "bad.toml"
    bad.write_text(TINY.format(rollouts="true").replace("[partition]", "[partition]\nclient = 3"))
    code, _, err = run("experiment", bad, "--out", tmp_path / "x")
    assert code == 2 and "unknown key 'client' in [partition]" in err and not (tmp_path / "x").exists()
    bad.write_text('suite = "tabletop-reach"\n[federation]\nrounds = "ten"\n')
    code, _, err = run("experiment", bad, "--out", tmp_path / "x")
    assert code == 2 and "rounds = 'ten' should be an integer" in err
    bad.write_text('suite = "tabletop-reach"\n[methods]\nrun = ["fedsgd"]\n')
    code, _, err = run("experiment", bad, "--out", tmp_path / "x")
    assert code == 2 and "unknown method(s) fedsgd" in err


LEVER_KEYS = """\
pretrain_epochs = 1
carry_optimizer = true
lr_schedule = "cosine"
round_decay = 0.9
server_opt = "fedavgm"
server_lr = 0.5"""
LEVERS = (
    TINY.format(rollouts="false")
    .replace("batch_size = 8", "batch_size = 8\n" + LEVER_KEYS)
    .replace('run = ["centralized", "fedavg", "forgevla"]', 'run = ["fedadam", "forgevla"]')
    .replace("tsne = false", "tsne = false\ndiagnose = false")
)


def test_levers_and_server_optimisers_resume_exactly(uninterrupted: Path, tmp_path: Path) -> None:
    """A warm start, carried site optimisers and server moments: a killed run resumes to the same bytes."""
    config = tmp_path / "levers.toml"
    config.write_text(LEVERS)
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    for out in (whole, cut):
        shutil.copytree(uninterrupted / "run" / "data", out / "data")
    code, _, err = run("experiment", config, "--out", whole)
    assert code == 0, err
    proc = start(config, cut)
    try:
        wait_for(cut / "methods" / "fedadam" / "global" / "global-0002.pt", proc)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait(timeout=60)
    code, _, err = run("experiment", config, "--out", cut)
    assert code == 0, err
    assert checkpoints(cut) == checkpoints(whole)
    from forgevla_cli.federated.checkpoint import load_checkpoint

    assert "pretrain" in load_checkpoint(whole / "init" / "global-0000.pt")
    final = load_checkpoint(whole / "methods" / "fedadam" / "global" / "global-0003.pt")
    assert final["server_state"]["optimizer"] == "fedadam" and final["server_state"]["step"] == 3
    assert load_checkpoint(whole / "methods" / "forgevla" / "global" / "global-0003.pt")["server_state"][
        "optimizer"
    ] == ("fedavgm")
    assert (whole / "methods" / "forgevla" / "sites" / "client-00.optimizer.pt").is_file()
    rounds = json.loads((whole / "results.json").read_text())["methods"]["forgevla"]["rounds"]
    assert all(r["norm_ratio"] > 0 and "mean_pairwise_cosine" in r and r["server_step_norm"] > 0 for r in rounds)
    assert (whole / "plots" / "norm-ratio.png").is_file()


def test_server_lr_sweep_rows(tmp_path: Path) -> None:
    """``server_lrs`` adds one row per learning rate of a method; bad sweeps are one clear error."""
    from forgevla_cli.experiment.config import load_experiment
    from forgevla_cli.experiment.report import step_sizes

    config = tmp_path / "sweep.toml"
    config.write_text(TINY.format(rollouts="false").replace(
        'run = ["centralized", "fedavg", "forgevla"]',
        'run = ["centralized", "fedavg"]\nserver_lrs = { fedavg = [3, 0.5], fedavgm = [1] }',
    ))  # fmt: skip
    grid = load_experiment(config).grid()
    assert [(m.name, m.server_opt, m.server_lr, m.base) for m in grid] == [
        ("centralized", "sgd", None, ""),
        ("fedavg", "sgd", None, ""),
        ("fedavg-lr3", "sgd", 3.0, "fedavg"),
        ("fedavg-lr0.5", "sgd", 0.5, "fedavg"),
        ("fedavgm-lr1", "fedavgm", 1.0, "fedavgm"),
    ]
    for sweep, message in (
        ("{ fedprox = [2] }", "server_lrs.fedprox: not a method with a server lr"),
        ("{ fedavg = [2, nan] }", "server_lrs.fedavg = [2, nan] should be a list of distinct finite numbers > 0"),
        ("{ fedavg = [0] }", "should be a list of distinct finite numbers > 0"),
        ("{ fedavg = [2, 2] }", "distinct"),
        ("[2, 3]", "server_lrs should be a table"),
    ):
        config.write_text(TINY.format(rollouts="false").replace('run = ["centralized", "fedavg", "forgevla"]',
                                                                f"run = []\nserver_lrs = {sweep}"))  # fmt: skip
        code, _, err = run("experiment", config, "--out", tmp_path / "x")
        assert code == 2 and message in err, err
    # the best row of each swept method, and each row's share of centralized's success
    rounds = [{"round": 1, "norm_ratio": 2.0, "server_step_norm": 0.1}]
    results = {
        "centralized": {"centralized": True, "success_rate": 0.8, "action_error": 0.1, "rounds": []},
        "fedavg": {"base": "fedavg", "server_opt": "sgd", "server_lr": None, "success_rate": 0.2,
                   "action_error": 0.2, "rounds": rounds},
        "fedavg-lr3": {"base": "fedavg", "server_opt": "sgd", "server_lr": 3.0, "success_rate": 0.6,
                       "action_error": 0.2, "rounds": rounds},
    }  # fmt: skip
    steps = step_sizes(results)
    assert steps["best"] == {"fedavg": "fedavg-lr3"}
    assert steps["of_centralized"] == pytest.approx({"fedavg": 0.25, "fedavg-lr3": 0.75})
    assert steps["rows"]["fedavg-lr3"]["norm_ratio"] == 2.0
