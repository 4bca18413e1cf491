"""The experiment driver on a tiny grid over two seeds: killed mid-run, a re-run continues and gives what
an uninterrupted run gives; a changed config is refused; two runs on one folder at once are refused; the
report is written again from results.json alone."""

from __future__ import annotations

import json
import math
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
seeds = [3, 4]
vary = "training"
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
        str(p.relative_to(out)): hash_files([p], with_names=False)
        for p in sorted([*out.glob("methods/*/global/*.pt"), *out.glob("seed-*/methods/*/global/*.pt")])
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
    assert results["seeds"] == [3, 4] and results["vary"] == "training"
    assert list(results["methods"]) == ["centralized", "fedavg", "forgevla"]
    for name, r in results["methods"].items():
        assert 0.0 <= r["success_rate"] <= 1.0 and set(r["pass_at_k"]) == {"1"}, name
        lo, hi = r["success_ci"]
        assert lo <= r["success_rate"] <= hi and r["seeds"] == [3, 4]
        assert r["action_error"] > 0 and r["margin"] > 0 and len(r["rounds"]) == 3
        lo, hi = r["action_error_ci"]
        assert lo < r["action_error"] < hi  # two seeds that trained differently
        for seed in (3, 4):
            mine = results["per_seed"][str(seed)][name]
            assert [t["episodes"] for t in mine["per_task"]] == [1, 1]
            assert (out / f"seed-{seed}" / "methods" / name / "global" / "global-0003.pt").is_file()
            assert (out / f"seed-{seed}" / "methods" / name / "diagnose" / "distances.png").is_file()
    assert results["methods"]["forgevla"]["cp"] and results["methods"]["forgevla"]["ag"]
    assert not results["methods"]["fedavg"]["cp"] and not results["methods"]["fedavg"]["ag"]
    # vary = "training": one data set and one round-0 model, in the first seed's folder, for both seeds
    assert not (out / "seed-4" / "data").exists() and not (out / "seed-4" / "init").exists()
    assert json.loads((out / "seed-4" / "config.json").read_text())["data_seed"] == 3
    start = checkpoints(out)
    assert start["seed-3/methods/fedavg/global/global-0000.pt"] == start["seed-4/methods/fedavg/global/global-0000.pt"]
    assert start["seed-3/methods/fedavg/global/global-0003.pt"] != start["seed-4/methods/fedavg/global/global-0003.pt"]
    partition = json.loads((out / "seed-3" / "partition.json").read_text())
    assert partition == {"client-00": {"0": 1}, "client-01": {"1": 1}}
    for plot in ("success.png", "loss.png", "margin.png", "action-error.png"):
        assert (out / "plots" / plot).is_file() and (out / "seed-4" / "plots" / plot).is_file()
    text = (out / "RESULTS.md").read_text()
    assert "| forgevla |" in text and "## Per seed" in text and "Seeds: 3, 4 (2)" in text
    assert "Wall time: " in text and " cores (" in text
    verdicts = {c["verdict"] for c in results["claims"]}
    assert verdicts and verdicts <= {"holds", "does not hold", "not resolved at 95%"}
    assert all(f"**{c['verdict']}**" in text for c in results["claims"])
    assert results["run"]["wall_s"] > 0 and results["run"]["machine"]["cores"] >= 1
    assert json.loads((out / "seed-3" / "results.json").read_text())["seeds"] == [3]


def test_report_from_results_alone(uninterrupted: Path, tmp_path: Path) -> None:
    """`experiment report` rewrites RESULTS.md from results.json alone, to the same bytes; several
    folders make one markdown with a section each."""
    for name in ("run", "seed-3"):
        folder = tmp_path / name
        folder.mkdir()
        src = uninterrupted / "run" / ("results.json" if name == "run" else "seed-3/results.json")
        shutil.copy(src, folder / "results.json")
    code, out, err = run("experiment", "report", tmp_path / "run")
    assert code == 0, err
    written = (uninterrupted / "run" / "RESULTS.md").read_text()
    assert (tmp_path / "run" / "RESULTS.md").read_text() == written and out == written
    code, _, err = run("experiment", "report", tmp_path / "run", tmp_path / "seed-3", "--out", tmp_path / "all.md")
    assert code == 0, err
    combined = (tmp_path / "all.md").read_text()
    assert "## `run`: `tabletop-reach`" in combined and "## `seed-3`: `tabletop-reach`" in combined
    assert "### Claims" in combined and "Seeds: 3 (1)" in combined
    # the line names the folders as given, so it pastes back; a blank line before the first section
    assert f"report {tmp_path / 'run'} {tmp_path / 'seed-3'}` from each folder's results.json.\n\n## " in combined
    again = (tmp_path / "seed-3" / "RESULTS.md").read_text()
    assert again == (uninterrupted / "run" / "seed-3" / "RESULTS.md").read_text()
    (tmp_path / "bad.json").write_text("{}")
    code, _, err = run("experiment", "report", tmp_path / "bad.json")
    assert code == 1 and "not an experiment's results.json" in err


