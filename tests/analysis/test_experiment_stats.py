"""The experiment's statistics against closed forms and exact enumeration, and the claims built on them
from constructed per-seed results (no training: the numbers are chosen so the verdict is known)."""

from __future__ import annotations

import math
from itertools import product
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from forgevla_cli.experiment import stats
from forgevla_cli.experiment.config import ExperimentConfig, config_from_dict
from forgevla_cli.experiment.report import load_summary, markdown
from forgevla_cli.experiment.runlog import round_seconds, wall_time
from forgevla_cli.experiment.summary import claims, difference, headline, summarize


def test_wilson_against_known_values() -> None:
    # 8 of 10: the textbook Wilson 95% interval (z = 1.959964) is [0.4902, 0.9433]
    lo, hi = stats.wilson(8, 10)
    assert lo == pytest.approx(0.4902, abs=1e-4) and hi == pytest.approx(0.9433, abs=1e-4)
    lo, hi = stats.wilson(0, 20)  # never below 0, upper end z^2 / (n + z^2)
    assert lo == 0.0 and hi == pytest.approx(1.959964**2 / (20 + 1.959964**2), abs=1e-6)
    assert stats.wilson(0, 0) == (0.0, 1.0)


def test_t_interval_closed_form() -> None:
    # values 1, 2, 3: mean 2, s = 1, t(2, 0.975) = 4.302653
    lo, hi = stats.t_interval([1.0, 2.0, 3.0])
    half = 4.302653 / math.sqrt(3)
    assert lo == pytest.approx(2 - half, abs=1e-5) and hi == pytest.approx(2 + half, abs=1e-5)
    assert stats.t_interval([5.0]) is None
    assert stats.t_interval([0.25, 0.25, 0.25]) == (0.25, 0.25)
    assert stats.paired_t([3.0, 4.0, 5.0], [2.0, 2.0, 2.0]) == pytest.approx((2 - half, 2 + half), abs=1e-5)


def test_bootstrap_of_a_constant_has_zero_width() -> None:
    # every rollout of every seed a success (or every one a failure): no replicate can differ
    assert stats.bootstrap_success([[(5, 5), (5, 5)]] * 3) == (1.0, 1.0)
    assert stats.bootstrap_success([[(0, 5), (0, 5)]] * 3) == (0.0, 0.0)
    assert stats.bootstrap_paired([[(5, 5)]] * 3, [[(0, 5)]] * 3) == (1.0, 1.0)


def test_bootstrap_over_seeds_matches_exact_enumeration() -> None:
    """With all-or-nothing tasks the rollout level is fixed, so the replicates are the seed resamples:
    their distribution is that of the mean of 3 draws with replacement, enumerated exactly."""
    seeds = [[(4, 4)], [(0, 4)], [(4, 4)]]  # success 1, 0, 1 on three seeds
    exact: dict[float, float] = {}
    for pick in product(range(3), repeat=3):
        mean = round(float(np.mean([[1, 0, 1][i] for i in pick])), 6)
        exact[mean] = exact.get(mean, 0) + 1 / 27
    rng = np.random.default_rng(0)
    reps = np.round(stats._replicates(seeds, stats._picks(3, rng, 40_000), rng), 6)
    for value, p in exact.items():
        assert np.mean(reps == value) == pytest.approx(p, abs=0.01), value
    # P(mean = 0) = 1/27 > 2.5% and P(mean < 1) = 19/27 < 97.5%: the exact percentiles are 0 and 1
    assert stats.bootstrap_success(seeds) == (0.0, 1.0)
    assert stats.bootstrap_success(seeds) == stats.bootstrap_success(seeds)  # the fixed generator seed


def test_bootstrap_covers_the_rollouts_of_one_seed() -> None:
    """One seed, 50 rollouts at 50%: the rollout-level bootstrap is about the normal interval +- 13.9 pts."""
    lo, hi = stats.bootstrap_success([[(25, 50)]])
    assert lo == pytest.approx(0.5 - 0.139, abs=0.03) and hi == pytest.approx(0.5 + 0.139, abs=0.03)
    with pytest.raises(ValueError, match="same tasks"):
        stats.bootstrap_success([[(1, 5)], [(1, 4)]])
    with pytest.raises(ValueError, match="same seeds"):
        stats.bootstrap_paired([[(1, 5)]], [[(1, 5)], [(2, 5)]])


