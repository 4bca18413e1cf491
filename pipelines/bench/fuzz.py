"""Benchmark: the fuzz harness of `tests/fuzz/` run longer, over every reader and loader.

Real seed files (logs of every format, a dataset, the same dataset as another LeRobot v3.0 writer leaves
it, a classifier, a checkpoint, an update, a site's optimiser state, labels and a forgevla.toml) are built
once into the work folder by forgevla's own commands (again with --fresh, or when the corpus changed);
then inputs are mutated (truncations, bit flips, byte runs, 0xFFFFFFFF lengths, field deletions/swaps/odd
values; for LeRobot datasets info.json values, parquet columns and cells, frame times, non-finite values,
other frames and missing files; for optimiser states the round, the client, AdamW's hyper-parameters,
steps and moments) and run through the command that reads them, each in a forked child with a time
limit, round-robin over the cases of `tests/fuzz/harness.py`. Prints the date, the machine, inputs per
second and the outcomes by class and by input kind; every bad input is kept in WORK/findings with the
command and what happened. Not a test (`tests/fuzz/` is).

    python pipelines/bench/fuzz.py [--seconds 120 | --inputs N] [--seed 1] [--work build/bench/fuzz] [--fresh]
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import shutil
import sys
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("FORGEVLA_TORCH_THREADS", "1")


def table(stats: object) -> str:
    """Outcomes by input kind (rows) and class (columns), as a Markdown table."""
    from tests.fuzz.harness import CLASSES

    by_kind: dict[str, Counter[str]] = stats.by_kind  # type: ignore[attr-defined]
    classes = [c for c in CLASSES if any(k[c] for k in by_kind.values())]
    lines = ["| input | inputs | " + " | ".join(classes) + " |", "|---|---|" + "---|" * len(classes)]
    for kind, counts in by_kind.items():
        lines.append(f"| {kind} | {sum(counts.values())} | " + " | ".join(str(counts[c]) for c in classes) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, help="Run this long [default: 120 unless --inputs].")
    parser.add_argument("--inputs", type=int, help="Run this many inputs.")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--timeout", type=float, default=20.0, help="Seconds per input before it is a hang.")
    parser.add_argument("--work", type=Path, default=Path("build/bench/fuzz"))
    parser.add_argument("--fresh", action="store_true", help="Build the seed files again.")
    args = parser.parse_args()
    seconds = args.seconds if args.seconds is not None or args.inputs is not None else 120.0

    from tests.cli.test_cli import run
    from tests.fuzz import corpus, harness

    harness.preload()
    if args.fresh:
        shutil.rmtree(args.work / "seeds", ignore_errors=True)
    seeds = corpus.build(args.work / "seeds", run)
    shutil.rmtree(args.work / "findings", ignore_errors=True)
    stats = harness.fuzz(seeds, args.work / "scratch", args.seed, args.inputs, seconds, args.timeout,
                         keep=args.work / "findings")  # fmt: skip
    when = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    print(f"{when}; {platform.machine()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}, "
          f"Python {platform.python_version()}, seed {args.seed}")  # fmt: skip
    print(f"{stats.inputs} inputs in {stats.seconds:.0f} s: {stats.inputs / stats.seconds:.1f} inputs/s")
    print("by class: " + ", ".join(f"{c} {stats.by_class[c]}" for c in harness.CLASSES if stats.by_class[c]))
    print(table(stats))
    for f in stats.findings:
        last = f.detail.strip().splitlines()[-1] if f.detail.strip() else ""
        print(f"- {f.outcome}: {f.kind} ({f.mutator}) forgevla {f.args[0]}: {last[:200]}  [{f.saved}]")
    sys.exit(1 if stats.bad else 0)


if __name__ == "__main__":
    main()
