"""The control rows of an experiment on a tiny grid: server-alone (the seed step alone), local-only (each
site alone), FedAvg at forgevla's measured norm ratio, and the data-free twins with and without the warm
start; each seed's rollouts from its own starting conditions."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from forgevla_cli.federated.checkpoint import load_checkpoint
from tests.cli.test_cli import run

GRID = """\
suite = "tabletop-reach"
seed = 7
tasks = [0, 1, 2]
[data]
episodes_per_task = 3
seed_fraction = 0.34
held_out_per_task = 1
[partition]
clients = 2
tasks_per_client = 2
[federation]
rounds = 2
local_epochs = 1
max_steps = 2
batch_size = 8
pretrain_epochs = 1
server_epochs = 1
carry_optimizer = true
[methods]
run = ["server-alone", "local-only", "forgevla", "fedavg-ratio", "forgevla-datafree", "forgevla-datafree-cold"]
[evaluate]
episodes_per_task = 1
ks = [1]
diagnose = false
tsne = false
workers = 1
"""


@pytest.fixture(scope="module")
def grid(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("controls")
    (root / "grid.toml").write_text(GRID)
    code, _, err = run("experiment", root / "grid.toml", "--out", root / "run")
    assert code == 0, err
    return root / "run" / "seed-7"


def _result(grid: Path, name: str) -> dict:
    return json.loads((grid / "methods" / name / "result.json").read_text())


def test_server_alone_is_the_seed_step_alone(grid: Path) -> None:
    r = _result(grid, "server-alone")
    assert r["control"] == "server-alone" and r["server_epochs"] == 1 and len(r["rounds"]) == 2
    assert all(row["task_loss"] > 0 and row["round_step_norm"] > 0 for row in r["rounds"])
    start, final = (load_checkpoint(grid / "methods" / "server-alone" / "global" / f"global-000{i}.pt") for i in (0, 2))
    assert torch.equal(start.bank, final.bank)  # no site uploaded a latent
    assert any(not torch.equal(start.params[k], final.params[k]) for k in start.trainable)
    reports = [
        json.loads((grid / "methods" / "server-alone" / "global" / f"global-000{i}.json").read_text()) for i in (1, 2)
    ]
    assert all(rep["strategy"] == "server-alone" and rep["clients"] == [] for rep in reports)


def test_local_only_is_each_site_alone(grid: Path) -> None:
    r = _result(grid, "local-only")
    partition = json.loads((grid / "partition.json").read_text())
    assert r["control"] == "local-only" and r["sites"] == 2 == len(r["per_site"])
    for site in r["per_site"]:
        assert site["tasks"] == sorted(int(t) for t in partition[site["client"]])
        assert [t["task"] for t in site["per_task"]] == [0, 1, 2]
        own = [t["successes"] / t["episodes"] for t in site["per_task"] if t["task"] in site["tasks"]]
        assert site["own_success_rate"] == pytest.approx(sum(own) / len(own))
        folder = grid / "methods" / "local-only" / "sites-alone" / site["client"]
        report = json.loads((folder / "global" / "global-0001.json").read_text())
        assert [c["client"] for c in report["clients"]] == [site["client"]]  # nobody else's update
    assert r["success_rate"] == pytest.approx(sum(s["success_rate"] for s in r["per_site"]) / 2)
    assert [t["episodes"] for t in r["per_task"]] == [2, 2, 2]  # one rollout per task per site
    assert r["per_task_success"] == [t["successes"] / 2 for t in r["per_task"]]
    # a site's chain moves by its own update only: FedAvg of one update at server lr 1
    folder = grid / "methods" / "local-only" / "sites-alone" / r["per_site"][0]["client"]
    a, b = (load_checkpoint(folder / "global" / f"global-000{i}.pt") for i in (0, 1))
    assert any(not torch.equal(a.params[k], b.params[k]) for k in a.trainable)


def test_fedavg_at_forgevla_ratio(grid: Path) -> None:
    ratios = [row["norm_ratio"] for row in _result(grid, "forgevla")["rounds"]]
    r = _result(grid, "fedavg-ratio")
    assert r["server_lr"] == pytest.approx(sum(ratios) / len(ratios)) and r["server_lr_from"].startswith("forgevla")
    assert not r["cp"] and not r["ag"] and r["base"] == "fedavg"
    # the ratio after the seed step is in every forgevla round beside the aggregation's
    assert all(row["norm_ratio_after_seed_step"] > 0 for row in _result(grid, "forgevla")["rounds"])


def test_data_free_twins(grid: Path) -> None:
    warm, cold = _result(grid, "forgevla-datafree"), _result(grid, "forgevla-datafree-cold")
    assert warm["server_epochs"] == 0 == cold["server_epochs"] and warm["warm_start"] and not cold["warm_start"]
    assert all("norm_ratio_after_seed_step" not in row for row in warm["rounds"])
    init = load_checkpoint(grid / "init" / "global-0000.pt")
    untrained = load_checkpoint(grid / "init-cold" / "global-0000.pt")
    start = load_checkpoint(grid / "methods" / "forgevla-datafree-cold" / "global" / "global-0000.pt")
    assert all(torch.equal(start.params[k], untrained.params[k]) for k in start.trainable)
    assert any(not torch.equal(init.params[k], untrained.params[k]) for k in init.trainable)


def test_each_seed_rolls_out_from_its_own_starting_conditions(grid: Path) -> None:
    ev = json.loads((grid / "methods" / "forgevla" / "eval.json").read_text())
    assert _result(grid, "forgevla")["rollout_seed"] == 7 and ev["seed"] == 7


def test_control_names_are_checked(tmp_path: Path) -> None:
    config = tmp_path / "bad.toml"
    for run_line, message in (
        ('run = ["fedavg-ratio"]', "fedavg-ratio takes forgevla's measured norm ratio"),
        ('run = ["centralized-datafree"]', "unknown method(s) centralized-datafree"),
        ('run = ["local-alone"]', "unknown method(s) local-alone"),
    ):
        config.write_text(GRID.replace(next(x for x in GRID.splitlines() if x.startswith("run = ")), run_line))
        code, _, err = run("experiment", config, "--out", tmp_path / "x")
        assert code == 2 and message in err and len(err.strip().splitlines()) == 1, err
    config.write_text(GRID.replace("workers = 1", 'workers = 1\nrollout_seeds = "fixed"'))
    code, _, err = run("experiment", config, "--out", tmp_path / "x")
    assert code == 2 and "rollout_seeds = 'fixed': one of per-seed, shared" in err


def test_init_states_of_a_libero_grid(tmp_path: Path) -> None:
    """``[evaluate] init_states`` names the LIBERO init states each task's rollouts start from (a tuning
    grid's validation states, disjoint from the reported ones); elsewhere, or misfit, one clear line."""
    from forgevla_cli.errors import UsageError
    from forgevla_cli.experiment.config import load_experiment

    config = tmp_path / "libero.toml"
    base = 'suite = "libero-goal"\n[evaluate]\nepisodes_per_task = 10\nks = [1]\n'
    config.write_text(base + "init_states = [40, 41, 42, 43, 44, 45, 46, 47, 48, 49]\n")
    assert load_experiment(config).init_states == tuple(range(40, 50))
    config.write_text(base)
    assert load_experiment(config).init_states == ()
    for states, message in (
        ("[40, 41]", "2 init states for 10 episodes per task"),
        ("[0, 1, 2, 3, 4, 5, 6, 7, 8, 50]", "each in 0-49"),
        ("[0, 0, 2, 3, 4, 5, 6, 7, 8, 9]", "named twice"),
        ('"40-49"', "init_states = '40-49' should be a list, each an integer"),
    ):
        config.write_text(base + f"init_states = {states}\n")
        with pytest.raises(UsageError, match=message):
            load_experiment(config)
    config.write_text(GRID.replace("workers = 1", "workers = 1\ninit_states = [0]"))
    with pytest.raises(UsageError, match="init states are LIBERO's"):
        load_experiment(config)


