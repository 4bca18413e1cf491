"""A short seeded fuzz run over every reader and loader, through the real commands: no traceback, no
hang, no crash, no write outside the outputs, every error one line (see :mod:`tests.fuzz.harness`)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.cli.test_cli import run
from tests.fuzz import corpus, harness

INPUTS = 3 * len(harness.CASES)  # every case three times: ~70 inputs, ~25 s on a busy 2-core machine


@pytest.fixture(scope="session")
def seeds(tmp_path_factory: pytest.TempPathFactory) -> Path:
    harness.preload()
    return corpus.build(tmp_path_factory.getbasetemp() / "fuzz-corpus", run)


def test_every_case_succeeds_on_its_unmutated_file(seeds: Path, tmp_path: Path) -> None:
    bad = [(c.kind, " ".join(c.args), o, d[-500:]) for c, o, d in harness.baseline(seeds, tmp_path) if o != "ok"]
    assert bad == []


def test_mutated_inputs_give_success_or_one_error_line(seeds: Path, tmp_path: Path) -> None:
    stats = harness.fuzz(seeds, tmp_path, seed=16, inputs=INPUTS, keep=tmp_path / "findings")
    assert stats.inputs == INPUTS
    assert stats.by_class["clean-error"] > INPUTS // 3  # the mutations do reach the readers' checks
    findings = [(f.kind, f.mutator, f.outcome, " ".join(f.args), f.detail[-700:]) for f in stats.findings]
    assert [f for f in findings if f[2] != "known"] == []


def test_the_classes_are_told_apart(tmp_path: Path) -> None:
    assert harness.classify(0, "") == "ok"
    assert harness.classify(1, "ERROR: x.bag: truncated\n") == "clean-error"
    assert harness.classify(2, "ERROR: bad flag\n") == "clean-error"
    assert harness.classify(1, "ERROR: a\nERROR: b\n") == "messy-error"
    assert harness.classify(1, "Traceback (most recent call last):\nKeyError: 'x'\n") == "traceback"
    assert harness.classify(99, "") == "traceback"
    work = tmp_path / "w"
    work.mkdir()
    assert harness.run_command(("inspect", "missing.bag"), work, 30)[0] == "clean-error"
    before = harness.snapshot(tmp_path)
    (tmp_path / "elsewhere.txt").write_text("x")
    (work / "out").mkdir()
    assert harness.stray(before, harness.snapshot(tmp_path), ("w/out",)) == ["elsewhere.txt"]
