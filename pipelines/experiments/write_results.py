"""Write pipelines/experiments/RESULTS.md from the committed results alone (`make reports` runs it).

    python pipelines/experiments/write_results.py            # from HEAD's files, into RESULTS.md
    python pipelines/experiments/write_results.py --check    # exit 1 if RESULTS.md differs from that
    python pipelines/experiments/write_results.py --worktree # from the working tree's files instead

"Committed" is HEAD's `pipelines/experiments` (extracted with `git archive` into a temporary folder), so a
grid still writing its seed folders, or results not yet committed, change nothing here. Every grid file
under `grids/` is reported, the one-seed recipe grids beside this file as history; the text itself is
:func:`forgevla_cli.experiment.narrative.markdown`'s."""

from __future__ import annotations

import argparse
import io
import re
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

from forgevla_cli.errors import ForgevlaError
from forgevla_cli.experiment.config import load_experiment
from forgevla_cli.experiment.narrative import Figure, Grid, HistoryFile, markdown
from forgevla_cli.experiment.report import finished_rows, load_summary
from forgevla_cli.fsutil import atomic_write_bytes

REPO = Path(__file__).resolve().parents[2]
EXP = "pipelines/experiments"
HISTORY_GRIDS = ("reach-recipe-p1", "reach-recipe-p3", "reach-recipe-p5")
"""The one-seed recipe grids of 2026-12-16 (grid files beside this script, results under results/)."""
HISTORY_FILES = {
    "libero-goal-centralized-round4.json": "`forgevla evaluate` of a centralized checkpoint of the first "
    "libero-goal run, whose data was discarded (its push-the-plate demonstrations all failed)",
    "libero-goal-centralized-round5.json": "the same, the next round's checkpoint",
    "libero-goal-centralized-round6.json": "the same, the round after",
    "libero-goal-centralized-round6-cooldown.json": "the same checkpoint after one cosine cooldown round, "
    "trained by a script outside the grid",
    "libero-goal-expert-task5.json": "the reworked push-the-plate expert rolled out from init states 0-19 "
    "(a check of the expert, no policy)",
    "recipes.json": "`recipe_sweep.py` on an earlier `make demo`'s triplets (one seed per recipe)",
}
"""Committed files that are no result of the current grids: listed with their commit, no figure quoted."""


def header_command(text: str, name: str) -> str:
    """The grid file's own command line for its grid: the first header comment that runs it, with its
    continuation lines, without the trailing note."""
    lines = [line.lstrip("#").strip() for line in text.splitlines() if line.startswith("#")]
    for i, line in enumerate(lines):
        if re.match(rf"forgevla experiment \S*{re.escape(name)}\.toml", line):
            parts = [line]
            while parts[-1].endswith("\\") and i + 1 < len(lines):
                i += 1
                parts[-1] = parts[-1][:-1].rstrip()
                parts.append(lines[i])
            return re.split(r"\s{2,}\(", " ".join(parts))[0].strip()
    return f"forgevla experiment {EXP}/grids/{name}.toml --out {EXP}/results/{name}"


def commit_of(repo: Path, path: str) -> str:
    """The short hash and date of the last commit that touched ``path`` ("not committed" if none)."""
    try:
        out = subprocess.run(["git", "-C", str(repo), "log", "-1", "--format=%h, %cs", "--", path],
                             capture_output=True, text=True, check=True).stdout.strip()  # fmt: skip
    except (OSError, subprocess.CalledProcessError):
        return "an unknown commit"
    return out or "no commit"


