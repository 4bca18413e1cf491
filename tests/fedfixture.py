"""A small federation built once per test session through the command line: a seed set and two sites
(tabletop-reach, annotated by the simulator), a round-0 checkpoint and one update per site. Tests copy
what they change."""

from __future__ import annotations

import json
from pathlib import Path

from tests.cli.test_cli import run

FED_TASKS = ["touch the red cube", "touch the green cube", "touch the blue cube"]
FED_QUICK = ("--max-steps", "3", "--batch-size", "8", "-j", "1")


def make_fed(root: Path) -> Path:
    for name, tasks, seed in (("seed", "0,1", 7), ("site-a", "0,1", 200), ("site-b", "1,2", 300)):
        code, _, err = run("-q", "simulate", "--suite", "tabletop-reach", "--tasks", tasks, "-n", "4", "--annotated",
                           "--seed", str(seed), "--out", root / name, "-j", "1")  # fmt: skip
        assert code == 0, err
    (root / "tasks.txt").write_text("\n".join(FED_TASKS) + "\n")
    code, out, err = run("init", "--instructions", root / "tasks.txt", "--seed-set", root / "seed", "--out",
                         root / "global" / "global-0000.pt", "-j", "1", "--json", "--pretrain-epochs", "0")  # fmt: skip
    assert code == 0, err
    assert json.loads(out)["bank_source"] == "seed set"
    for site in ("a", "b"):
        code, _, err = run("local-round", root / f"site-{site}", "--global", root / "global", "--out",
                           root / "updates" / f"{site}.pt", "--client", site, *FED_QUICK)  # fmt: skip
        assert code == 0, err
    return root
