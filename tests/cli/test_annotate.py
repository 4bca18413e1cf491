"""train-classifier and annotate through the command line, on logs whose task is visible by construction."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from forgevla_cli.dataset.reader import open_dataset
from tests.cli.test_cli import run
from tests.conftest import TASK_TOML, write_task_logs


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A classifier trained on 3 tasks x 4 seed logs (ingested on the fly through forgevla.toml)."""
    root = tmp_path_factory.mktemp("classifier")
    labels = write_task_logs(root / "seed-logs", tasks=3, per_task=4, seed=1)
    (root / "forgevla.toml").write_text(TASK_TOML)
    code, out, err = run(
        "train-classifier", "seed-logs", "--labels", labels, "--out", "c.pt", "--epochs", "6", "--val-fraction",
        "0.25", "-j", "1", "--plot", "plots", "--json", cwd=root,
    )  # fmt: skip
    assert code == 0, err
    assert json.loads(out)["out"] == "c.pt"
    return root, root / "c.pt"


def test_training_reaches_high_accuracy_on_a_separable_seed_set(trained: tuple[Path, Path]) -> None:
    root, _ = trained
    report = json.loads((root / "c.json").read_text())
    assert report["episodes"] == {"seed": 12, "train": 9, "val": 3}
    assert report["val_accuracy"] == 1.0 and report["train_accuracy"] == 1.0
    assert sum(map(sum, report["confusion"])) == 3 and report["confusion_split"] == "val"
    assert report["trainable_parameters"] == report["total_parameters"] > 0
    assert report["instructions"] == ["do task 0", "do task 1", "do task 2"]
    assert (root / "plots" / "confusion.png").stat().st_size > 1000
    assert (root / "plots" / "learning-curves.png").stat().st_size > 1000


def test_annotate_short_form_in_a_site_folder(trained: tuple[Path, Path], tmp_path: Path) -> None:
    _, clf = trained
    site = tmp_path / "site"
    labels = write_task_logs(site / "logs", tasks=3, per_task=3, seed=7)
    shutil.copy(labels, site / "truth.json")
    labels.unlink()
    (site / "forgevla.toml").write_text(TASK_TOML + f'\n[annotate]\nclassifier = "{clf}"\n')
    code, out, err = run("annotate", "logs/", "--out", "triplets/", cwd=site)
    assert code == 0, err
    assert "9 episodes annotated, 0 rejected" in err
    ds = open_dataset(site / "triplets")
    assert ds.instructions == ["do task 0", "do task 1", "do task 2"]
    truth = {e["log"]: e["instruction"] for e in json.loads((site / "truth.json").read_text())["episodes"]}
    assert all(r["task"] == truth[Path(r["source"]).name] for r in ds.rows)
    assert all(0.5 <= r["task_confidence"] <= 1.0 for r in ds.rows)
    report = json.loads((site / "triplets" / "annotate-report.json").read_text())
    assert report["per_instruction"] == {"do task 0": 3, "do task 1": 3, "do task 2": 3}
    assert sum(report["confidence_histogram"]["counts"]) == 9
    # labels -> accuracy and a confusion matrix; a re-run skips everything and keeps the dataset
    before = (site / "triplets" / "meta" / "episodes.parquet").read_bytes()
    code, out, err = run("annotate", "logs/", "--out", "triplets/", "--labels", "truth.json", "--json", cwd=site)
    assert code == 0, err
    summary = json.loads(out)
    assert summary["accuracy"] == 1.0 and summary["sources"] == {"skipped": 9}
    assert summary["confusion"] == [[3, 0, 0], [0, 3, 0], [0, 0, 3]]
    assert (site / "triplets" / "meta" / "episodes.parquet").read_bytes() == before


