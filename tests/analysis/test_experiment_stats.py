"""The experiment's statistics against closed forms and exact enumeration, and the claims built on them
from constructed per-seed results (no training: the numbers are chosen so the verdict is known)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from forgevla_cli.experiment import stats
from forgevla_cli.experiment.config import ExperimentConfig, config_from_dict
from forgevla_cli.experiment.report import build_summary, load_summary, markdown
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


def test_t_interval_against_scipy() -> None:
    """The t interval (one set of values, and the vectorised bounds the coverage test runs) is scipy's
    Student t interval with n - 1 degrees of freedom."""
    from scipy import stats as sp

    rng = np.random.default_rng(3)
    for n in (2, 3, 5, 10):
        values = rng.normal(0.6, 0.1, n)
        want = sp.t.interval(0.95, n - 1, loc=values.mean(), scale=sp.sem(values))
        assert stats.t_interval(list(values)) == pytest.approx(want, abs=1e-12)
    batch = rng.uniform(0, 1, (50, 3))
    lo, hi = stats.t_bounds(batch)
    for row, a, b in zip(batch, lo, hi, strict=True):
        assert stats.t_interval(list(row)) == pytest.approx((a, b), abs=1e-12)
    with pytest.raises(ValueError, match="two values"):
        stats.t_bounds(np.zeros((4, 1)))
    with pytest.raises(ValueError, match="same seeds"):
        stats.paired_t([0.1], [0.1, 0.2])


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
    assert methods["fedavg"]["success_ci"] == (0.5, 0.5)  # the same success on every seed: no spread
    assert methods["fedavg"]["success_interval"] == "t over seeds"
    assert methods["fedavg"]["action_error_ci"] == (pytest.approx(0.2), pytest.approx(0.2))
    by = {c["claim"].split(" (")[0]: c for c in claims(CFG, data, methods)}
    order = by["centralized >= forgevla > fedavg > fedprox"]
    # centralized - forgevla is exactly 0 (holds for >=), the other two are far above 0
    assert [d["side"] for d in order["differences"]] == [True, True, True]
    assert order["verdict"] == "holds" and order["differences"][0]["ci"] == (0.0, 0.0)
    ablation = by["ablation: none < cp-only, ag-only < both"]
    # cp-only below fedavg: wrong side; ag-only ties fedavg on every seed (a zero-width interval at 0)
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
    s = difference(CFG, data, "forgevla", "fedavg", "success")  # success neither: no verdict from one seed
    assert s["ci"] is None and s["side"] is None and s["mean"] == pytest.approx(0.5)
    assert s["reason"] == "one seed: no interval over seeds"
    (claim,) = [c for c in claims(CFG, data, summarize(CFG, data)) if c["claim"].startswith("centralized")]
    assert claim["verdict"] == "not resolved at 95%" and claim["reason"] == s["reason"]
    one = summarize(CFG, data)["fedavg"]  # a success rate on one seed: its rollouts' Wilson interval, labelled
    assert one["success_ci"] is None and one["success_wilson"] == pytest.approx(stats.wilson(10, 20))
    assert one["success_interval"] == "one seed: Wilson interval of its rollouts only"
    lo, hi = stats.wilson(10, 20)
    assert f"| fedavg | 0.00 | 0.00 | 50.0 (rollouts only: [{100 * lo:.1f}, {100 * hi:.1f}]) |" in markdown(
        build_summary(CFG, data, None)
    )


def test_success_intervals_are_t_over_the_per_seed_rates() -> None:
    """A method's success interval is the t interval of its per-seed success (the mean over tasks), a
    difference's the paired t of the per-seed differences: scipy's one-sample and paired t intervals."""
    from scipy import stats as sp

    data = per_seed()
    data[1]["fedavg"] = result([7, 5], 0.2, base="fedavg")  # fedavg 0.5, 0.6, 0.5
    data[2]["fedprox-0.1"] = result([2, 0], 0.3, base="fedprox-0.1", prox_mu=0.1)  # fedprox 0.0, 0.0, 0.1
    methods = summarize(CFG, data)
    rates = [0.5, 0.6, 0.5]
    want = sp.t.interval(0.95, 2, loc=np.mean(rates), scale=sp.sem(rates))
    assert methods["fedavg"]["success_ci"] == pytest.approx(want, abs=1e-12)
    d = difference(CFG, data, "fedavg", "fedprox-0.1", "success")
    ci = sp.ttest_rel(rates, [0.0, 0.0, 0.1]).confidence_interval(0.95)
    assert d["ci"] == pytest.approx((ci.low, ci.high), abs=1e-12) and d["interval"] == "paired t over seeds"
    assert d["mean"] == pytest.approx(0.5) and d["side"] is True  # [+0.25, +0.75]
    data[1]["forgevla"] = result([5, 5], 0.1, base="forgevla")  # 1.0, 0.5, 1.0: mean + t half > 1
    lo, hi = summarize(CFG, data)["forgevla"]["success_ci"]
    assert hi == 1.0 and lo == pytest.approx(5 / 6 - 4.302653 * np.std([1, 0.5, 1], ddof=1) / math.sqrt(3))
    assert difference(CFG, data, "forgevla", "fedprox-0.1", "success")["ci"][1] == 1.0  # a difference: [-1, 1]


def test_a_claim_on_fewer_seeds_than_the_grid_says_so() -> None:
    """A method run on only some seeds (a grid still running, or --only) enters the claims on the seeds it
    has; the report names how many, so a one-seed rollout interval is not read as a three-seed one."""
    from forgevla_cli.experiment.report import build_summary

    data = per_seed()
    del data[1]["fedprox-0.1"], data[2]["fedprox-0.1"]
    text = markdown(build_summary(CFG, data, None))
    assert "fedavg - fedprox-0.1 +50.0 pts (no interval: one seed of 3)" in text
    assert "forgevla - fedavg +50.0 pts [+" in text  # three seeds: no label
    assert "centralized - fedprox-0.1 +2.0000 (no interval: one seed of 3)" in text  # the other measures too
    assert text.count("one seed of 3)") == 3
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
    assert "fedavg - fedprox-0.1 +50.0 pts (no interval: one seed of 3)" in text
    (grid / "seed-1" / "methods" / "fedavg" / "result.json").write_text('{"per_task": [')  # cut short
    with pytest.raises(ForgevlaError, match=r"seed-1/methods/fedavg/result.json: not a finished row"):
        load_summary(grid)


def with_controls() -> dict[int, dict[str, dict[str, Any]]]:
    """per_seed() with the control rows: the server alone, each site alone (two sites, one own task each,
    both evaluated on both tasks), forgevla's data-free twin and FedAvg at forgevla's ratio (each better
    or as good as the row it controls, so a pick that took them in would show)."""
    data = per_seed()
    for s, rows in data.items():
        sites = [
            {"client": "client-00", "tasks": [0], "per_task": [9, 1]},
            {"client": "client-01", "tasks": [1], "per_task": [2, 8 - s]},
        ]
        local = result([9 + 2, 1 + 8 - s], 0.3, base="local-only", control="local-only")
        for t in local["per_task"]:
            t["episodes"] = 20  # per task, summed over the two sites
        local["per_site"] = [
            {"client": x["client"], "tasks": x["tasks"], "success_rate": sum(x["per_task"]) / 20,
             "own_success_rate": x["per_task"][x["tasks"][0]] / 10}
            for x in sites
        ]  # fmt: skip
        local["own_success_rate"] = sum(x["own_success_rate"] for x in local["per_site"]) / 2
        rows["local-only"] = local
        rows["server-alone"] = result([s + 2, s + 2], 0.3, base="server-alone", control="server-alone")
        rows["forgevla-datafree"] = result([10, 10], 0.1, cp=True, ag=True, base="forgevla")
        rows["fedavg-ratio"] = result([9, 9], 0.2, base="fedavg", server_lr=1.6)
    return data


def test_does_federating_pay() -> None:
    """forgevla's row and the best tuned baseline minus the server alone, minus each site alone on all
    tasks and on its own tasks (the partition from local-only's per_site), with paired t intervals over
    seeds; the sites' spread; the control rows never picked as forgevla's row or the baseline."""
    from scipy import stats as sp

    summary = build_summary(CFG, with_controls(), None)
    top = summary["headline"]
    assert (top["a"], top["b"]) == ("forgevla", "fedavg-lr3")  # not forgevla-datafree, not fedavg-ratio
    section = summary["federating"]
    ours, theirs = section["rows"]
    assert (ours["method"], ours["role"], theirs["method"]) == ("forgevla", "forgevla", "fedavg-lr3")
    by = {(d["against"], d["tasks"]): d for d in ours["comparisons"]}
    alone = by[("server-alone", "all")]  # forgevla 1.0 on every seed, the server alone 0.2, 0.3, 0.4
    ci = sp.ttest_rel([1.0] * 3, [0.2, 0.3, 0.4]).confidence_interval(0.95)
    assert alone["mean"] == pytest.approx(0.7) and alone["ci"] == pytest.approx((ci.low, ci.high))
    assert alone["verdict"] == "holds" and alone["seeds"] == 3
    local = by[("local-only", "all")]  # local-only per seed: (11/20 + (9 - s)/20) / 2
    assert local["mean"] == pytest.approx(1 - np.mean([0.5, 0.475, 0.45])) and local["verdict"] == "holds"
    own = by[("local-only", "own")]  # each site on its own task: (0.9 + (8 - s)/10) / 2
    assert own["mean"] == pytest.approx(1 - 0.8) and own["verdict"] == "holds"
    assert by[("fedavg-lr3", "all")]["mean"] == pytest.approx(top["mean"])
    assert by[("forgevla-datafree", "all")]["verdict"] == "not resolved at 95%"  # a tie: 1.0 on both
    assert by[("fedavg-ratio", "all")]["mean"] == pytest.approx(0.1)
    base_own = {(d["against"], d["tasks"]): d for d in theirs["comparisons"]}[("local-only", "own")]
    assert base_own["mean"] == pytest.approx(0.6 - 0.8) and base_own["verdict"] == "does not hold"
    sites = section["controls"]["local-only"]["sites"]
    assert sites["all"] == {"min": 0.45, "min_site": "client-01", "max": 0.5, "max_site": "client-00", "sites": 2}
    assert sites["own"]["min"] == pytest.approx(0.7) and sites["own"]["max_site"] == "client-00"
    assert section["controls"]["local-only"]["own_success_rate"] == pytest.approx(0.8)
    text = markdown(summary)
    assert "## Does federating pay?" in text and "- **forgevla** (forgevla):" in text
    assert "  - minus server-alone (the server alone: its seed-set step each round, no site data): +70.0 pts [" in text
    assert "  - minus local-only (each site alone, own tasks): +20.0 pts [" in text
    assert "| local-only | 47.5 [" in text and "| 45.0 (client-01) to 50.0 (client-00), 2 sites |" in text


def test_federating_controls_not_run_and_own_tasks_from_the_partition(tmp_path: Path) -> None:
    """A grid without the control rows says "not run" for each; local-only without per-site tasks takes
    them from the seed folder's partition.json, and without that says the own-task line is not computed."""
    import json

    from forgevla_cli.experiment.report import read_partition

    text = markdown(build_summary(CFG, per_seed(), None))
    assert "  - minus server-alone (the server alone: its seed-set step each round, no site data): not run" in text
    assert "  - minus local-only (each site alone): not run" in text and text.count("): not run") == 4
    data = with_controls()
    for rows in data.values():
        for site in rows["local-only"]["per_site"]:
            del site["tasks"]
    summary = build_summary(CFG, data, None)
    own = next(d for d in summary["federating"]["rows"][0]["comparisons"] if d["tasks"] == "own")
    assert own["status"].startswith("not computed") and "mean" not in own
    (tmp_path / "seed-1").mkdir()
    (tmp_path / "seed-1" / "partition.json").write_text(json.dumps({"client-00": {"0": 6}, "client-01": {"1": 6}}))
    partition = read_partition(tmp_path, [0, 1])
    assert partition == {"client-00": [0], "client-01": [1]}
    rows = build_summary(CFG, data, None, partition)["federating"]["rows"]
    own = next(d for d in rows[0]["comparisons"] if d["tasks"] == "own")
    assert own["mean"] == pytest.approx(0.2) and own["verdict"] == "holds"
    (tmp_path / "partition.json").write_text("[1, 2]")
    with pytest.raises(Exception, match=r"partition.json: not a partition"):
        read_partition(tmp_path, [0])