def test_side_and_verdict_on_constructed_intervals() -> None:
    assert stats.side((0.1, 0.3), strict=True) is True
    assert stats.side((-0.3, -0.1), strict=True) is False
    assert stats.side((-0.1, 0.3), strict=True) is None
    assert stats.side((0.0, 0.0), strict=True) is None  # a measured tie: "a > b" neither shown nor refuted
    assert stats.side((0.0, 0.0), strict=False) is True  # but "a >= b" holds
    assert stats.side((-0.2, 0.0), strict=False) is None
    assert stats.side((-0.2, -1e-9), strict=False) is False
    assert stats.side(None, strict=True) is None
    assert stats.verdict([True, True]) == "holds"
    assert stats.verdict([True, None]) == "not resolved at 95%"
    assert stats.verdict([True, None, False]) == "does not hold"
    assert stats.verdict([]) == "not resolved at 95%"


CFG = ExperimentConfig(suite="tabletop-reach", seeds=(0, 1, 2), eval_episodes_per_task=10)


def result(successes: list[int], error: float, margin: float | None = None, **extra: Any) -> dict[str, Any]:
    """A method's result.json on one seed, two tasks of 10 rollouts each."""
    r = {
        "per_task": [{"task": t, "successes": k, "episodes": 10} for t, k in enumerate(successes)],
        "success_rate": sum(successes) / 20,
        "pass_at_k": {"1": sum(successes) / 20},
        "action_error": error,
        "train_s": 60.0,
        "params": 1000,
        "trainable_params": 1000,
        "rounds": [{"round": 1, "task_loss": 1.0, "norm_ratio": 1.5}],
        **{"cp": False, "ag": False, "prox_mu": 0.0, "centralized": False, "server_opt": "sgd", "server_lr": None},
        **extra,
    }
    if margin is not None:
        r |= {"margin": margin, "mean_nearest_distance": margin / 10}
    return r


def per_seed() -> dict[int, dict[str, dict[str, Any]]]:
    """centralized and forgevla always succeed, fedavg half the time, fedprox never; the ablation
    cp-only is worse than fedavg, ag-only ties it; the collapse figures spread by seed."""
    out = {}
    for s in range(3):
        out[s] = {
            "centralized": result([10, 10], 0.05, 3.0 + s, centralized=True, base="centralized"),
            "fedavg": result([5, 5], 0.2, 1.0 + 0.1 * s, base="fedavg"),
            "fedprox-0.1": result([0, 0], 0.3, 1.0 + 0.2 * s, base="fedprox-0.1", prox_mu=0.1),
            "forgevla": result([10, 10], 0.1, 2.0 - 0.5 * s, cp=True, ag=True, base="forgevla"),
            "cp-only": result([0, 1], 0.2, base="cp-only"),
            "ag-only": result([5, 5], 0.2, base="ag-only"),
            "fedavg-lr3": result([6, 6], 0.2, base="fedavg", server_lr=3.0),
        }
    return out


