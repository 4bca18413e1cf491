"""Runs an experiment once per seed, each in ``OUT/seed-N/`` (a resumable single-seed grid), then the
summary over seeds in ``OUT/results.json`` and ``OUT/RESULTS.md``.

Seeds run in the config's order and each one's folder is complete before the next starts, so a killed
run resumes in the seed it stopped in. ``run_seed`` runs one of them alone (``--seed N``: one process per
core, each taking only its seed folder's lock); the grid's command then writes the report. Under
``vary = "training"`` the later seeds read the first seed's ``data/`` and ``init/`` where they lie
(nothing is copied); their ``config.json`` names the seed the data comes from, so a changed first seed
is refused rather than mixed in."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from forgevla_cli.errors import UsageError
from forgevla_cli.experiment.config import ExperimentConfig
from forgevla_cli.experiment.runlog import logs_wall_s, started
from forgevla_cli.experiment.runner import Experiment, check_folder_config, run_info, run_locked


def seed_folder(out: Path, seed: int) -> Path:
    return out / f"seed-{seed}"


def is_single_seed_folder(out: Path) -> bool:
    """A run folder of an older forgevla: one seed's grid in OUT itself (``data/``, ``methods/``)."""
    return (out / "methods").is_dir() or (out / "data").is_dir()


class SeedGrid:
    """The multi-seed driver; OUT holds the lock for the whole run (each seed's folder takes its own)."""

    def __init__(self, cfg: ExperimentConfig, out: Path, log: Callable[[str], None] | None = None) -> None:
        self.cfg = cfg
        self.out = out
        self._log = log

    def log(self, message: str) -> None:
        """To stderr and to OUT/experiment.log (the grid's wall time is read from its timestamps)."""
        if self._log is not None:
            self._log(message)
        with (self.out / "experiment.log").open("a") as f:
            f.write(time.strftime("%Y-%m-%d %H:%M:%S ") + message + "\n")

    def _seed_log(self, seed: int) -> Callable[[str], None]:
        """One seed's lines, prefixed with it, in the grid's log and on stderr."""

        def log(line: str) -> None:
            self.log(f"seed-{seed}: {line}")

        return log

    def run(self, only: tuple[str, ...] = ()) -> dict[str, Any]:
        if is_single_seed_folder(self.out):
            return self._run_single_seed_folder(only)
        return run_locked(self.out, lambda: self._run(only))

    def run_seed(self, seed: int, only: tuple[str, ...] = ()) -> dict[str, Any]:
        """One of the config's seeds alone, in OUT/seed-N/, beside other processes running the others
        (the grid's lock is not taken; each seed's folder takes its own). It records the grid's config in
        OUT but leaves the grid's report alone: that needs every seed, from the grid's command."""
        seeds = self.cfg.seed_list
        if seed not in seeds:
            raise UsageError(f"--seed {seed}: not among the config's seeds ({', '.join(map(str, seeds))})")
        if is_single_seed_folder(self.out):
            raise UsageError(f"{self.out}: holds a single-seed run of an older forgevla; --seed needs seed-N/ folders")
        self.out.mkdir(parents=True, exist_ok=True)
        check_folder_config(self.out, self.cfg)
        exp = Experiment(self.cfg.for_seed(seed), seed_folder(self.out, seed), self._log, self._shared(), True)
        return exp.run(only)

    def _shared(self) -> Path | None:
        """The folder whose data and round-0 model every seed reads (the first seed's, under
        vary = "training"), or None when each seed makes its own."""
        return seed_folder(self.out, self.cfg.seed_list[0]) if self.cfg.vary == "training" else None

    def _run_single_seed_folder(self, only: tuple[str, ...]) -> dict[str, Any]:
        """An older folder resumes as it was, for its one seed; more seeds need the new layout."""
        seeds = self.cfg.seed_list
        if len(seeds) > 1:
            raise UsageError(
                f"{self.out}: holds a single-seed run of an older forgevla; to add seeds, move what it holds "
                f"into {seed_folder(self.out, seeds[0])}/ (the seed it ran) or use another --out"
            )
        return Experiment(self.cfg.for_seed(seeds[0]), self.out, self._log).run(only)

    def _run(self, only: tuple[str, ...]) -> dict[str, Any]:
        from forgevla_cli.experiment.report import write_report

        check_folder_config(self.out, self.cfg)
        seeds = self.cfg.seed_list
        self.log(started(f"seeds {', '.join(map(str, seeds))} (vary = {self.cfg.vary})"))
        shared = self._shared()
        per_seed: dict[int, dict[str, Any]] = {}
        for seed in seeds:
            exp = Experiment(self.cfg.for_seed(seed), seed_folder(self.out, seed), self._seed_log(seed), shared)
            per_seed[seed] = exp.run(only)["per_seed"][str(seed)]
        self.log(f"done: {self.out / 'results.json'}, {self.out / 'RESULTS.md'}")
        logs = (seed_folder(self.out, s) / "experiment.log" for s in seeds)
        run = run_info(self.out) | {"seeds_wall_s": logs_wall_s(logs)}
        return write_report(self.cfg, self.out, per_seed, run)