def test_confidence_rejection_and_resume_from_an_episodes_dataset(trained: tuple[Path, Path], tmp_path: Path) -> None:
    _, clf = trained
    write_task_logs(tmp_path / "logs", tasks=3, per_task=2, seed=3)
    (tmp_path / "forgevla.toml").write_text(TASK_TOML)
    assert run("ingest", "logs", "--out", "episodes", "-j", "1", cwd=tmp_path)[0] == 0
    # nothing reaches confidence 1.0: every episode is left out and listed, nothing is written
    code, out, err = run("annotate", "episodes", "--out", "all-rejected", "--classifier", clf,
                         "--min-confidence", "1", "--json", cwd=tmp_path)  # fmt: skip
    assert code == 0, err
    summary = json.loads(out)
    assert summary["accepted"] == 0 and summary["rejected"] == 6
    assert {r["reason"].split()[0] for r in summary["rejected_episodes"]} == {"confidence"}
    assert not (tmp_path / "all-rejected" / "meta" / "episodes.parquet").exists()
    # a re-run does not classify them again
    code, out, _ = run("annotate", "episodes", "--out", "all-rejected", "--classifier", clf,
                       "--min-confidence", "1", "--json", cwd=tmp_path)  # fmt: skip
    assert json.loads(out)["this_run"]["episodes"] == 0 and json.loads(out)["rejected"] == 6
    # annotate part of the archive, then all of it: the second run adds only the rest
    part = tmp_path / "part"
    shutil.copytree(tmp_path / "episodes", part)
    code, _, err = run("annotate", "episodes", "--out", "triplets", "--classifier", clf, cwd=tmp_path)
    assert code == 0, err
    first = open_dataset(tmp_path / "triplets").rows
    code, out, _ = run("annotate", "episodes", "--out", "triplets", "--classifier", clf, "--json", cwd=tmp_path)
    assert json.loads(out)["this_run"]["episodes"] == 0
    assert open_dataset(tmp_path / "triplets").rows == first and len(first) == 6
    # other annotation settings into the same folder are refused
    code, _, err = run("annotate", "episodes", "--out", "triplets", "--classifier", clf, "--min-confidence", "0.9",
                       cwd=tmp_path)  # fmt: skip
    assert code == 1 and "other" in err and err.count("\n") == 1


def test_bad_input_is_one_line(trained: tuple[Path, Path], tmp_path: Path) -> None:
    _, clf = trained
    (tmp_path / "forgevla.toml").write_text(TASK_TOML)
    write_task_logs(tmp_path / "short", tasks=1, per_task=1, frames=5)
    write_task_logs(tmp_path / "seed", tasks=2, per_task=2)
    (tmp_path / "instr.txt").write_text("do task 0\ndo task 1\ndo task 2\n")
    (tmp_path / "swapped.txt").write_text("do task 0\ndo task 2\ndo task 1\n")
    cases = [
        (("annotate", "short", "--out", "t1", "--classifier", clf), "shorter than the classifier's window", 1),
        (("annotate", "short", "--out", "t2"), "no classifier", 2),
        (("annotate", "short", "--out", "t3", "--classifier", "forgevla.toml"), "not a forgevla classifier", 1),
        (("annotate", "short", "--out", "t4", "--classifier", clf, "--instructions", "swapped.txt"), "do not match", 2),
        (("train-classifier", "seed", "--labels", "seed/labels.json", "--instructions", "instr.txt", "--out", "x.pt"),
         "no episode of 1 instruction(s), e.g. 'do task 2'", 1),
        (("train-classifier", "short", "--labels", "short/labels.json", "--out", "x.pt"), "shorter than one window", 1),
        (("train-classifier", "seed", "--out", "x.pt"), "need --labels", 2),
    ]  # fmt: skip
    for args, message, want in cases:
        code, _, err = run(*args, cwd=tmp_path)
        assert code == want, (args, err)
        assert message in err and err.count("ERROR") == 1, (args, err)
    assert not (tmp_path / "x.pt").exists()
    for t in ("t2", "t3", "t4"):
        assert not (tmp_path / t).exists()
    # an episodes dataset without episodes
    assert run("ingest", "seed", "--out", "episodes", "-j", "1", cwd=tmp_path)[0] == 0
    (tmp_path / "empty" / "meta").mkdir(parents=True)
    shutil.copy(tmp_path / "episodes" / "meta" / "info.json", tmp_path / "empty" / "meta" / "info.json")
    code, _, err = run("annotate", "empty", "--out", "t5", "--classifier", clf, cwd=tmp_path)
    assert code == 1 and "empty: holds no episodes" in err and err.count("ERROR") == 1
