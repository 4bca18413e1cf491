"""Hostile and broken input at the border, every command: each case exits with its documented code and one
``ERROR:`` line naming the problem, writes nothing, and never shows a traceback."""

from __future__ import annotations

import json
import os
import re
import shutil
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from forgevla_cli.errors import EXIT_FAILURE, EXIT_USAGE
from forgevla_cli.federated.checkpoint import checkpoint_sha256, load_checkpoint
from forgevla_cli.federated.update import UpdateError, save_update
from forgevla_cli.integrations.flower.settings import NodeSettings, RunSettings
from forgevla_cli.validate import Bound, fill_template
from tests.cli.test_cli import run
from tests.fedfixture import FED_QUICK

Args = Callable[[Path, Path], list[str | Path]]


def _g(fed: Path) -> Path:
    return fed / "global" / "global-0000.pt"


def _round(fed: Path, tmp: Path, *extra: str | Path) -> list[str | Path]:
    return ["local-round", fed / "site-a", "--global", _g(fed), "--out", tmp / "u.pt", "--client", "a", *FED_QUICK,
            *extra]  # fmt: skip


def _agg(fed: Path, tmp: Path, *extra: str | Path) -> list[str | Path]:
    return ["aggregate", fed / "updates" / "a.pt", fed / "updates" / "b.pt", "--global", _g(fed), "--out",
            tmp / "next.pt", *extra]  # fmt: skip


