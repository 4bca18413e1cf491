"""pipelines/experiments/RESULTS.md: the committed page is the generator's output on the committed results
(so no figure on it can go stale), its words follow the verdicts, and a grid not run or still running
says what is missing and the command that continues it."""

from __future__ import annotations

import importlib.util
import json
import shutil
import subprocess
from dataclasses import asdict
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

from forgevla_cli.experiment import narrative
from forgevla_cli.experiment.report import build_summary
from tests.analysis.test_experiment_stats import CFG, per_seed, result, with_controls

REPO = Path(__file__).resolve().parents[2]


def script() -> ModuleType:
    spec = importlib.util.spec_from_file_location("write_results", REPO / "pipelines/experiments/write_results.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def in_git() -> bool:
    if shutil.which("git") is None:
        return False
    done = subprocess.run(["git", "-C", str(REPO), "rev-parse", "HEAD"], capture_output=True)
    return done.returncode == 0


@pytest.mark.skipif(not in_git(), reason="needs the repository's git history (the committed results)")
def test_committed_page_is_the_generators_output_on_the_committed_results() -> None:
    """RESULTS.md as checked in equals what write_results.py writes from HEAD's results: a figure the
    results no longer give fails here (run `make reports`)."""
    text = script().generate(REPO)
    page = (REPO / "pipelines/experiments/RESULTS.md").read_text()
    assert page == text, "pipelines/experiments/RESULTS.md is stale: run make reports and commit it"
    assert "## tabletop-reach" in text and "## tabletop-goal" in text and "## LIBERO-Goal" in text
    assert "### `reach-headline`: the headline grid" in text and "### `reach-claims`" in text


def grid(summary: dict[str, Any] | None, **kw: Any) -> narrative.Grid:
    values: dict[str, Any] = {
        "name": "reach-headline",
        "suite": "tabletop-reach",
        "config": "pipelines/experiments/grids/reach-headline.toml",
        "command": "forgevla experiment pipelines/experiments/grids/reach-headline.toml --out x",
        "planned": tuple(summary["methods"]) if summary else ("centralized", "fedavg", "forgevla"),
        "seeds": (0, 1, 2),
        "summary": summary,
    }
    return narrative.Grid(**(values | kw))


def claim_line(verdict: str) -> str:
    summary = {"claims": [{"claim": "a > b (success rate)", "verdict": verdict, "differences": [
        {"a": "a", "b": "b", "relation": ">", "measure": "success", "seeds": 3, "mean": 0.05,
         "ci": (-0.01, 0.11) if verdict != "holds" else (0.01, 0.09), "side": None if verdict != "holds" else True},
    ]}]}  # fmt: skip
    (line,) = narrative.claim_lines(summary)
    return line


def test_the_words_follow_the_verdict() -> None:
    """A claim or difference not resolved never reads "holds"; one that does not hold says so."""
    assert "**holds**" in claim_line("holds") and "above 0" in claim_line("holds")
    unresolved = claim_line("not resolved at 95%")
    assert "holds" not in unresolved and "**not resolved at 95%**" in unresolved
    assert "not separated from 0" in unresolved
    assert "holds" not in claim_line("does not hold") and "**does not hold**" in claim_line("does not hold")
    # on constructed seeds: forgevla ties its data-free twin (not resolved), beats the server alone (holds)
    summary = build_summary(CFG, with_controls(), None)
    lines = narrative.federating_lines(summary)
    twin = next(x for x in lines if "minus forgevla-datafree" in x)
    assert "holds" not in twin and "**not resolved at 95%**" in twin
    alone = next(x for x in lines if x.startswith("- forgevla (forgevla) minus server-alone"))
    assert "+70.0 points [" in alone and alone.endswith("**holds**, forgevla is above server-alone.")
    own = next(x for x in lines if x.startswith("- fedavg-lr3 (best tuned baseline) minus local-only") and "own" in x)
    assert own.endswith("**does not hold**, fedavg-lr3 is below local-only.")  # said plainly
    page = narrative.markdown([grid(summary)], [], [])
    body = page[page.index("## tabletop-reach") : page.index("## Statistics")]
    for c in summary["claims"]:  # each claim's sentence carries its own verdict and no other
        line = next(x for x in body.splitlines() if x.startswith(f"- {c['claim']}:"))
        assert f"**{c['verdict']}**" in line
        assert ("holds" in line.replace("does not hold", "")) == (c["verdict"] == "holds")
    one = build_summary(CFG, {0: per_seed()[0]}, None)  # one seed: no interval, never a verdict but unresolved
    text = narrative.markdown([grid(one, seeds=(0,))], [], [])
    assert "one training seed" in text and "(one seed; rollouts only: [" in text
    assert "**holds**" not in text.split("## Statistics")[0] and "undecided (one seed)" in text


TOML = """# a test grid
#   forgevla experiment pipelines/experiments/grids/{name}.toml --out pipelines/experiments/results/{name} \\
#     --only centralized,fedavg --seed N --threads 1   (N = 10..12)
suite = "tabletop-reach"
seeds = [10, 11, 12]
[methods]
run = ["centralized", "fedavg", "forgevla"]
[evaluate]
episodes_per_task = 10
"""


def test_a_grid_not_run_or_still_running_prints_what_continues_it(tmp_path: Path) -> None:
    """A grid file with no folder: "not run yet" and its command; a grid whose seeds still run: the seeds
    and rows it holds, what is missing, and the command that continues it; rows missing in some seeds."""
    from forgevla_cli.experiment.config import load_experiment

    grids = tmp_path / "pipelines/experiments/grids"
    grids.mkdir(parents=True)
    for name in ("reach-claims", "goal-claims"):
        (grids / f"{name}.toml").write_text(TOML.format(name=name))
    folder = tmp_path / "pipelines/experiments/results/reach-claims"
    cfg = load_experiment(grids / "reach-claims.toml")
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps(asdict(cfg)))
    data = per_seed()
    held = {10: ("centralized", "fedavg", "forgevla"), 11: ("centralized", "fedavg")}  # seed 12: nothing yet
    for seed, rows in held.items():
        for row in rows:
            (folder / f"seed-{seed}/methods/{row}").mkdir(parents=True)
            (folder / f"seed-{seed}/methods/{row}/result.json").write_text(json.dumps(data[seed - 10][row]))
    text = script().page(tmp_path, tmp_path)
    assert (
        "Not run yet: `forgevla experiment pipelines/experiments/grids/goal-claims.toml --out "
        "pipelines/experiments/results/goal-claims --only centralized,fedavg --seed N --threads 1`." in text
    )
    section = text[text.index("### `reach-claims`") :]
    assert "**Still running**" in section and "- Seeds with no finished row yet: 12." in section
    assert "- Not finished yet: forgevla (seed 11)." in section
    assert (
        "- Continue it (finished rows are kept): `forgevla experiment pipelines/experiments/grids/reach-claims.toml "
        "--out pipelines/experiments/results/reach-claims --only centralized,fedavg,forgevla`" in section
    )
    assert "| forgevla (forgevla's row) | 10 |" in section and "| fedavg (best tuned baseline) | 10, 11 |" in section
    assert "on 1 seed(s)" in section  # forgevla - fedavg only on the seed both ran
    # the grid's results.json written, then a row added to the grid file and finished in one seed folder
    summary = build_summary(cfg, {s: {r: data[s - 10][r] for r in rows} for s, rows in held.items()}, None)
    (folder / "results.json").write_text(json.dumps(summary))
    (grids / "reach-claims.toml").write_text(
        TOML.format(name="reach-claims").replace('"forgevla"]', '"forgevla", "server-alone"]')
    )
    (folder / "seed-10/methods/server-alone").mkdir(parents=True)
    (folder / "seed-10/methods/server-alone/result.json").write_text(
        json.dumps(result([2, 2], 0.3, control="server-alone"))
    )
    section = script().page(tmp_path, tmp_path).split("### `reach-claims`")[1]
    assert "- Finished in the seed folders, not yet in the grid's results.json: server-alone (seed 10)." in section
    assert "- Not finished yet: forgevla (seed 11), server-alone (seed 11)." in section
    assert "**Still running**" not in section
    assert "--only centralized,fedavg,forgevla,server-alone`" in section  # seed 12 holds none