def test_claims_from_paired_differences() -> None:
    data = per_seed()
    methods = summarize(CFG, data)
    assert methods["fedavg"]["success_rate"] == 0.5 and methods["fedavg"]["seeds"] == [0, 1, 2]
    assert methods["forgevla"]["success_ci"] == (1.0, 1.0)  # every rollout succeeded on every seed
    lo, hi = methods["fedavg"]["success_ci"]
    assert lo < 0.5 < hi
    assert methods["fedavg"]["action_error_ci"] == (pytest.approx(0.2), pytest.approx(0.2))
    by = {c["claim"].split(" (")[0]: c for c in claims(CFG, data, methods)}
    order = by["centralized >= forgevla > fedavg > fedprox"]
    # centralized - forgevla is exactly 0 (holds for >=), the other two are far above 0
    assert [d["side"] for d in order["differences"]] == [True, True, True]
    assert order["verdict"] == "holds" and order["differences"][0]["ci"] == (0.0, 0.0)
    ablation = by["ablation: none < cp-only, ag-only < both"]
    # cp-only below fedavg: wrong side; ag-only's tie with fedavg straddles 0 (its rollouts resampled)
    assert [d["side"] for d in ablation["differences"]] == [False, None, True, True]
    assert ablation["verdict"] == "does not hold"
    margin = by["collapse: margin of fedavg, fedprox < centralized"]
    assert margin["verdict"] == "holds" and margin["differences"][0]["interval"] == "paired t over seeds"
    # forgevla - fedavg margin per seed: 1.0, 0.4, -0.2: a t interval straddling 0
    reduced = by["collapse reduced by forgevla: margin forgevla > fedavg"]
    assert reduced["verdict"] == "not resolved at 95%"
    assert reduced["differences"][0]["mean"] == pytest.approx(0.4)
    top = headline(CFG, data, methods)
    assert top is not None and (top["a"], top["b"]) == ("forgevla", "fedavg-lr3")  # the best tuned baseline
    assert top["mean"] == pytest.approx(0.4) and top["verdict"] == "holds"
    # a baseline that ran on one seed only, with a better mean there, is not set against three seeds
    data[0]["fedavgm-lr1"] = result([9, 9], 0.2, base="fedavgm", server_opt="fedavgm", server_lr=1.0)
    methods = summarize(CFG, data)
    assert methods["fedavgm-lr1"]["seeds"] == [0] and methods["fedavgm-lr1"]["success_rate"] == 0.9
    top = headline(CFG, data, methods)
    assert top is not None and top["b"] == "fedavg-lr3"
    only_one = {s: {n: r for n, r in rows.items() if n in ("forgevla", "fedavgm-lr1")} for s, rows in data.items()}
    top = headline(CFG, only_one, summarize(CFG, only_one))
    assert top is not None and top["b"] == "fedavgm-lr1" and top["seeds"] == 1  # the only baseline there is


def test_a_difference_on_one_seed_has_no_seed_interval() -> None:
    data = {0: per_seed()[0]}
    d = difference(CFG, data, "forgevla", "fedavg", "margin")
    assert d["ci"] is None and d["side"] is None and d["seeds"] == 1
    s = difference(CFG, data, "forgevla", "fedavg", "success")  # the rollouts still give one
    assert s["ci"] is not None and s["ci"][0] > 0


def test_a_claim_on_fewer_seeds_than_the_grid_says_so() -> None:
    """A method run on only some seeds (a grid still running, or --only) enters the claims on the seeds it
    has; the report names how many, so a one-seed rollout interval is not read as a three-seed one."""
    from forgevla_cli.experiment.report import build_summary

    data = per_seed()
    del data[1]["fedprox-0.1"], data[2]["fedprox-0.1"]
    text = markdown(build_summary(CFG, data, None))
    assert "fedavg - fedprox-0.1 +50.0 pts [" in text and "] (on 1 of 3 seeds)" in text
    assert "forgevla - fedavg +50.0 pts [+" in text  # three seeds: no label
    assert "centralized - fedprox-0.1 +2.0000 (no interval: one seed of 3)" in text  # the t claims too
    assert text.count("(on 1 of 3 seeds)") == 1 and text.count("one seed of 3)") == 2
    one = {0: data[0]}
    assert "of 1 seeds" not in markdown(build_summary(CFG, one, None))


