"""What a killed run leaves and what modes files get: temp files of killed writes are removed by the
next run on that folder (never a live writer's), and files get the umask's mode, or 0600 with
FORGEVLA_PRIVATE=1."""

from __future__ import annotations

import json
import os
import shutil
import signal
import stat
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from forgevla_cli.fsutil import LEFTOVER, PRIVATE_ENV, folder_lock
from tests.cli.test_cli import run
from tests.fuzz import corpus, harness

ROOT = Path(__file__).resolve().parents[2]
WRITER = r"""
import sys, time
from pathlib import Path
from forgevla_cli.fsutil import atomic_file
with atomic_file(Path(sys.argv[1])) as f:
    f.write(b"x" * 100_000)
    f.flush()
    print("writing", flush=True)
    sys.stdin.readline()  # a kill arrives here, or a line to finish
    f.write(b"y")
"""


@pytest.fixture(scope="session")
def seeds(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return corpus.build(tmp_path_factory.getbasetemp() / "fuzz-corpus", run)


@contextmanager
def writer(target: Path) -> Iterator[subprocess.Popen[str]]:
    """A real process inside ``atomic_file(target)``, its temp file written and flocked."""
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(target)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )  # fmt: skip
    try:
        assert proc.stdout is not None and proc.stdout.readline() == "writing\n"
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()


def killed_write(target: Path) -> Path:
    """The temp file a write of ``target`` leaves when its process is SIGKILLed mid-write."""
    before = set(temps(target.parent))
    with writer(target) as proc:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    (left,) = set(temps(target.parent)) - before
    return left


def temps(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if LEFTOVER.match(p.name))


def test_the_lock_removes_a_killed_writes_temp_file_never_a_live_ones(tmp_path: Path) -> None:
    left = killed_write(tmp_path / "global-0003.pt")
    assert left.name.startswith(".global-0003.pt.") and left.stat().st_size == 100_000
    with writer(tmp_path / "other.pt") as live:
        (live_tmp,) = [p for p in temps(tmp_path) if p != left]
        with folder_lock(tmp_path, ".forgevla-server.lock"):
            assert temps(tmp_path) == [live_tmp]  # the dead one went, the live one stayed
        assert live.stdin is not None
        live.communicate("go\n")
        assert live.returncode == 0
    assert (tmp_path / "other.pt").read_bytes() == b"x" * 100_000 + b"y"
    assert temps(tmp_path) == []


def test_a_write_of_the_same_file_removes_its_leftover(tmp_path: Path) -> None:
    from forgevla_cli.fsutil import atomic_write_bytes

    killed_write(tmp_path / "a.pt")
    other = killed_write(tmp_path / "a.pt.json")
    atomic_write_bytes(tmp_path / "a.pt", b"done")
    assert temps(tmp_path) == [other]  # only a.pt's own leftovers: a.pt.json's stays for its writer


def test_aggregate_after_a_killed_aggregate_leaves_no_temp_file(seeds: Path, tmp_path: Path) -> None:
    shutil.copytree(seeds / "global", tmp_path / "global")
    shutil.copy(seeds / "update.pt", tmp_path)
    killed_write(tmp_path / "global" / "global-0001.pt")
    killed_write(tmp_path / "global" / "global-0001.json")
    outcome, code, err = harness.run_command(("aggregate", "update.pt", "--global", "global"), tmp_path, 120)
    assert (outcome, code) == ("ok", 0), err
    assert (tmp_path / "global" / "global-0001.pt").is_file()
    assert temps(tmp_path / "global") == []


def test_ingest_after_a_killed_ingest_leaves_no_staging_or_temp_file(seeds: Path, tmp_path: Path) -> None:
    for name in ("one.mcap", "one.bag", "forgevla.toml"):
        shutil.copy(seeds / name, tmp_path)
    assert harness.run_command(("ingest", "one.mcap", "--out", "ds"), tmp_path, 120)[:2] == ("ok", 0)
    staged = tmp_path / "ds" / ".staging" / "episode-abc.parquet"
    staged.parent.mkdir()
    staged.write_bytes(b"half an episode")  # what a killed ingest's worker leaves
    killed_write(tmp_path / "ds" / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    killed_write(tmp_path / "ds" / "annotate-report.json")
    outcome, code, err = harness.run_command(("ingest", "one.bag", "--out", "ds"), tmp_path, 120)
    assert (outcome, code) == ("ok", 0), err
    assert not (tmp_path / "ds" / ".staging").exists()
    assert temps(tmp_path / "ds" / "meta") == [] and temps(tmp_path / "ds") == []
    assert json.loads((tmp_path / "ds" / "meta" / "info.json").read_text())["format"] == "forgevla-dataset"


def _modes(folder: Path) -> dict[str, int]:
    """The permission bits of every file forgevla wrote (locks aside: they hold no data)."""
    return {
        str(p.relative_to(folder)): stat.S_IMODE(p.stat().st_mode)
        for p in folder.rglob("*")
        if p.is_file() and not p.name.endswith(".lock")
    }


@pytest.mark.parametrize(("umask", "private", "mode"), [(0o022, False, 0o644), (0o077, False, 0o600),
                                                         (0o022, True, 0o600), (0o002, False, 0o664)])  # fmt: skip
def test_files_get_the_umasks_mode_or_0600_when_private(
    seeds: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, umask: int, private: bool, mode: int
) -> None:
    for name in ("one.mcap", "forgevla.toml", "update.pt", "c.pt"):
        shutil.copy(seeds / name, tmp_path)
    shutil.copytree(seeds / "global", tmp_path / "global")
    shutil.copytree(seeds / "triplets", tmp_path / "triplets")
    if private:
        monkeypatch.setenv(PRIVATE_ENV, "1")
    commands = [
        ("aggregate", "update.pt", "--global", "global", "--out", "server/global-0001.pt"),
        ("local-round", "triplets", "--global", "global", "--out", "site/u.pt", "--client", "b", *corpus.QUICK_ROUND),
        ("ingest", "one.mcap", "--out", "episodes"),
        ("annotate", "one.mcap", "--out", "annotated", "-j", "1"),
    ]
    old = os.umask(umask)
    try:
        for args in commands:
            outcome, code, err = harness.run_command(args, tmp_path, 120)
            assert (outcome, code) == ("ok", 0), err
    finally:
        os.umask(old)
    written = {}
    for folder in ("server", "site", "episodes", "annotated"):
        written.update({f"{folder}/{k}": v for k, v in _modes(tmp_path / folder).items()})
    assert {"server/global-0001.pt", "server/global-0001.json", "site/u.pt", "episodes/meta/info.json",
            "episodes/meta/episodes/chunk-000/file-000.parquet", "episodes/data/chunk-000/file-000.parquet",
            "annotated/annotate-report.json", "annotated/data/chunk-000/file-000.parquet"} <= set(written)  # fmt: skip
    assert {k: oct(v) for k, v in written.items() if v != mode} == {}