def test_one_seed_per_process(uninterrupted: Path, tmp_path: Path) -> None:
    """--seed N runs that seed alone in OUT/seed-N/ (as a process beside the others would), leaves the
    grid's report alone, and gives what the grid's own run gives; the grid's command then reports, its
    wall time including that process's."""
    config = tmp_path / "tiny.toml"
    config.write_text(TINY.format(rollouts="true"))
    out = tmp_path / "run"
    shutil.copytree(uninterrupted / "run", out)
    shutil.rmtree(out / "seed-4" / "methods" / "fedavg")
    report = (out / "results.json").read_bytes()
    code, text, err = run("experiment", config, "--out", out, "--seed", "4", "--only", "fedavg")
    assert code == 0, err
    assert "Seeds: 4 (1)" in text and (out / "results.json").read_bytes() == report
    assert checkpoints(out) == checkpoints(uninterrupted / "run")
    code, _, err = run("experiment", config, "--out", out)
    assert code == 0, err
    ours = json.loads((out / "results.json").read_text())
    theirs = json.loads((uninterrupted / "run" / "results.json").read_text())

    def timeless(methods: dict[str, dict[str, object]]) -> dict[str, dict[str, object]]:
        return {name: {k: v for k, v in r.items() if k != "train_s"} for name, r in methods.items()}

    assert timeless(ours["methods"]) == timeless(theirs["methods"]) and ours["claims"] == theirs["claims"]
    assert ours["run"]["seeds_wall_s"] > theirs["run"]["seeds_wall_s"] > 0
    assert "summed over its seeds' own logs" in (out / "RESULTS.md").read_text()
    code, _, err = run("experiment", config, "--out", out, "--seed", "5")
    assert code == 2 and "--seed 5: not among the config's seeds (3, 4)" in err
    # vary = "training": the second seed alone waits for the first's data, never writes it beside it
    code, _, err = run("experiment", config, "--out", tmp_path / "fresh", "--seed", "4")
    assert code == 2 and "reads seed-3's data and round-0 model" in err
    assert not (tmp_path / "fresh" / "seed-3").exists()


def test_killed_run_continues(uninterrupted: Path, tmp_path: Path) -> None:
    """Killed in its second seed, a re-run continues there (the first seed's folder is reused as it is)."""
    config = tmp_path / "tiny.toml"
    config.write_text(TINY.format(rollouts="true"))
    out = tmp_path / "run"
    shutil.copytree(uninterrupted / "run" / "seed-3", out / "seed-3")  # the first seed, done
    proc = start(config, out)
    marker = out / "seed-4" / "methods" / "fedavg" / "global" / "global-0001.pt"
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
        wait_for(out / "seed-4" / "methods" / "fedavg" / "global" / "global-0002.pt", proc)
        code, _, err = run("experiment", config, "--out", out)
        assert code == 2 and "holds its lock; refused" in err
    finally:
        assert proc.wait(timeout=300) == 0, proc.communicate()[1]
    done = checkpoints(out)
    assert all(done[k] == v for k, v in kept.items())  # nothing done before the kill was redone differently
    assert done == checkpoints(uninterrupted / "run")  # and the result is the uninterrupted run's
    ours = json.loads((out / "results.json").read_text())
    theirs = json.loads((uninterrupted / "run" / "results.json").read_text())
    for seed in ("3", "4"):
        for name, r in theirs["per_seed"][seed].items():
            assert ours["per_seed"][seed][name]["action_error"] == pytest.approx(r["action_error"], abs=1e-6)
            assert ours["per_seed"][seed][name]["per_task"] == r["per_task"]
    assert [c["verdict"] for c in ours["claims"]] == [c["verdict"] for c in theirs["claims"]]
    assert ours["run"]["invocations"] == 2