def test_old_results_json_reads_as_one_seed(tmp_path: Path) -> None:
    """A results.json of an older forgevla (raw results under "methods", no counts, no per_seed) still
    makes a report: per-task counts come from the rates, the wall time from experiment.log."""
    import json
    from dataclasses import asdict

    old = {k: v for k, v in result([3, 4], 0.2, 1.0, base="fedavg").items() if k != "per_task"}
    old["per_task_success"] = [0.3, 0.4]
    cfg = asdict(config_from_dict({"suite": "tabletop-reach", "seed": 5, "eval_episodes_per_task": 10}))
    (tmp_path / "results.json").write_text(json.dumps({"config": cfg, "methods": {"fedavg": old}, "claims": []}))
    (tmp_path / "experiment.log").write_text(
        "2026-01-01 10:00:00 simulate seed-set\n2026-01-01 10:30:00 fedavg round 1\n"
        "2026-01-02 09:00:00 run started: seed 5\n2026-01-02 09:15:00 done\n"
    )
    summary = load_summary(tmp_path)
    assert summary["seeds"] == [5] and summary["methods"]["fedavg"]["success_rate"] == pytest.approx(0.35)
    assert summary["run"]["wall_s"] == 45 * 60 and summary["run"]["invocations"] == 2
    text = markdown(summary)
    assert "| fedavg |" in text and "45.0 min over 2 invocation(s)" in text


def test_wall_time_skips_the_gap_between_invocations() -> None:
    log = (
        "2026-01-01 10:00:00 run started: seeds 0, 1\n2026-01-01 10:10:00 seed-0: x\n"
        "garbage line\n2026-01-03 10:00:00 run started: seeds 0, 1\n2026-01-03 10:05:00 done\n"
    )
    assert wall_time(log) == {
        "wall_s": 900.0,
        "invocations": 2,
        "started": "2026-01-01 10:00",
        "finished": "2026-01-03 10:05",
        "torch_threads": [None, None],
    }
    assert wall_time("")["wall_s"] is None


def test_seed_logs_wall_times_add_up(tmp_path: Path) -> None:
    """A grid's time is its seed logs' times summed; a seed with no log yet or no timestamp adds nothing."""
    from forgevla_cli.experiment.runlog import logs_wall_s

    one, two, empty = tmp_path / "a.log", tmp_path / "b.log", tmp_path / "c.log"
    one.write_text("2026-01-01 10:00:00 run started: seed 0\n2026-01-01 10:02:00 done\n")
    two.write_text("2026-01-01 11:00:00 run started: seed 1\n2026-01-01 11:00:30 done\n")
    empty.write_text("no stamp here\n")
    assert logs_wall_s([one, two, empty, tmp_path / "missing.log"]) == 150.0
    assert logs_wall_s([empty, tmp_path / "missing.log"]) is None


def test_torch_threads_of_each_invocation() -> None:
    """A grid resumed on another thread count says so; a log from before the count was recorded says
    the figure is the last invocation's."""
    from forgevla_cli.experiment.report import _run_line
    from forgevla_cli.experiment.runlog import started

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        line = started("seed 0")
    finally:
        torch.set_num_threads(before)
    assert line == "run started: seed 0, 1 torch thread(s)"
    old = "2026-01-01 10:00:00 run started: seed 0\n2026-01-01 10:10:00 x\n"
    one = f"2026-01-02 10:00:00 {line}\n2026-01-02 10:05:00 x\n"
    two = one.replace(", 1 torch", ", 2 torch").replace("01-02", "01-03")
    machine = {"platform": "p", "cores": 2, "usable_cores": 2, "python": "3", "torch": "t", "torch_threads": 2}
    assert wall_time(one + two)["torch_threads"] == [1, 2]
    cases = {
        one: ", 1 torch thread(s).",
        one + two: ", torch threads 1 / 2 over its invocations.",
        old + two: ", torch threads 2 over its invocations (1 not recorded).",
        old: ", the last invocation on 2 torch thread(s).",
    }
    for log, tail in cases.items():
        assert _run_line({**wall_time(log), "machine": machine}).endswith(tail), log


