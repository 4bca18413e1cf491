"""Benchmark: instruction-classifier annotation accuracy (paper Table 4) and annotation throughput.

On `tabletop-goal` (16 tasks, one arrangement as in LIBERO-Goal; `--suite tabletop-goal-shuffled` for the
harder variant with a new arrangement every episode), in one run:
  data        - a public seed pool of 20 annotated episodes per task (`forgevla simulate --annotated`,
                seed 7) and held-out site logs, 10 per task (`forgevla simulate`, ROS2 mcap, seed 1000);
                generated once into the work folder and reused;
  accuracy    - for p = 0.9, 0.5, 0.2, 0.1 and one-per-task: `forgevla train-classifier --fraction p`
                (compact backbone, defaults) then `forgevla annotate site-logs/ --labels ...
                --min-confidence 0` (raw logs ingested on the fly); episode-level accuracy against the
                simulator's ground truth, next to the paper's LIBERO-Goal figures; training time;
  throughput  - `annotate` of the ingested site episodes (decode, windows, batched inference, copy,
                commit) in episodes/s, against the bare forward pass of the same model over the same
                windows as pre-built tensors, same batch size, same threads; back-to-back pairs.
Not a test.

    python pipelines/bench/classifier.py [--suite tabletop-goal] [--work DIR] [--pairs 3] [--only 0.5,odpt]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")

from benchutil import forgevla

PAPER = {"0.9": 98.3, "0.5": 98.0, "0.2": 92.3, "0.1": 83.6, "odpt": 76.7}
TOML = """[ingest]
cameras = ["/camera/taskview/image_raw/compressed:taskview"]
actions = ["/action"]
states = ["/joint_states:position", "/eef_pose"]
rate = 20
"""


def make_data(work: Path, suite: str) -> None:
    work.mkdir(parents=True, exist_ok=True)
    (work / "forgevla.toml").write_text(TOML)
    if not (work / "seed-pool" / "meta" / "episodes.parquet").exists() or len(_rows(work / "seed-pool")) < 320:
        forgevla("simulate", "--suite", suite, "--episodes", "320", "--seed", "7", "--annotated",
                 "--out", "seed-pool", cwd=work)  # fmt: skip
    if len(list((work / "site-logs").glob("episode_*"))) < 160:
        forgevla("simulate", "--suite", suite, "--episodes", "160", "--seed", "1000", "--out", "site-logs",
                 cwd=work)  # fmt: skip
    if not (work / "site-episodes" / "meta" / "episodes.parquet").exists():
        forgevla("ingest", "site-logs", "--out", "site-episodes", cwd=work)


def _rows(root: Path) -> list:
    from forgevla_cli.dataset.reader import open_dataset

    return open_dataset(root).rows


def accuracy(work: Path, setting: str) -> dict:
    clf = work / f"classifier-{setting}.pt"
    flags = ["--one-per-task"] if setting == "odpt" else ["--fraction", setting]
    started = time.perf_counter()
    if clf.exists():
        clf.unlink()
    report = json.loads(forgevla("train-classifier", "seed-pool", "--out", clf.name, *flags, "--json", cwd=work))
    train_s = time.perf_counter() - started
    out = work / f"triplets-{setting}"
    shutil.rmtree(out, ignore_errors=True)
    args = ["annotate", "site-logs", "--out", out.name, "--classifier", clf.name, "--labels", "site-logs/labels.json"]
    summary = json.loads(forgevla(*args, "--min-confidence", "0", "--json", cwd=work))
    return {
        "setting": setting,
        "seed_episodes": report["episodes"]["train"] + report["episodes"]["val"],
        "val_accuracy": report["val_accuracy"],
        "epochs": report["epochs_run"],
        "train_s": train_s,
        "accuracy": summary["accuracy"],
        "episodes": summary["labelled_episodes"],
    }


def throughput(work: Path, setting: str, pairs: int) -> list[tuple[float, float]]:
    import torch

    from forgevla_cli.dataset.reader import open_dataset
    from forgevla_cli.jobs.annotate import AnnotateOptions, annotate
    from forgevla_cli.logs.episode import ExtractOptions
    from forgevla_cli.models.classifier import frame_offsets, load_classifier, window_starts
    from forgevla_cli.models.inputs import episode_inputs, window_batch

    torch.set_num_threads(2)
    clf_path = work / f"classifier-{setting}.pt"
    clf = load_classifier(clf_path)
    ds = open_dataset(work / "site-episodes")
    offsets = frame_offsets(clf.window, clf.frames)
    # the floor: the same windows, decoded beforehand, through the bare model
    inputs = [
        episode_inputs(ep.encoded_images[clf.camera], ep.actions, clf.image_size, clf.action_mean, clf.action_std)
        for ep in ds.episodes()
    ]
    windows = [(e, s) for e, ep in enumerate(inputs) for s in window_starts(len(ep), clf.window, clf.stride)]
    batches = [
        window_batch(inputs, windows[i : i + 64], clf.window, offsets, clf.reference)
        for i in range(0, len(windows), 64)
    ]
    out = []
    for _ in range(pairs):
        start = time.perf_counter()
        with torch.inference_mode():
            for images, actions in batches:
                clf.model(images, actions)
        bare = len(inputs) / (time.perf_counter() - start)
        with tempfile.TemporaryDirectory(dir=work) as tmp:
            start = time.perf_counter()
            annotate([work / "site-episodes"], Path(tmp) / "t", clf, clf_path, ExtractOptions(),
                     AnnotateOptions(min_confidence=0.0))  # fmt: skip
            ours = len(inputs) / (time.perf_counter() - start)
        out.append((bare, ours))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--suite", default="tabletop-goal", choices=["tabletop-goal", "tabletop-goal-shuffled"])
    ap.add_argument("--work", type=Path, help="data and models (default build/bench/classifier-SUITE)")
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--only", default="0.9,0.5,0.2,0.1,odpt", help="settings to train and score")
    ap.add_argument("--throughput-only", action="store_true", help="reuse classifier-0.5.pt; measure throughput")
    args = ap.parse_args()
    work = (args.work or Path(f"build/bench/classifier-{args.suite}")).resolve()
    machine = f"{platform.machine()} {platform.processor() or ''}".strip()
    print(f"# {args.suite}; {machine}, {os.cpu_count()} cores, Python {platform.python_version()}")
    make_data(work, args.suite)
    rows = []
    for setting in [] if args.throughput_only else args.only.split(","):
        row = accuracy(work, setting)
        rows.append(row)
        print(json.dumps(row), flush=True)
    if rows:
        table(rows)
    setting = "0.5" if "0.5" in args.only.split(",") else args.only.split(",")[0]
    pairs = throughput(work, setting, args.pairs)
    ratios = [ours / bare for bare, ours in pairs]
    print(f"\nthroughput (classifier {setting}, {len(_rows(work / 'site-episodes'))} episodes, 2 threads):")
    print(f"  bare forward {statistics.median(b for b, _ in pairs):.1f} episodes/s, annotate "
          f"{statistics.median(o for _, o in pairs):.1f} episodes/s, ratio {statistics.median(ratios):.2f} "
          f"({min(ratios):.2f}-{max(ratios):.2f})")  # fmt: skip


def table(rows: list[dict]) -> None:
    print("\n| p | seed episodes | epochs | train time | annotation accuracy | paper (LIBERO-Goal) |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        name = "one per task" if r["setting"] == "odpt" else r["setting"]
        print(f"| {name} | {r['seed_episodes']} | {r['epochs']} | {r['train_s'] / 60:.1f} min | "
              f"{100 * r['accuracy']:.1f}% ({r['episodes']} episodes) | {PAPER[r['setting']]}% |")  # fmt: skip


if __name__ == "__main__":
    main()