def test_single_seed_folder_of_an_older_version(uninterrupted: Path, tmp_path: Path) -> None:
    """A folder laid out as before seeds (one grid in OUT itself) resumes for its one seed (everything
    done: nothing retrained) and gets the new report; asked for more seeds, it says how to move it."""
    old = tmp_path / "old"
    shutil.copytree(uninterrupted / "run" / "seed-3", old)
    cfg = json.loads((old / "config.json").read_text())
    older = {k: v for k, v in cfg.items() if k not in ("seeds", "vary", "data_seed")}  # keys it did not know
    (old / "config.json").write_text(json.dumps(older))
    single = tmp_path / "single.toml"
    single.write_text(TINY.format(rollouts="true").replace('seeds = [3, 4]\nvary = "training"', "seed = 3"))
    before = checkpoints(old)
    code, _, err = run("experiment", single, "--out", old)
    assert code == 0, err
    assert checkpoints(old) == before and json.loads((old / "results.json").read_text())["seeds"] == [3]
    assert not list(old.glob("seed-*"))
    two = tmp_path / "two.toml"
    two.write_text(TINY.format(rollouts="true"))
    code, _, err = run("experiment", two, "--out", old)
    assert code == 2 and f"move what it holds into {old / 'seed-3'}/" in err


def test_finished_run_without_its_data(uninterrupted: Path, tmp_path: Path) -> None:
    """A finished grid whose gitignored data and round-0 model are gone (a fresh checkout of the committed
    results) re-reports without simulating or training anything again."""
    config = tmp_path / "tiny.toml"
    config.write_text(TINY.format(rollouts="true"))
    out = tmp_path / "run"
    shutil.copytree(uninterrupted / "run", out)
    for gone in ("data", "init"):
        shutil.rmtree(out / "seed-3" / gone)
    before = checkpoints(out)
    code, _, err = run("experiment", config, "--out", out)
    assert code == 0, err
    assert not (out / "seed-3" / "data").exists() and not (out / "seed-3" / "init").exists()
    assert checkpoints(out) == before
    ours = json.loads((out / "results.json").read_text())
    theirs = json.loads((uninterrupted / "run" / "results.json").read_text())
    assert ours["methods"] == theirs["methods"] and ours["claims"] == theirs["claims"]
    # --only still refuses a method the grid does not have, before anything runs
    code, _, err = run("experiment", config, "--out", out, "--only", "nosuch")
    assert code == 2 and "--only nosuch: not in this experiment" in err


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
    bad.write_text('suite = "tabletop-reach"\n[federation]\nrounds = 2\ncooldown_rounds = 3\n')
    code, _, err = run("experiment", bad, "--out", tmp_path / "x")
    assert code == 2 and "cooldown_rounds (3) must not exceed rounds (2)" in err
    bad.write_text('suite = "tabletop-reach"\n[methods]\nrun = ["fedsgd"]\n')
    code, _, err = run("experiment", bad, "--out", tmp_path / "x")
    assert code == 2 and "unknown method(s) fedsgd" in err
    for head, message in (
        ("seed = 1\nseeds = [1, 2]", "give seed = N or seeds = [...], not both"),
        ("seeds = []", "seeds = [] should be a list of distinct integers >= 0"),
        ("seeds = [1, 1]", "should be a list of distinct integers >= 0"),
        ("seeds = [1.5]", "seeds = (1.5,) should be a list, each an integer"),
        ('vary = "data"', "vary = 'data' should be one of 'all', 'training'"),
        ("[policy]\npatch = 12", "policy patch = 12: expected 8 or 16"),
        ("[policy]\ndropout = nan", "policy dropout = nan: expected a number in [0, 1)"),
        ("[policy]\nchunkk = 4", "unknown policy key 'chunkk'"),
        ("[policy]\nchunk = 0", "policy chunk = 0: expected a positive integer"),
        ('[policy]\ncameras = "taskview"', "policy cameras = 'taskview': expected a list of camera names"),
        ('[policy]\ncameras = ["taskview", "taskview"]', "a camera is named twice"),
        ('[policy]\ncameras = ["taskview", "wrist"]', "policy camera 'wrist': tabletop-reach logs taskview"),
    ):
        bad.write_text(f'suite = "tabletop-reach"\n{head}\n')
        code, _, err = run("experiment", bad, "--out", tmp_path / "x")
        assert code == 2 and message in err, err
    assert not (tmp_path / "x").exists()