def test_round_seconds_adds_up_every_invocation() -> None:
    """A run resumed between rounds reports all its rounds' training time, not the last invocation's."""
    log = (
        "2026-01-01 10:00:00 run started: seed 0\n"
        "2026-01-01 10:10:00 centralized round 1/3: task loss 0.2561 (600 s)\n"
        "2026-01-01 10:20:00 fedavg round 1/3: task loss 0.3 (50 s)\n"
        "2026-01-01 10:30:00 centralized round 2/3: task loss 0.2401 (700 s)\n"
        "2026-01-02 09:00:00 run started: seed 0\n"
        "2026-01-02 09:30:00 centralized round 2/3: task loss 0.2401 (710 s)\n"
        "2026-01-02 09:50:00 centralized round 3/3: task loss 0.2341 (1200 s)\n"
        "2026-01-02 09:51:00 centralized: rollouts, 10 per task\n"
    )
    assert round_seconds(log, "centralized", 3) == 600 + 710 + 1200
    assert round_seconds(log, "fedavg", 3) is None  # rounds 2 and 3 never logged
    assert round_seconds(log, "centralized", 5) is None  # another grid's E
    assert round_seconds(log, "central", 3) is None


def test_server_step_over_seeds() -> None:
    """The "Server step" table on the means over seeds: the best row of a swept method, the shares of
    centralized's success, the mean norm ratio."""
    from forgevla_cli.experiment.report import build_summary, step_sizes

    data = per_seed()
    data[1]["fedavg-lr3"] = result([8, 8], 0.2, base="fedavg", server_lr=3.0)  # 0.6, 0.8, 0.6: mean 2/3
    steps = step_sizes(summarize(CFG, data))
    assert steps["best"]["fedavg"] == "fedavg-lr3"
    assert steps["of_centralized"]["fedavg-lr3"] == pytest.approx(2 / 3)
    assert steps["of_centralized"]["fedavg"] == pytest.approx(0.5)
    assert steps["rows"]["fedavg-lr3"]["norm_ratio"] == pytest.approx(1.5)
    text = markdown(build_summary(CFG, data, None))
    assert "## Server step" in text and "| **fedavg-lr3** | sgd | 3 | 0 | 1 | 0.667 | 67% |" in text
    assert "## Per seed" in text and "| fedavg-lr3 | 60.0 | 80.0 | 60.0 |" in text
    assert "**holds** (centralized - forgevla +0.0 pts [+0.0, +0.0]; " in text


def test_compare_runs_side_by_side(tmp_path: Path) -> None:
    """`forgevla experiment compare`: per method, each run's success and its paired difference from the
    first run (the mean of the per-seed differences, a verdict from the interval's side); BASE* rows pick
    each run's best server lr; the varying setting labels the columns and is the plot's x."""
    from dataclasses import replace

    from forgevla_cli.experiment.compare import compare, compare_markdown, plot_compare, select_rows
    from forgevla_cli.experiment.report import build_summary

    first = per_seed()
    second = per_seed()
    for s in range(3):
        second[s]["fedavg"] = result([9, 9], 0.2, base="fedavg")  # 0.5 -> 0.9 on every seed
        second[s]["fedavg-lr3"] = result([2, 2], 0.2, base="fedavg", server_lr=3.0)
        second[s]["fedavg-lr2"] = result([7, 7], 0.2, base="fedavg", server_lr=2.0)
    del second[2]["forgevla"]  # a method that ran on fewer seeds pairs on the seeds both ran
    runs = [
        ("p1", build_summary(CFG, first, None)),
        ("p3", build_summary(replace(CFG, local_epochs=5, rounds=6), second, None)),
    ]
    out = compare(runs)
    assert out["varying"] == ["local_epochs", "rounds"]
    rows = {r["row"]: r["cells"] for r in out["rows"]}
    d = rows["fedavg"][1]["vs_first"]
    assert d["mean"] == pytest.approx(0.4) and d["verdict"] == "higher" and d["seeds"] == [0, 1, 2]
    assert rows["centralized"][1]["vs_first"]["verdict"] == "not resolved at 95%"  # 1.0 and 1.0: a tie
    assert rows["forgevla"][1]["vs_first"]["seeds"] == [0, 1]
    assert rows["fedavg*"][0]["method"] == "fedavg-lr3" and rows["fedavg*"][1]["method"] == "fedavg-lr2"
    assert rows["fedavg*"][1]["vs_first"]["mean"] == pytest.approx(0.1)
    text = compare_markdown(out, "forgevla experiment compare p1 p3")
    assert "| fedavg | 50.0 [" in text and "+40.0 [+" in text and "higher" in text
    assert "`p3` (local_epochs = 5, rounds = 6)" in text and "(2)" in text
    picked = select_rows(out, ["fedavg*", "fedavg"])
    assert [r["row"] for r in picked["rows"]] == ["fedavg", "fedavg*"] and len(out["rows"]) > 2  # its own order
    with pytest.raises(Exception, match=r"--rows: no row fedvag in these runs \(rows: .*fedavg"):
        select_rows(out, ["fedvag"])
    plot_compare(picked, tmp_path / "drift.png")
    assert (tmp_path / "drift.png").stat().st_size > 1000
    lower = compare(runs[::-1])
    assert {r["row"]: r["cells"] for r in lower["rows"]}["fedavg"][1]["vs_first"]["verdict"] == "lower"
    with pytest.raises(Exception, match="two runs or more"):
        compare(runs[:1])