def grid(root: Path, toml: Path, history: str = "") -> Grid:
    """One grid file and what its committed folder holds."""
    cfg = load_experiment(toml)
    name = toml.stem
    folder = root / EXP / "results" / name
    summary, started, waiting = None, False, {}
    if (folder / "results.json").exists():
        summary = load_summary(folder)
        for seed in cfg.seed_list:  # rows a seed finished after the grid's results.json was written
            held = set(summary["per_seed"].get(str(seed), {}))
            extra = [r for r in finished_rows(cfg.for_seed(seed), folder / f"seed-{seed}") if r not in held]
            if extra:
                waiting[seed] = tuple(extra)
    elif (folder / "config.json").exists():
        try:
            summary = load_summary(folder)
        except ForgevlaError:
            if any(finished_rows(cfg.for_seed(s), folder / f"seed-{s}") for s in cfg.seed_list):
                raise
            started = True
    return Grid(
        name=name,
        suite=cfg.suite,
        config=str(toml.relative_to(root)),
        command=header_command(toml.read_text(), name),
        planned=tuple(m.name for m in cfg.grid()),
        seeds=cfg.seed_list,
        summary=summary,
        started=started,
        waiting=waiting,
        history=history,
    )


def figure(root: Path, md: Path) -> Figure | None:
    """A `forgevla experiment compare` table: its command (its first line), the grids it names, its plot."""
    m = re.match(r"Written by `(forgevla experiment compare [^`]*)`", md.read_text())
    if m is None:
        return None
    command = m.group(1)
    grids = tuple(re.findall(r"results/([\w.-]+)", command))
    plot = re.search(r"--plot (\S+\.png)", command)
    png = plot.group(1).removeprefix(f"{EXP}/") if plot else ""
    return Figure(str(md.relative_to(root / EXP)), command, grids, png)


def page(root: Path, repo: Path) -> str:
    """RESULTS.md from the files under ``root`` (a checkout's or an extracted commit's); ``repo`` for the
    history's commits."""
    grids = [grid(root, t) for t in sorted((root / EXP / "grids").glob("*.toml"))]
    grids += [grid(root, root / EXP / f"{n}.toml", commit_of(repo, f"{EXP}/results/{n}/results.json"))
              for n in HISTORY_GRIDS if (root / EXP / f"{n}.toml").exists()]  # fmt: skip
    figures = [f for md in sorted((root / EXP / "figures").glob("*.md")) if (f := figure(root, md))]
    history = [HistoryFile(f"{EXP}/{n}", commit_of(repo, f"{EXP}/{n}"), what)
               for n, what in HISTORY_FILES.items() if (root / EXP / n).exists()]  # fmt: skip
    return markdown(grids, figures, history)


def committed(repo: Path, dest: Path) -> Path:
    """HEAD's pipelines/experiments extracted under ``dest`` (returned as the root to read from)."""
    tar = subprocess.run(["git", "-C", str(repo), "archive", "--format=tar", "HEAD", EXP],
                         capture_output=True, check=True).stdout  # fmt: skip
    with tarfile.open(fileobj=io.BytesIO(tar)) as archive:
        archive.extractall(dest, filter="data")
    return dest


def generate(repo: Path = REPO, worktree: bool = False) -> str:
    """The page from HEAD's committed files (``worktree``: from the files as they are on disk)."""
    if worktree:
        return page(repo, repo)
    with tempfile.TemporaryDirectory() as tmp:
        return page(committed(repo, Path(tmp)), repo)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=REPO / EXP / "RESULTS.md", help="the page to write")
    parser.add_argument("--check", action="store_true", help="write nothing; exit 1 if --out differs")
    parser.add_argument("--worktree", action="store_true", help="read the working tree, not HEAD")
    args = parser.parse_args(argv)
    try:
        text = generate(REPO, args.worktree)
    except (ForgevlaError, subprocess.CalledProcessError, OSError) as err:
        detail = err.stderr.decode().strip() if isinstance(err, subprocess.CalledProcessError) else str(err)
        print(f"write_results: {detail}", file=sys.stderr)
        return 2
    if args.check:
        same = args.out.exists() and args.out.read_text() == text
        if not same:
            print(f"{args.out}: differs from the committed results' page; run make reports", file=sys.stderr)
        return 0 if same else 1
    atomic_write_bytes(args.out, text.encode())
    return 0


if __name__ == "__main__":
    sys.exit(main())
