"""A tiny federation through the shell pipelines: two sites (a ROS1 and a ROS2 mcap archive) and a server
exchanging files through folders, one round, a few steps, a short rollout; reruns resume; a second
server run is refused; an invalid update stops the server step unless --skip-invalid."""

from __future__ import annotations

import fcntl
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from forgevla_cli.federated.checkpoint import load_checkpoint
from forgevla_cli.fsutil import file_sha256
from tests.cli.test_cli import run

REPO = Path(__file__).resolve().parents[2]
PIPELINES = REPO / "pipelines"
TASKS = ["touch the red cube", "touch the green cube"]
QUICK = ["--max-steps", "3", "--batch-size", "8", "--workers", "1"]
INGEST = (REPO / "samples" / "sites" / "site-a" / "forgevla.toml").read_text()


def sh(script: str, *args: str | Path, cwd: Path) -> subprocess.CompletedProcess[str]:
    """Run a pipeline script from ``cwd`` with this interpreter's forgevla first on PATH."""
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}", "OMP_NUM_THREADS": "1"}
    return subprocess.run(["bash", str(PIPELINES / script), *map(str, args)], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=600)  # fmt: skip


@pytest.fixture(scope="module")
def federation(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("federation")
    code, _, err = run("-q", "simulate", "--suite", "tabletop-reach", "--tasks", "0,1", "-n", "4", "--annotated",
                       "--seed", "31", "--out", root / "seed", "-j", "1")  # fmt: skip
    assert code == 0, err
    for site, task, fmt, seed in (("site-a", "0", "ros1", 41), ("site-b", "1", "ros2-mcap", 42)):
        folder = root / "sites" / site
        code, _, err = run("-q", "simulate", "--suite", "tabletop-reach", "--tasks", task, "-n", "2", "--seed",
                           str(seed), "--format", fmt, "--out", folder / "logs", "-j", "1")  # fmt: skip
        assert code == 0, err
        (folder / "logs" / "labels.json").rename(folder / "labels.json")
        (folder / "forgevla.toml").write_text(
            INGEST + '\n[annotate]\nclassifier = "../../server/classifier.pt"\n'
            f'\n[federation]\nglobal = "../../server/global"\nclient = "{site}"\n'
        )
    server = root / "server"
    (root / "tasks.txt").write_text("\n".join(TASKS) + "\n")
    code, _, err = run("-q", "train-classifier", root / "seed", "--out", server / "classifier.pt", "--epochs", "2",
                       "--instructions", root / "tasks.txt", "-j", "1")  # fmt: skip
    assert code == 0, err
    code, _, err = run("-q", "init", "--instructions", root / "tasks.txt", "--seed-set", root / "seed",
                       "--out", server / "global" / "global-0000.pt", "-j", "1", "--pretrain-epochs", "0")  # fmt: skip
    assert code == 0, err
    elsewhere = root / "elsewhere"
    elsewhere.mkdir()
    proc = sh("federation.sh", "--rounds", "1", "--labels-name", "labels.json", server, root / "sites" / "site-a",
              root / "sites" / "site-b", "--", *QUICK, cwd=elsewhere)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    (root / "federation.stderr").write_text(proc.stderr)
    return root


def test_one_round_through_the_pipelines(federation: Path) -> None:
    server = federation / "server"
    for site in ("site-a", "site-b"):
        report = json.loads((federation / "sites" / site / "triplets" / "annotate-report.json").read_text())
        assert report["episodes"] == 2 and "accuracy" in report
        assert (server / "updates" / "round-0000" / f"{site}.pt").is_file()
    nxt = load_checkpoint(server / "global" / "global-0001.pt")
    assert nxt.round == 1 and nxt.parent_sha256 == file_sha256(server / "global" / "global-0000.pt")
    report = json.loads((server / "global" / "global-0001.json").read_text())
    assert sorted(c["client"] for c in report["clients"]) == ["site-a", "site-b"]
    # a round prints one line per site and one for the server; the steps' output went to the logs
    lines = (federation / "federation.stderr").read_text().splitlines()
    per_site = [line for line in lines if "episodes annotated" in line]
    assert len(per_site) == 2 and all("% right" in line and "task loss" in line for line in per_site), lines
    assert sum(line.strip().startswith("server") for line in lines) == 1 and not any("true\\pred" in x for x in lines)
    assert (server / "logs" / "round-0000" / "site-a.log").read_text().count("local-round") >= 1
    # a short rollout of the result
    code, out, err = run("evaluate", server / "global" / "global-0001.pt", "--suite", "tabletop-reach", "--tasks", "0",
                         "-n", "1", "--out", federation / "eval.json", "--json")  # fmt: skip
    assert code == 0, err
    assert json.loads(out)["episodes"] == 1


def test_a_rerun_resumes_and_does_nothing_twice(federation: Path) -> None:
    server = federation / "server"
    sites = [federation / "sites" / "site-a", federation / "sites" / "site-b"]
    proc = sh("federation.sh", "--rounds", "1", server, *sites, cwd=federation)
    assert proc.returncode == 0, proc.stderr
    assert "round" not in proc.stderr.split("1 round(s) done")[0]  # nothing ran: the round was there
    assert not (server / "global" / "global-0002.pt").exists()
    # a site step trains round 1 once; run again, it finds its upload and does nothing
    proc = sh("site-round.sh", sites[0], server / "updates", "--", *QUICK, cwd=federation)
    assert proc.returncode == 0, proc.stderr
    upload = server / "updates" / "round-0001" / "site-a.pt"
    stamp = upload.stat().st_mtime_ns
    proc = sh("site-round.sh", sites[0], server / "updates", "--", *QUICK, cwd=federation)
    assert proc.returncode == 0, proc.stderr
    assert "round 1 of site-a is done" in proc.stderr and upload.stat().st_mtime_ns == stamp


def test_help_from_any_folder(tmp_path: Path) -> None:
    for script in ("site-round.sh", "server-round.sh", "federation.sh", "demo.sh"):
        proc = sh(script, "--help", cwd=tmp_path)
        assert proc.returncode == 0 and "Usage: pipelines/" in proc.stdout, (script, proc.stderr)
    proc = sh("server-round.sh", tmp_path / "missing", cwd=tmp_path)
    assert proc.returncode == 1 and "no such server folder" in proc.stderr


def test_server_faults(federation: Path, tmp_path: Path) -> None:
    server = tmp_path / "server"
    (server / "global").mkdir(parents=True)
    for name in ("global-0001.pt", "global-0001.pt.sha256"):
        (server / "global" / name).write_bytes((federation / "server" / "global" / name).read_bytes())
    # round 1 updates from site-a (valid) and a truncated file
    round_dir = server / "updates" / "round-0001"
    round_dir.mkdir(parents=True)
    code, _, err = run("-q", "local-round", federation / "sites" / "site-a" / "triplets", "--global", server / "global",
                       "--out", round_dir / "site-a.pt", "--client", "site-a", *QUICK)  # fmt: skip
    assert code == 0, err
    (round_dir / "site-x.pt").write_bytes(b"not an update")

    # two server runs at once: the second is refused
    with open(server / ".server-round.lock", "a+") as held:
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        proc = sh("server-round.sh", server, cwd=tmp_path)
    assert proc.returncode == 1 and "another server round is running" in proc.stderr
    with open(server / "global" / ".forgevla-server.lock", "a+") as held:
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        code, _, err = run("aggregate", round_dir / "site-a.pt", "--global", server / "global")
    assert code == 2 and "holds its lock; refused" in err

    # an invalid update stops the round, names the step and the file, writes nothing
    proc = sh("server-round.sh", server, cwd=tmp_path)
    assert proc.returncode == 1
    assert "site-x.pt" in proc.stderr and "step 'aggregate' failed" in proc.stderr
    assert not (server / "global" / "global-0002.pt").exists()
    # --skip-invalid leaves it out and publishes the next checkpoint
    proc = sh("server-round.sh", "--skip-invalid", server, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "left out" in proc.stderr and (server / "global" / "global-0002.pt").is_file()
    report = json.loads((server / "global" / "global-0002.json").read_text())
    assert [c["client"] for c in report["clients"]] == ["site-a"] and len(report["rejected"]) == 1