def test_compare_command_on_committed_grids(tmp_path: Path) -> None:
    """`forgevla experiment compare` on the repository's own results (one seed each): the table file,
    the plot and the JSON, every cell from the grids' results.json."""
    import json

    from tests.cli.test_cli import run

    root = Path(__file__).resolve().parents[2] / "pipelines" / "experiments" / "results"
    grids = [root / f"reach-recipe-p{p}" for p in (1, 3, 5)]
    code, out, err = run("experiment", "compare", *grids, "--out", tmp_path / "c.md", "--plot", tmp_path / "d.png",
                         "--rows", "fedavg,forgevla-seed2", "--json")  # fmt: skip
    assert code == 0, err
    result = json.loads(out)
    assert result["varying"] == ["local_epochs", "rounds"]
    assert [r["setting"]["local_epochs"] for r in result["runs"]] == [1, 3, 5]
    summary = load_summary(grids[1])
    row = {r["row"]: r["cells"] for r in result["rows"]}["fedavg"]
    assert row[1]["success"] == pytest.approx(summary["methods"]["fedavg"]["success_rate"])
    table = (tmp_path / "c.md").read_text()
    assert "| fedavg |" in table and (tmp_path / "d.png").stat().st_size > 1000
    assert [r["row"] for r in result["rows"]] == ["fedavg", "forgevla-seed2"] and "| centralized |" not in table
    assert f"--rows fedavg,forgevla-seed2 --plot {tmp_path / 'd.png'} --out {tmp_path / 'c.md'}`" in table
    code, _, err = run("experiment", "compare", *grids[:2], "--rows", "fedavgm*", "--out", tmp_path / "m.md")
    assert code == 0, err  # a pattern row is quoted, so the written command pastes into a shell as it is
    assert "--rows 'fedavgm*' --out" in (tmp_path / "m.md").read_text()
    code, _, err = run("experiment", "compare", *grids[:2], "--rows", "fedavg,fedsgd")
    assert code == 2 and "--rows: no row fedsgd in these runs" in err
    code, _, err = run("experiment", "compare", grids[0])
    assert code == 2 and "compare needs two runs or more" in err


def test_libero_goal_report_sets_the_papers_figures_beside() -> None:
    """On libero-goal the methods table carries the paper's LIBERO-Goal success beside each row it has."""
    from dataclasses import replace

    from forgevla_cli.experiment.report import build_summary

    data = per_seed()
    text = markdown(build_summary(replace(CFG, suite="libero-goal", tasks=(0, 7)), data, None))
    # per task, pooled over the 3 seeds: centralized 10 of 10 each seed, cp-only 0 then 1 of 10
    assert "| 0: open the middle drawer of the cabinet | 30/30 | 15/30 | 0/30 | 30/30 | 0/30 |" in text
    assert "| 7: turn on the stove | 30/30 | 15/30 | 0/30 | 30/30 | 3/30 |" in text
    lines = text.splitlines()
    start = lines.index("## Methods (Table 2)") + 2
    table = lines[start : lines.index("", start)]
    rows = {line.split(" | ")[0].lstrip("| "): line.split(" | ") for line in table}
    assert "Paper (%)" in rows["Method"]
    col = rows["Method"].index("Paper (%)")
    assert rows["centralized"][col] == "75.8" and rows["fedavg"][col] == "28.8" and rows["forgevla"][col] == "55.2"
    assert rows["fedavg-lr3"][col] == "-"
    assert "Paper (%)" not in markdown(build_summary(CFG, data, None))