LEVER_KEYS = """\
pretrain_epochs = 1
carry_optimizer = true
lr_schedule = "cosine"
round_decay = 0.9
cooldown_rounds = 2
server_opt = "fedavgm"
server_lr = 0.5"""
LEVERS = (
    TINY.format(rollouts="false")
    .replace("batch_size = 8", "batch_size = 8\n" + LEVER_KEYS)
    .replace('run = ["centralized", "fedavg", "forgevla"]', 'run = ["fedadam", "forgevla"]')
    .replace("tsne = false", "tsne = false\ndiagnose = false")
    .replace('seeds = [3, 4]\nvary = "training"', "seed = 3")
)


def test_levers_and_server_optimisers_resume_exactly(uninterrupted: Path, tmp_path: Path) -> None:
    """A warm start, carried site optimisers and server moments: a killed run resumes to the same bytes."""
    config = tmp_path / "levers.toml"
    config.write_text(LEVERS)
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    for out in (whole, cut):
        shutil.copytree(uninterrupted / "run" / "seed-3" / "data", out / "seed-3" / "data")
    code, _, err = run("experiment", config, "--out", whole)
    assert code == 0, err
    proc = start(config, cut)
    try:
        wait_for(cut / "seed-3" / "methods" / "fedadam" / "global" / "global-0002.pt", proc)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait(timeout=60)
    code, _, err = run("experiment", config, "--out", cut)
    assert code == 0, err
    assert checkpoints(cut) == checkpoints(whole)
    from forgevla_cli.federated.checkpoint import load_checkpoint

    whole = whole / "seed-3"
    assert load_checkpoint(whole / "init" / "global-0000.pt").pretrain is not None
    final = load_checkpoint(whole / "methods" / "fedadam" / "global" / "global-0003.pt")
    assert final.server_state["optimizer"] == "fedadam" and final.server_state["step"] == 3
    assert load_checkpoint(whole / "methods" / "forgevla" / "global" / "global-0003.pt").server_state["optimizer"] == (
        "fedavgm"
    )
    assert (whole / "methods" / "forgevla" / "sites" / "client-00.optimizer.pt").is_file()
    # the cooldown over rounds 2 and 3 (2 steps each, resumed: no warmup, the round decay 0.9 ** r): round
    # 2 runs the cosine's first half from its top, round 3 its second half from its middle
    for r, first, last in ((2, 0.9e-3, 0.9e-3 * 0.5 * (1 + math.cos(math.pi / 4))),
                          (3, 0.81e-3 * 0.5, 0.81e-3 * 0.5 * (1 + math.cos(3 * math.pi / 4)))):  # fmt: skip
        report = json.loads((whole / "methods" / "forgevla" / "global" / f"global-000{r}.json").read_text())
        for c in report["clients"]:
            assert c["metrics"]["lr_start"] == pytest.approx(first) and c["metrics"]["lr_end"] == pytest.approx(last)
    rounds = json.loads((whole / "results.json").read_text())["methods"]["forgevla"]["rounds"]
    assert all(r["norm_ratio"] > 0 and "mean_pairwise_cosine" in r and r["server_step_norm"] > 0 for r in rounds)
    assert (whole / "plots" / "norm-ratio.png").is_file()