CASES: dict[str, tuple[Args, int, str]] = {
    # non-finite numbers and ranges, on every command that takes a number
    "aggregate --alpha-ag nan": (lambda f, t: _agg(f, t, "--alpha-ag", "nan"), EXIT_USAGE, "not a finite number"),
    "aggregate --server-lr inf": (lambda f, t: _agg(f, t, "--server-lr", "inf"), EXIT_USAGE, "not a finite number"),
    "local-round --tau nan": (lambda f, t: _round(f, t, "--tau", "nan"), EXIT_USAGE, "not a finite number"),
    "local-round --lr-decoder inf": (lambda f, t: _round(f, t, "--lr-decoder", "inf"), EXIT_USAGE, "finite"),
    "local-round --round-decay 0": (lambda f, t: _round(f, t, "--round-decay", "0"), EXIT_USAGE, "--round-decay"),
    "simulate --noise nan": (
        lambda f, t: ["simulate", "--suite", "tabletop-reach", "-n", "1", "--noise", "nan", "--out", t / "s"],
        EXIT_USAGE,
        "not a finite number",
    ),
    "init --pretrain-lr nan": (
        lambda f, t: ["init", "--seed-set", f / "seed", "--out", t / "g.pt", "--pretrain-lr", "nan"],
        EXIT_USAGE,
        "not a finite number",
    ),
    "ingest --rate 0": (lambda f, t: ["ingest", f / "seed", "--out", t / "e", "--rate", "0"], EXIT_USAGE, "--rate"),
    # server learning rates within what cannot publish absurd weights, per optimiser
    "aggregate fedadam --server-lr 1e30": (
        lambda f, t: _agg(f, t, "--server-opt", "fedadam", "--server-lr", "1e30"),
        EXIT_USAGE,
        "--server-lr of fedadam must be a finite number in (0, 1], not 1e+30",
    ),
    "aggregate fedyogi --server-lr 2": (
        lambda f, t: _agg(f, t, "--server-opt", "fedyogi", "--server-lr", "2"),
        EXIT_USAGE,
        "--server-lr of fedyogi must be a finite number in (0, 1]",
    ),
    "aggregate sgd --server-lr 11": (
        lambda f, t: _agg(f, t, "--server-lr", "11"),
        EXIT_USAGE,
        "--server-lr of sgd must be a finite number in (0, 10], not 11.0",
    ),
    "aggregate fedavgm --server-lr 1e6": (
        lambda f, t: _agg(f, t, "--server-opt", "fedavgm", "--server-lr", "1e6"),
        EXIT_USAGE,
        "--server-lr of fedavgm must be a finite number in (0, 10]",
    ),
    # seeds: what numpy (>= 0) and torch (< 2**64) take, on every command that has one
    **{
        f"{name} --seed {seed}": (
            lambda f, t, args=args, seed=seed: [*args(f, t), "--seed", str(seed)],
            EXIT_USAGE,
            f"Invalid value for '--seed': {seed} is not in the range 0<=x<=18446744073709551615",
        )
        for name, args in {
            "init": lambda f, t: ["init", "--seed-set", f / "seed", "--out", t / "g.pt"],
            "local-round": _round,
            "simulate": lambda f, t: ["simulate", "--suite", "tabletop-reach", "-n", "1", "--out", t / "s"],
            "evaluate": lambda f, t: ["evaluate", _g(f), "--suite", "tabletop-reach"],
            "train-classifier": lambda f, t: ["train-classifier", f / "seed", "--out", t / "c.pt"],
            "diagnose": lambda f, t: ["diagnose", _g(f), f / "seed", "--out", t / "d"],
            "experiment": lambda f, t: ["experiment", t / "file", "--out", t / "x"],
        }.items()
        for seed in (-5, 2**64)
    },
    # instructions the compact backbone cannot tell apart: cut at 62 bytes, or equal once lower-cased
    "init long instruction": (
        lambda f, t: ["init", "--instructions", t / "long.txt", "--seed-set", f / "seed", "--out", t / "g.pt"],
        EXIT_USAGE,
        "long.txt: instruction 2 is 73 bytes ('pick up the red cube from the table and '...); the compact backbone "
        "reads 62 (after strip() and lower()) and would cut it: shorten it",
    ),
    "init instructions differing in case": (
        lambda f, t: ["init", "--instructions", t / "case.txt", "--seed-set", f / "seed", "--out", t / "g.pt"],
        EXIT_USAGE,
        "case.txt: instructions 1 and 3 ('Touch the red cube', 'touch the RED cube') read the same to the compact "
        "backbone",
    ),
    "train-classifier long instruction": (
        lambda f, t: ["train-classifier", f / "seed", "--instructions", t / "long.txt", "--out", t / "c.pt"],
        EXIT_USAGE,
        "long.txt: instruction 2 is 73 bytes",
    ),
    # names never become paths; templates are plain substitution
    "local-round --client ../../x": (
        lambda f, t: [*_round(f, t), "--client", "../../x", "--out", t / "U" / "{client}.pt"],
        EXIT_USAGE,
        "is not a valid name",
    ),
    "local-round --client ''": (lambda f, t: [*_round(f, t), "--client", ""], EXIT_USAGE, "'' is not a valid name"),
    "local-round --out attribute lookup": (
        lambda f, t: [*_round(f, t), "--out", str(t / "{client.__class__}.pt")],
        EXIT_USAGE,
        "only {round} and {client} can be filled in",
    ),
    "local-round --out lone brace": (
        lambda f, t: [*_round(f, t), "--out", str(t / "{round}}.pt")],
        EXIT_USAGE,
        "a lone brace",
    ),
    "ingest camera name ../x": (
        lambda f, t: ["ingest", t / "log.bag", "--out", t / "e", "--camera", "/camera/front/image_raw/compressed:../x"],
        EXIT_USAGE,
        "camera name '../x' is not a valid name",
    ),
    # missing settings are usage errors, files that cannot be used are failures
    "aggregate without --global": (
        lambda f, t: ["aggregate", f / "updates" / "a.pt", "--out", t / "n.pt"],
        EXIT_USAGE,
        "no global checkpoint",
    ),
    "annotate without --classifier": (
        lambda f, t: ["annotate", t / "log.bag", "--out", t / "tr"],
        EXIT_USAGE,
        "no classifier",
    ),
    "aggregate a folder as update": (
        lambda f, t: ["aggregate", f / "updates" / "a.pt", f / "seed", "--global", _g(f), "--out", t / "n.pt"],
        EXIT_FAILURE,
        "is a folder, not a file",
    ),
    "aggregate --skip-invalid, nothing valid": (
        lambda f, t: [
            "aggregate",
            f / "updates" / "a.pt",
            "--global",
            _g(f),
            "--out",
            t / "n.pt",
            "--skip-invalid",
            "--max-update-norm",
            "1e-12",
        ],
        EXIT_FAILURE,
        "exceeds --max-update-norm",
    ),
    "aggregate --out under a file": (
        lambda f, t: [*_agg(f, t), "--out", t / "file" / "next.pt"],
        EXIT_FAILURE,
        "exists and is not a folder",
    ),
    "local-round --out under a file": (
        lambda f, t: [*_round(f, t), "--out", t / "file" / "u.pt"],
        EXIT_FAILURE,
        "exists and is not a folder",
    ),
    "ingest --out under a file": (
        lambda f, t: ["ingest", t / "log.bag", "--out", t / "file" / "e"],
        EXIT_FAILURE,
        "exists and is not a folder",
    ),
    "aggregate a symlink loop": (
        lambda f, t: ["aggregate", f / "updates" / "a.pt", t / "loop-a", "--global", _g(f), "--out", t / "n.pt"],
        EXIT_FAILURE,
        "cannot resolve",
    ),
    "aggregate a pickle": (
        lambda f, t: ["aggregate", f / "updates" / "a.pt", t / "evil.pt", "--global", _g(f), "--out", t / "n.pt"],
        EXIT_FAILURE,
        "holds a pickled posix.system",
    ),
    "inspect a missing path": (lambda f, t: ["inspect", t / "nothere"], EXIT_USAGE, "no such file or folder"),
    "evaluate a text file": (
        lambda f, t: ["evaluate", t / "file", "--suite", "tabletop-reach"],
        EXIT_FAILURE,
        "not a torch file, not a forgevla global checkpoint",
    ),
    "evaluate an unknown suite": (
        lambda f, t: ["evaluate", _g(f), "--suite", "nosuch"],
        EXIT_USAGE,
        "unknown suite 'nosuch'",
    ),
    "diagnose a text file": (
        lambda f, t: ["diagnose", t / "file", f / "seed", "--out", t / "d"],
        EXIT_FAILURE,
        "not a torch file",
    ),
    "annotate with a text classifier": (
        lambda f, t: ["annotate", f / "seed", "--out", t / "tr", "--classifier", t / "file"],
        EXIT_FAILURE,
        "not a torch file, not a forgevla classifier",
    ),
    "train-classifier on a plain file": (
        lambda f, t: ["train-classifier", t / "file", "--out", t / "c.pt"],
        EXIT_USAGE,
        "is not a dataset",
    ),
    "flower app --set tau=nan": (
        lambda f, t: ["flower", "app", t / "app", "--global", _g(f), "--set", "tau=nan"],
        EXIT_USAGE,
        "tau must be a finite number > 0, not nan",
    ),
}