def test_a_lost_simulated_episode_is_named_with_its_error(tmp_path: Path) -> None:
    """The experiment stops on a data folder with failed episodes; its line says which and why."""
    from forgevla_cli.experiment.runner import simulate_failure

    episodes = [
        {"index": 0, "task": 3, "status": "ok", "error": None},
        {"index": 1, "task": 4, "status": "failed", "error": "libero worker: no answer to step in 60 s"},
        {"index": 2, "task": 5, "status": "failed", "error": "later"},
    ]
    line = simulate_failure(tmp_path / "client-00", {"episodes_failed": 2, "episodes": episodes})
    assert "\n" not in line and str(tmp_path / "client-00") in line
    assert "2 simulated episode(s) failed" in line and "episode 1, task 4" in line
    assert "no answer to step in 60 s" in line and "later" not in line


def test_rounds_mean_over_seeds_keeps_the_rounds_order() -> None:
    """Round figures are averaged over seeds per key, in the order the rounds report them (so a report
    written twice from the same results is the same bytes)."""
    from forgevla_cli.experiment.summary import _mean_rounds

    keys = [f"figure_{c}" for c in "zyxwvutsrq"]
    seeds = [[{"round": 1, **{k: float(i + s) for i, k in enumerate(keys)}}] for s in (0, 2)]
    (row,) = _mean_rounds(seeds)
    assert list(row) == ["round", *keys]
    assert [row[k] for k in keys] == [float(i + 1) for i in range(len(keys))]


def test_a_running_grid_reports_what_its_seeds_hold(tmp_path: Path) -> None:
    """`forgevla experiment report` on a grid whose seeds still run (no results.json yet): the report of
    the rows each seed folder has finished, marked partial, its claims labelled with their seeds."""
    import json
    from dataclasses import asdict

    from forgevla_cli.errors import ForgevlaError
    from forgevla_cli.experiment.report import regenerate

    grid = tmp_path / "grid"
    grid.mkdir()
    (grid / "config.json").write_text(json.dumps(asdict(CFG)))
    with pytest.raises(ForgevlaError, match="no seed folder holds a finished row"):
        load_summary(grid)
    data = per_seed()
    data[0]["stray"] = data[0]["fedavg"]  # a folder no row of the config names is not read
    held = {0: data[0], 1: {"fedavg": data[1]["fedavg"], "forgevla": data[1]["forgevla"]}}
    for seed, rows in held.items():
        for name, row in rows.items():
            (grid / f"seed-{seed}" / "methods" / name).mkdir(parents=True)
            (grid / f"seed-{seed}" / "methods" / name / "result.json").write_text(json.dumps(row))
    summary = load_summary(grid)
    assert summary["seeds"] == [0, 1] and summary["methods"]["forgevla"]["seeds"] == [0, 1]
    assert summary["partial"]["2"] == [] and summary["partial"]["1"] == ["fedavg", "forgevla"]
    assert "stray" not in summary["methods"]
    text = regenerate([grid], None)
    assert (grid / "RESULTS.md").read_text() == text and not (grid / "results.json").exists()
    assert "**Partial**" in text and "seed 1: fedavg, forgevla; seed 2: none yet" in text
    assert "forgevla - fedavg +50.0 pts [" in text and "(on 2 of 3 seeds)" in text
    assert "fedavg - fedprox-0.1 +50.0 pts [" in text and "(on 1 of 3 seeds)" in text
    (grid / "seed-1" / "methods" / "fedavg" / "result.json").write_text('{"per_task": [')  # cut short
    with pytest.raises(ForgevlaError, match=r"seed-1/methods/fedavg/result.json: not a finished row"):
        load_summary(grid)