def test_state_layout_of_a_grid(tmp_path: Path) -> None:
    """``[data] state`` picks the robot state of a suite's datasets (LIBERO: LeRobot's 8-D by default, the
    16-D proprioception as an option); a folder written before the key existed ran the 16-D one, so it
    resumes under ``state = "proprio"`` and refuses the new default."""
    from forgevla_cli.errors import UsageError
    from forgevla_cli.experiment.config import load_experiment, state_layout
    from forgevla_cli.experiment.runner import check_folder_config

    config = tmp_path / "libero.toml"
    config.write_text('suite = "libero-goal"\n')
    assert state_layout(load_experiment(config)) == "lerobot"
    config.write_text('suite = "libero-goal"\n[data]\nstate = "joints"\n')
    with pytest.raises(UsageError, match="state = 'joints': libero-goal logs lerobot, proprio"):
        load_experiment(config)
    config.write_text('suite = "libero-goal"\n[data]\nstate = "proprio"\n')
    old = load_experiment(config)
    folder = tmp_path / "old"
    check_folder_config(folder, old)
    record = json.loads((folder / "config.json").read_text())
    del record["state"], record["rollout_seeds"]  # keys an older forgevla did not write
    (folder / "config.json").write_text(json.dumps({**record, "rollout_seeds": "per-seed"}))
    check_folder_config(folder, old)  # resumes: it ran the 16-D state
    config.write_text('suite = "libero-goal"\n')
    with pytest.raises(UsageError, match=r"another config \(state\)"):
        check_folder_config(folder, load_experiment(config))


def test_simulated_datasets_hold_the_chosen_state() -> None:
    from forgevla_cli.jobs.simulate import sim_ingest_options

    assert sim_ingest_options("libero-goal").states == ("/eef_state",)
    assert sim_ingest_options("libero-goal", "proprio").states == ("/joint_states:position", "/eef_pose")
    assert sim_ingest_options("tabletop-reach").states == ("/joint_states:position", "/eef_pose")