def test_server_lr_sweep_rows(tmp_path: Path) -> None:
    """``server_lrs`` adds one row per learning rate of a method; bad sweeps are one clear error."""
    from forgevla_cli.experiment.config import load_experiment
    from forgevla_cli.experiment.report import _step_lines, step_sizes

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
    # named variants: a base method with some of its settings changed; bad ones are one clear error
    config.write_text(TINY.format(rollouts="false").replace(
        'run = ["centralized", "fedavg", "forgevla"]',
        'run = ["fedavg"]\n[methods.variants]\nfedavg-seed2 = { base = "fedavg", server_epochs = 2 }\n'
        'slow = { base = "forgevla", lr_scale = 0.5, server_lr = 2 }',
    ))  # fmt: skip
    grid = load_experiment(config).grid()
    assert [(m.name, m.base, m.server_epochs, m.lr_scale, m.server_lr, m.alpha_cp > 0) for m in grid] == [
        ("fedavg", "", 0, 1.0, None, False),
        ("fedavg-seed2", "fedavg", 2, 1.0, None, False),
        ("slow", "forgevla", 0, 0.5, 2.0, True),
    ]
    for variant, message in (
        ('{ "../x" = { base = "fedavg" } }', "variants.../x: a variant's name should be a new name"),
        ('{ fedavg = { base = "fedavg" } }', "variants.fedavg: a variant's name should be a new name"),
        ('{ v = { base = "centralized" } }', "variants.v: needs base = one of"),
        ('{ v = { base = "fedavg", lr_scale = nan } }', "variants.v.lr_scale"),
        ('{ v = { base = "fedavg", server_epochs = -1 } }', "variants.v.server_epochs"),
        ('{ v = { base = "fedavg", epochs = 3 } }', "variants.v: unknown key 'epochs'"),
        ('{ fedavg-lr3 = { base = "fedavg" } }', "two rows of the grid are named fedavg-lr3"),
    ):
        rows = f"run = []\nserver_lrs = {{ fedavg = [3] }}\nvariants = {variant}"
        config.write_text(TINY.format(rollouts="false").replace('run = ["centralized", "fedavg", "forgevla"]', rows))
        code, _, err = run("experiment", config, "--out", tmp_path / "x")
        assert code == 2 and message in err and err.count("ERROR") == 1, err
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
    table = "\n".join(_step_lines(steps))  # rows of an older forgevla lack server_epochs and lr_scale
    assert "| **fedavg-lr3** | sgd | 3 | 0 | 1 | 0.600 | 75% |" in table
    assert steps["of_centralized"] == pytest.approx({"fedavg": 0.25, "fedavg-lr3": 0.75})
    assert steps["rows"]["fedavg-lr3"]["norm_ratio"] == 2.0


def test_classifier_labels_iid_partition_and_server_epochs(tmp_path: Path) -> None:
    """``labels = "classifier"``: the clients train on what ``forgevla annotate`` made of their episodes with
    a classifier trained on the seed set, each client's accuracy against the simulator's labels recorded;
    ``tasks_per_client = M`` is the i.i.d. control; ``server_epochs`` gives every federated row the server's
    seed step (and the centralized pool the seed set)."""
    from forgevla_cli.dataset.reader import open_dataset
    from forgevla_cli.experiment.config import load_experiment

    config = tmp_path / "labels.toml"
    config.write_text(
        TINY.format(rollouts="false")
        .replace('seeds = [3, 4]\nvary = "training"', "seed = 5")
        .replace("episodes_per_task = 2\n", "episodes_per_task = 4\n", 1)
        .replace("held_out_per_task = 1", 'held_out_per_task = 1\nlabels = "classifier"\nmin_confidence = 0.0\n'
                 "classifier_epochs = 2")
        .replace("tasks_per_client = 1", "tasks_per_client = 2")
        .replace("rounds = 3", "rounds = 2\nserver_epochs = 1")
        .replace('run = ["centralized", "fedavg", "forgevla"]', 'run = ["centralized", "fedavg"]')
    )  # fmt: skip
    assert [(m.name, m.server_epochs) for m in load_experiment(config).grid()] == [("centralized", 0), ("fedavg", 1)]
    out = tmp_path / "run"
    code, _, err = run("experiment", config, "--out", out)
    assert code == 0, err
    seed = out / "seed-5"
    partition = json.loads((seed / "partition.json").read_text())
    assert all(sorted(tasks) == ["0", "1"] for tasks in partition.values()), partition  # every client both tasks
    record = json.loads((seed / "annotation.json").read_text())
    assert sorted(record) == ["client-00", "client-01"]
    for client, row in record.items():
        truth = open_dataset(seed / "data" / client)
        labelled = open_dataset(seed / "annotated" / client)
        assert row["episodes"] == len(truth) == row["accepted"] + row["rejected"] and row["rejected"] == 0
        true_task = {r["source"]: truth.instructions[r["task_index"]] for r in truth.rows}  # type: ignore[index]
        hits = [labelled.instructions[r["task_index"]] == true_task[r["source"]] for r in labelled.rows]  # type: ignore[index]
        assert row["accuracy"] == pytest.approx(sum(hits) / len(hits))
        assert all(r["task_confidence"] >= 0 for r in labelled.rows)
    results = json.loads((out / "results.json").read_text())
    assert results["per_seed"]["5"]["fedavg"]["annotation"] == record
    assert results["per_seed"]["5"]["fedavg"]["server_epochs"] == 1
    report = (out / "RESULTS.md").read_text()
    assert "Annotation" in report and "client-01" in report
    bad = tmp_path / "bad.toml"
    bad.write_text(config.read_text().replace('labels = "classifier"', 'labels = "oracle"'))
    code, _, err = run("experiment", bad, "--out", tmp_path / "x")
    assert code == 2 and "labels = 'oracle': one of simulator, classifier" in err, err


