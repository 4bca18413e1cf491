"""train-classifier and annotate through the command line, on logs whose task is visible by construction."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch

from forgevla_cli.dataset import format as fmt
from forgevla_cli.dataset.reader import open_dataset
from forgevla_cli.fsutil import file_sha256
from forgevla_cli.jobs.init import classifier_sha256
from tests.cli.test_cli import run
from tests.conftest import TASK_TOML, write_task_logs
from tests.test_imaging import corrupt_jpeg, noisy_jpeg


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
    before = (site / "triplets" / "meta" / "episodes" / "chunk-000" / "file-000.parquet").read_bytes()
    code, out, err = run("annotate", "logs/", "--out", "triplets/", "--labels", "truth.json", "--json", cwd=site)
    assert code == 0, err
    summary = json.loads(out)
    assert summary["accuracy"] == 1.0 and summary["sources"] == {"skipped": 9}
    assert summary["confusion"] == [[3, 0, 0], [0, 3, 0], [0, 0, 3]]
    assert (site / "triplets" / "meta" / "episodes" / "chunk-000" / "file-000.parquet").read_bytes() == before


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
    assert not (tmp_path / "all-rejected" / "meta" / "episodes" / "chunk-000" / "file-000.parquet").exists()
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


def _damage_frames(episodes: Path, episode: int, frames: list[int], how: Callable[[bytes], bytes]) -> None:
    """Rewrite frames of one stored episode in place (the manifest does not checksum data files)."""
    path = episodes / fmt.data_file(episode)
    table = pq.read_table(path)
    col = fmt.IMAGE_PREFIX + "front"
    images = [x["bytes"] for x in table.column(col).to_pylist()]
    for k in frames:
        images[k] = how(images[k])
    structs = pa.array([{"bytes": b, "path": None} for b in images], fmt.IMAGE_STRUCT)
    pq.write_table(table.set_column(table.column_names.index(col), col, structs), path)


def test_a_corrupt_frame_fails_its_source_in_one_line(trained: tuple[Path, Path], tmp_path: Path) -> None:
    _, clf = trained
    write_task_logs(tmp_path / "logs", tasks=3, per_task=1, seed=3)
    (tmp_path / "forgevla.toml").write_text(TASK_TOML)
    assert run("ingest", "logs", "--out", "episodes", "-j", "1", cwd=tmp_path)[0] == 0
    # every frame of episode 1 decodes with libjpeg's "premature end of data segment" warning
    _damage_frames(tmp_path / "episodes", 1, list(range(16)), lambda _: corrupt_jpeg(noisy_jpeg(32)))
    proc = subprocess.run(
        [sys.executable, "-m", "forgevla_cli", "annotate", "episodes", "--out", "t", "--classifier", str(clf),
         "--keep-going", "--json"],
        cwd=tmp_path, capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert proc.returncode == 1, proc.stderr
    errors = [ln for ln in proc.stderr.splitlines() if "ERROR" in ln or "Corrupt" in ln]
    assert len(errors) == 1, proc.stderr  # libjpeg's own lines never reach stderr
    assert re.fullmatch(r"ERROR: episodes: episode 1: frame \d+: Corrupt JPEG data: premature end of data segment",
                        errors[0]), errors  # fmt: skip
    summary = json.loads(proc.stdout)
    assert summary["sources"] == {"ok": 2, "failed": 1}
    assert summary["errors"] == [errors[0].removeprefix("ERROR: ")]
    assert sorted(r["episode_index"] for r in open_dataset(tmp_path / "t").rows) == [0, 1]
    # a truncated frame is refused from its markers, whether the windows show it or not; a run that
    # wrote nothing leaves no folder
    write_task_logs(tmp_path / "one", tasks=1, per_task=1, seed=4)
    assert run("ingest", "one", "--out", "cut", "-j", "1", cwd=tmp_path)[0] == 0
    _damage_frames(tmp_path / "cut", 0, [3], lambda b: b[: len(b) // 2])
    code, _, err = run("annotate", "cut", "--out", "t2", "--classifier", clf, cwd=tmp_path)
    assert code == 1 and err.count("ERROR") == 1 and not (tmp_path / "t2").exists()
    assert err.splitlines()[0] == "ERROR: cut: episode 0: frame 3: truncated JPEG (no end-of-image marker)"


def test_init_records_only_a_classifier(trained: tuple[Path, Path], tmp_path: Path) -> None:
    _, clf = trained
    assert classifier_sha256(clf) == file_sha256(clf)
    notes = tmp_path / "notes.txt"
    notes.write_text("not a classifier\n")
    other = tmp_path / "other.pt"
    torch.save({"format": {"name": "forgevla-checkpoint", "version": 1}}, other)
    (tmp_path / "instr.txt").write_text("do task 0\n")
    out = tmp_path / "global-0000.pt"
    for bad, message in [
        (notes, f"{notes}: not a torch file, not a forgevla classifier"),
        (other, f"{other}: is a 'forgevla-checkpoint' file, not a forgevla classifier"),
    ]:
        code, _, err = run("init", "--instructions", tmp_path / "instr.txt", "--seed-set", tmp_path, "--out", out,
                           "--classifier", bad)  # fmt: skip
        assert code == 1 and len(err.splitlines()) == 1 and err.startswith(f"ERROR: {message}"), err
        assert not out.exists()