class Evil:
    def __reduce__(self) -> tuple[object, tuple[str]]:
        return (os.system, ("touch pwned",))


def _scene(tmp: Path, basic_log: Callable[..., Path]) -> None:
    """What the cases point at: a log, a regular file, a symlink loop, a pickle."""
    shutil.copy(basic_log("ros1"), tmp / "log.bag")
    (tmp / "file").write_text("a regular file\n")
    long = "pick up the red cube from the table and place it gently on the blue plate"
    (tmp / "long.txt").write_text(f"touch the red cube\n{long}\n")
    (tmp / "case.txt").write_text("Touch the red cube\ntouch the green cube\ntouch the RED cube\n")
    (tmp / "loop-a").symlink_to(tmp / "loop-b")
    (tmp / "loop-b").symlink_to(tmp / "loop-a")
    torch.save({"format": {"name": "forgevla-update", "version": 1}, "x": Evil()}, tmp / "evil.pt")


def _tree(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


@pytest.mark.parametrize("case", list(CASES))
def test_error_paths_exit_with_one_line(
    case: str, fed: Path, tmp_path: Path, basic_log: Callable[..., Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    args, code, message = CASES[case]
    scene = tmp_path / "scene"
    scene.mkdir()
    _scene(scene, basic_log)
    before, fed_before = _tree(scene), _tree(fed)
    monkeypatch.chdir(scene)
    got, _, err = run(*args(fed, scene))
    assert got == code, (case, err)
    errors = [line for line in err.splitlines() if line.startswith(("ERROR:", "Error:"))]
    assert len(errors) == 1 and message in errors[0], (case, err)
    assert "Traceback" not in err
    assert _tree(scene) == before and _tree(fed) == fed_before, f"{case} wrote something"
    assert not (scene / "pwned").exists()


def test_forgevla_toml_numbers_follow_the_flags_rules(tmp_path: Path, fed: Path) -> None:
    """``rate = nan``, ``max_age = inf`` and ``rate = 0`` in forgevla.toml fail as the flags do, naming the
    file and key, before any log is read."""
    for line in ("rate = nan", "max_age = inf", "rate = 0", "split_gap = -1"):
        (tmp_path / "forgevla.toml").write_text(f"[ingest]\n{line}\n")
        code, _, err = run("ingest", fed / "seed", "--out", tmp_path / "e", cwd=tmp_path)
        key = line.split()[0]
        assert code == EXIT_USAGE and f"forgevla.toml: [ingest] {key} must be a finite number" in err, err
        assert not (tmp_path / "e").exists()
    (tmp_path / "forgevla.toml").write_text('[federation]\nclient = "../up"\n')
    code, _, err = run(*_round(fed, tmp_path)[: -2 - len(FED_QUICK)], *FED_QUICK, cwd=tmp_path)
    assert code == EXIT_USAGE and "[federation] client '../up' is not a valid name" in err, err


def test_experiment_and_flower_configs_share_the_ranges(tmp_path: Path) -> None:
    config = tmp_path / "exp.toml"
    for line, message in (
        ("lr_encoder = nan", "lr_encoder = nan should be a finite number"),
        ("alpha_ag = 0", "alpha_ag must be a finite number > 0, not 0"),
        ("tau = inf", "tau = inf should be a finite number"),
        ("warmup_steps = -1", "warmup_steps must be an integer >= 0"),
        ("server_momentum = 1", "server_momentum must be a finite number in [0, 1)"),
    ):
        config.write_text(f'suite = "tabletop-reach"\n[federation]\n{line}\n')
        code, _, err = run("experiment", config, "--out", tmp_path / "x")
        assert code == EXIT_USAGE and message in err, err
        assert not (tmp_path / "x").exists()
    base = {"global": str(tmp_path / "g.pt")}
    for key, value, message in (
        ("tau", float("nan"), "run config: tau must be a finite number > 0, not nan"),
        ("lr-decoder", float("inf"), "run config: lr-decoder must be a finite number > 0"),
        ("alpha-ag", -1.0, "run config: alpha-ag must be a finite number > 0"),
        ("fraction-train", 0.0, "run config: fraction-train must be a finite number in (0, 1]"),
        ("epochs", 0, "run config: epochs must be an integer >= 1"),
    ):
        with pytest.raises(Exception, match=re.escape(message)):
            RunSettings.from_config({**base, key: value})
    with pytest.raises(Exception, match=re.escape("client '../x' is not a valid name")):
        NodeSettings.from_config({"triplets": "t", "global": "g", "client": "../x"})


def test_nothing_non_finite_is_written(fed: Path, tmp_path: Path) -> None:
    update = torch.load(fed / "updates" / "a.pt", weights_only=True)
    name = next(iter(update["delta"]))
    update["delta"][name] = update["delta"][name].clone().fill_(float("nan"))
    with pytest.raises(UpdateError, match=rf"holds NaN or infinity \(in delta.{name}\); nothing written"):
        save_update(tmp_path / "u.pt", update)
    assert list(tmp_path.iterdir()) == []
    from forgevla_cli.federated.checkpoint import CheckpointError, save_checkpoint

    ckpt = load_checkpoint(_g(fed))
    ckpt = replace(ckpt, bank=ckpt.bank.clone())
    ckpt.bank[0, 0] = float("inf")
    with pytest.raises(CheckpointError, match=r"holds NaN or infinity \(in bank\)"):
        save_checkpoint(tmp_path / "g.pt", ckpt)
    assert list(tmp_path.iterdir()) == []


def test_an_update_naming_a_path_as_client_is_refused(fed: Path, tmp_path: Path) -> None:
    update = torch.load(fed / "updates" / "b.pt", weights_only=True)
    update["client"] = "../../etc"
    torch.save(update, tmp_path / "b.pt")
    code, _, err = run("aggregate", fed / "updates" / "a.pt", tmp_path / "b.pt", "--global", _g(fed), "--out",
                       tmp_path / "n.pt")  # fmt: skip
    assert code == EXIT_FAILURE and "client id '../../etc' is not a valid name" in err, err


def test_an_edited_sidecar_does_not_reject_good_updates(fed: Path, tmp_path: Path) -> None:
    glob = tmp_path / "global"
    shutil.copytree(fed / "global", glob)
    side = glob / "global-0000.pt.sha256"
    record = json.loads(side.read_text())
    true = record["sha256"]
    side.write_text(json.dumps({**record, "sha256": "0" * 64}))  # same size and mtime: the cache would match
    assert checkpoint_sha256(glob / "global-0000.pt") == "0" * 64  # a site trusting it would be fooled
    code, _, err = run("aggregate", fed / "updates" / "a.pt", fed / "updates" / "b.pt", "--global", glob)
    assert code == 0, err
    assert json.loads(side.read_text())["sha256"] == true  # the server hashed and repaired it


def test_mismatched_base_names_both_hashes(fed: Path, tmp_path: Path) -> None:
    update = torch.load(fed / "updates" / "b.pt", weights_only=True)
    update["base_sha256"] = "f" * 64
    torch.save(update, tmp_path / "b.pt")
    code, _, err = run("aggregate", fed / "updates" / "a.pt", tmp_path / "b.pt", "--global", _g(fed), "--out",
                       tmp_path / "n.pt")  # fmt: skip
    sha = checkpoint_sha256(_g(fed))
    assert code == EXIT_FAILURE and f"base_sha256 ffffffffffff..., the global's is {sha[:12]}..." in err, err


def test_validation_primitives() -> None:
    assert Bound(0, 1, low_open=True).describe() == "a finite number in (0, 1]"
    assert not Bound(0).holds(float("nan")) and not Bound().holds(float("inf")) and not Bound().holds(True)
    assert Bound(1, integer=True).holds(3) and not Bound(1, integer=True).holds(3.0)
    assert fill_template("o/{round}/{client}.pt", {"round": "0001", "client": "a"}, "--out") == "o/0001/a.pt"
    for bad in ("{client!r}", "{round:>8}", "{0}", "{client[0]}", "{", "}"):
        with pytest.raises(Exception, match="only"):
            fill_template(bad, {"round": "1", "client": "a"}, "--out")


def _log_with_a_bad_frame(path: Path, damage: Callable[[bytes], bytes]) -> Path:
    """A ROS1 log of 12 frames whose 4th frame is damaged by ``damage``."""
    import cv2
    import numpy as np

    from forgevla_cli.logs.writers import open_log_writer
    from tests.conftest import CAMERA, MS, T0

    rng = np.random.default_rng(0)
    with open_log_writer(path, "ros1") as w:
        for k in range(12):
            stamp = T0 + k * 100 * MS
            _, buf = cv2.imencode(".jpg", rng.integers(0, 255, (32, 32, 3)).astype(np.uint8))
            data = damage(buf.tobytes()) if k == 3 else buf.tobytes()
            w.write(CAMERA, stamp, w.compressed_image(stamp, data))
            w.write("/joint_states", stamp, w.joint_state(stamp, [0.1 * k, 0.0], [0.0, 0.0], [0.0, 0.0]))
            w.write("/action", stamp, w.float_array([float(k), 0.0]))
    return path


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        (lambda b: b[: len(b) // 2], "message 3 at"),  # truncated: refused from its markers
        (lambda b: b[: len(b) // 2] + b"\xff\xd9", "a frame does not decode cleanly: Corrupt JPEG data"),
    ],
)
def test_ingest_refuses_a_damaged_frame_in_one_line(
    tmp_path: Path, damage: Callable[[bytes], bytes], message: str
) -> None:
    """libjpeg decodes a damaged frame with a warning on the process's stderr; ingest turns it into the
    log's one error line (a real process: the warning is written to file descriptor 2)."""
    import subprocess
    import sys

    log = _log_with_a_bad_frame(tmp_path / "bad.bag", damage)
    proc = subprocess.run(
        [sys.executable, "-m", "forgevla_cli", "ingest", str(log), "--out", str(tmp_path / "e"), "--no-state",
         "-j", "1"],
        capture_output=True, text=True, timeout=120, env={**os.environ, "OMP_NUM_THREADS": "1"},
    )  # fmt: skip
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == EXIT_FAILURE, proc.stderr
    errors = [line for line in lines if line.startswith("ERROR:")]
    assert len(errors) == 1 and "bad.bag" in errors[0] and message in errors[0], proc.stderr
    assert not any(line.startswith(("Corrupt JPEG", "Premature end")) for line in lines), proc.stderr


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda c: c["params"].update({next(iter(c["params"])): "x" * 8}), "params must map names to tensors"),
        (lambda c: c.update(trainable=["no.such.tensor"]), "trainable must list names of params"),
        (lambda c: c.update(bank=c["bank"][:1]), "bank must be a tensor of one row per instruction"),
        (lambda c: c.update(instructions=[]), "instructions must be a non-empty list of strings"),
        (lambda c: c.update(round=-1), "round must be a non-negative integer"),
        (lambda c: c["bank"].__setitem__((0, 0), float("nan")), "holds NaN or infinity (in bank)"),
    ],
)
def test_a_checkpoint_is_checked_before_a_model_is_built(
    fed: Path, tmp_path: Path, change: Callable[[dict[str, object]], None], message: str
) -> None:
    """A checkpoint written by another tool (or damaged in a field the fuzzer found) is one line on load."""
    from forgevla_cli.federated.checkpoint import CheckpointError

    ckpt = torch.load(_g(fed), weights_only=True)
    ckpt["bank"] = ckpt["bank"].clone()
    change(ckpt)
    torch.save(ckpt, tmp_path / "g.pt")
    with pytest.raises(CheckpointError, match=re.escape(message)):
        load_checkpoint(tmp_path / "g.pt")
    code, _, err = run(*_round(fed, tmp_path)[:2], "--global", tmp_path / "g.pt", "--out", tmp_path / "u.pt",
                       "--client", "a", *FED_QUICK)  # fmt: skip
    assert code == EXIT_FAILURE and message in err and "Traceback" not in err, err


def test_local_round_refuses_a_damaged_stored_frame_in_one_line(fed: Path, tmp_path: Path) -> None:
    """A stored frame libjpeg decodes only with a warning (on file descriptor 2, hence a real process):
    the site's round is one error line naming the data file, and the warning does not leak."""
    import subprocess
    import sys

    import pyarrow as pa
    import pyarrow.parquet as pq

    site = tmp_path / "site"
    shutil.copytree(fed / "site-a", site)
    data = sorted((site / "data").rglob("*.parquet"))[0]
    table = pq.read_table(data)
    column = next(n for n in table.column_names if n.startswith("observation.images."))
    frames = [x["bytes"] for x in table.column(column).to_pylist()]
    frames[1] = frames[1][: len(frames[1]) // 2] + b"\xff\xd9"  # ends like a JPEG, half its data gone
    structs = pa.array([{"bytes": b, "path": None} for b in frames], table.schema.field(column).type)
    table = table.set_column(table.column_names.index(column), column, structs)
    pq.write_table(table, data)
    proc = subprocess.run(
        [sys.executable, "-m", "forgevla_cli", "local-round", str(site), "--global", str(_g(fed)), "--out",
         str(tmp_path / "u.pt"), "--client", "a", *FED_QUICK],
        capture_output=True, text=True, timeout=300, env={**os.environ, "OMP_NUM_THREADS": "1"},
    )  # fmt: skip
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == EXIT_FAILURE, proc.stderr
    assert len(lines) == 1 and lines[0].startswith(f"ERROR: {data}: episode "), proc.stderr
    assert not (tmp_path / "u.pt").exists()


def test_the_largest_seed_runs(fed: Path, tmp_path: Path) -> None:
    """2**64 - 1 is a seed like any other: torch and numpy both take it, on the commands that seed them."""
    top = str(2**64 - 1)
    code, _, err = run(*_round(fed, tmp_path), "--seed", top)
    assert code == 0, err
    code, _, err = run("init", "--seed-set", fed / "seed", "--out", tmp_path / "g.pt", "--pretrain-epochs", "0",
                       "--instructions", fed / "tasks.txt", "--seed", top, "-j", "1")  # fmt: skip
    assert code == 0, err
    assert load_checkpoint(tmp_path / "g.pt").round == 0


@pytest.mark.parametrize("command", ["local-round", "init"])
def test_a_full_disk_is_one_line_naming_the_file(fed: Path, tmp_path: Path, command: str) -> None:
    """A site's optimiser state (written first, then its update) and a round-0 checkpoint, their files
    limited to 64 kB (RLIMIT_FSIZE: EFBIG, as a full disk gives ENOSPC), in a real process: one line
    naming the file, no traceback, nothing half-written. torch.save makes "unexpected pos" of it alone."""
    import resource
    import subprocess
    import sys

    out = tmp_path / "out"
    out.mkdir()
    if command == "local-round":
        args = [*_round(fed, out), "--optimizer-state", out / "site.optimizer.pt"]
        first = out / "site.optimizer.pt"
    else:
        args = ["init", "--instructions", fed / "tasks.txt", "--seed-set", fed / "seed", "--out", out / "g.pt",
                "--pretrain-epochs", "0", "-j", "1"]  # fmt: skip
        first = out / "g.pt"

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (65536, 65536))

    env = {**os.environ, "OMP_NUM_THREADS": "1", "FORGEVLA_TORCH_THREADS": "1"}
    done = subprocess.run([sys.executable, "-m", "forgevla_cli", "-q", *map(str, args)], env=env, capture_output=True,
                          text=True, timeout=300, preexec_fn=limit)  # fmt: skip
    assert done.returncode == EXIT_FAILURE, done.stderr
    assert done.stderr.strip() == f"ERROR: {first}: cannot write (File too large); nothing written"
    assert list(out.iterdir()) == []


def test_instruction_limits_per_backbone_and_the_bundled_lists_fit(tmp_path: Path) -> None:
    """The compact backbone and an hf one without a tokenizer read 62 bytes of an instruction (64 tokens
    less begin and end), lower-cased; a saved tokenizer reads it all, as written. Every instruction list
    forgevla ships (the samples, each suite's, LIBERO-Goal's) fits and stays distinct."""
    from forgevla_cli.dataset.labels import read_instructions
    from forgevla_cli.errors import UsageError
    from forgevla_cli.models.backbones import check_instructions, parse_backbone, text_byte_limit
    from forgevla_cli.sim.suites import SUITES, get_suite

    compact = parse_backbone("compact")
    bare, tokenized = tmp_path / "bare", tmp_path / "tok"
    bare.mkdir()
    tokenized.mkdir()
    (tokenized / "tokenizer.json").write_text("{}")
    assert text_byte_limit(compact) == text_byte_limit(parse_backbone(f"hf:{bare}")) == 62
    assert text_byte_limit(parse_backbone(f"hf:{tokenized}")) is None
    fits, cut = "x" * 62, "é" * 32  # 64 bytes in 32 characters
    check_instructions([fits, "Pick", "picks"], compact, "list")
    with pytest.raises(UsageError, match=r"^list: instruction 1 is 64 bytes"):
        check_instructions([cut], compact, "list")
    with pytest.raises(UsageError, match=r"^list: instructions 1 and 2 \('Pick', ' pick'\) read the same"):
        check_instructions(["Pick", " pick"], compact, "list")
    check_instructions([cut, "Pick", "pick"], parse_backbone(f"hf:{tokenized}"), "list")  # the tokenizer tells
    root = Path(__file__).resolve().parents[2]
    check_instructions(read_instructions(root / "samples" / "instructions.txt"), compact, "samples")
    for name in SUITES:
        check_instructions([t.instruction for t in get_suite(name).tasks], compact, name)
    assert "libero-goal" in SUITES


def test_a_full_disk_during_ingest_names_the_output_file(tmp_path: Path, basic_log: Callable[..., Path]) -> None:
    """pyarrow's write error names no file; it is one line naming the file written under the output (the
    disk that is full), not the log being read, and the dataset is left as it was (here: none)."""
    import resource
    import subprocess
    import sys

    log = basic_log("ros1")
    out = tmp_path / "episodes"

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))

    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run([sys.executable, "-m", "forgevla_cli", "-q", "ingest", str(log), "--out", str(out)],
                          env=env, capture_output=True, text=True, timeout=300, preexec_fn=limit)  # fmt: skip
    assert done.returncode == EXIT_FAILURE, done.stderr
    errors = [line for line in done.stderr.splitlines() if line.startswith("ERROR:")]
    assert len(errors) == 1 and errors[0].startswith(f"ERROR: {out}/"), done.stderr
    assert "cannot write (" in errors[0] and "File too large" in errors[0] and "Traceback" not in done.stderr
    assert not out.exists()