def test_shipped_configs_load() -> None:
    """Every experiment config the repository ships parses and checks (a grid left half-run resumes
    only while its config stays valid)."""
    from forgevla_cli.experiment.config import load_experiment

    root = Path(__file__).resolve().parents[2] / "pipelines" / "experiments"
    configs = sorted(root.glob("*.toml")) + sorted((root / "grids").glob("*.toml"))
    assert len(configs) >= 10
    for path in configs:
        cfg = load_experiment(path)
        assert cfg.grid(), path


def test_config_ranges_are_checked_at_load(tmp_path: Path) -> None:
    """Every range of the config is checked when it is read, each one line naming the file and the key:
    nothing waits for the step that would fail on it (and name a flag the user never gave)."""
    from forgevla_cli.errors import UsageError
    from forgevla_cli.experiment.config import load_experiment

    config = tmp_path / "exp.toml"
    base = TINY.format(rollouts="true")
    run_line = 'run = ["centralized", "fedavg", "forgevla"]'
    for old, new, message in (
        (run_line, 'run = ["fedprox"]\nfedprox_mu = [-0.1]',
         "[methods] fedprox_mu = [-0.1]: each must be a finite number >= 0, not -0.1"),
        (run_line, 'run = ["fedprox"]\nfedprox_mu = []', "the fedprox method needs at least one mu"),
        (run_line, 'run = ["fedprox"]\nfedprox_mu = [0.1, 0.1]', "fedprox_mu = [0.1, 0.1]: an item is given twice"),
        (run_line, "run = []", "[methods] run = []: the grid has no row"),
        (run_line, 'run = ["fedavg", "fedavg"]', "an item is given twice"),
        (run_line, 'run = []\nserver_lrs = { fedadam = [5] }',
         "row fedadam-lr5: server_lr of fedadam must be a finite number in (0, 1], not 5.0"),
        (run_line, 'run = []\nserver_lrs = { fedavg = [20] }', "row fedavg-lr20: server_lr of sgd must be"),
        ("ks = [1]", "ks = [0]", "[evaluate] ks = [0]: each K must be an integer in 1..1"),
        ("ks = [1]", "ks = [1, 3]", "[evaluate] ks = [1, 3]: each K must be an integer in 1..1"),
        ("ks = [1]", "ks = []", "[evaluate] ks = []"),
        ("seeds = [3, 4]", "seeds = [3, 18446744073709551616]", "distinct integers >= 0 and < 2**64"),
        ("seeds = [3, 4]", "seeds = [-5]", "distinct integers >= 0 and < 2**64"),
        ("seeds = [3, 4]", "seed = -5", "seed = -5 should be an integer >= 0 and < 2**64"),
        ("tasks = [0, 1]", "tasks = [0, 0]", "tasks = [0, 0]: an item is given twice"),
        ("episodes_per_task = 2", "episodes_per_task = 0", "episodes_per_task must be an integer >= 1, not 0"),
        ("held_out_per_task = 1", "held_out_per_task = 0", "held_out_per_task must be an integer >= 1, not 0"),
    ):  # fmt: skip
        assert old in base
        config.write_text(base.replace(old, new, 1))
        with pytest.raises(UsageError) as err:
            load_experiment(config)
        assert str(err.value).startswith(f"{config}: ") and message in str(err.value), (new, str(err.value))
    # the config's server_lr, fine for sgd, is FedAdam's too in a fedadam row
    config.write_text(
        base.replace("batch_size = 8", "batch_size = 8\nserver_lr = 5").replace(run_line, 'run = ["fedadam"]')
    )
    with pytest.raises(
        UsageError, match=r"row fedadam: server_lr of fedadam must be a finite number in \(0, 1\], not 5"
    ):
        load_experiment(config)
    config.write_bytes(base.encode().replace(b"tabletop-reach", b"tabletop-r\xe9ach"))
    code, _, err = run("experiment", config, "--out", tmp_path / "x")
    assert code == 2 and err.strip() == f"ERROR: {config}: not UTF-8 text (byte 19); TOML files are UTF-8", err
    assert not (tmp_path / "x").exists()
    # the largest seed torch takes is a valid one; seeds derived from it stay in torch's range
    config.write_text(base.replace("seeds = [3, 4]", "seed = 18446744073709551615"))
    assert load_experiment(config).seed == 2**64 - 1
