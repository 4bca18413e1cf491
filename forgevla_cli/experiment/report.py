"""results.json, a Markdown report shaped like the paper's Tables 2, 3 and 5 with intervals over seeds,
the claims with their computed verdicts, and the plots; and the report again from a results.json alone."""

from __future__ import annotations

import json
import math
import shlex
from dataclasses import asdict
from pathlib import Path
from typing import Any

from forgevla_cli.experiment.config import ExperimentConfig, config_from_dict
from forgevla_cli.experiment.runlog import logs_wall_s, wall_time
from forgevla_cli.experiment.summary import Partition, PerSeed, claims, federating, headline, summarize
from forgevla_cli.fsutil import atomic_write_bytes, atomic_write_json

FORMAT = 2
"""results.json's layout: 2 = per seed raw results under ``per_seed`` (1, before seeds: ``methods`` raw)."""


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{100 * v:.1f}"


def _num(v: float | None, digits: int = 4) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{digits}f}"


def score(result: dict[str, Any]) -> tuple[str, float]:
    """What the success claims compare (higher is better): rollout success where rollouts ran, else minus
    the held-out action error."""
    if result.get("success_rate") is not None:
        return "success rate", float(result["success_rate"])
    return "held-out action error, lower is better", -float(result["action_error"])


def _mean_round(result: dict[str, Any], key: str) -> float | None:
    values = [float(r[key]) for r in result.get("rounds", []) if r.get(key) is not None]
    return sum(values) / len(values) if values else None


def step_sizes(results: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The server-step comparison: per method its server optimiser and lr, the mean over rounds of
    |result| / |FedAvg mean|, the best row of each swept method, and each federated method's score
    as a fraction of centralized's (the recipe's goal)."""
    rows = {
        n: {
            "base": r.get("base", n),
            "server_opt": r.get("server_opt"),
            "server_lr": r.get("server_lr"),
            "server_epochs": r.get("server_epochs") or 0,  # absent in an older forgevla's results
            "lr_scale": r.get("lr_scale") or 1.0,
            "score": score(r)[1],
            "norm_ratio": _mean_round(r, "norm_ratio"),
            "server_step_norm": _mean_round(r, "server_step_norm"),
        }
        for n, r in results.items()
        if not r.get("centralized")
    }
    best: dict[str, str] = {}
    for n, row in rows.items():
        b = row["base"]
        if b not in best or row["score"] > rows[best[b]]["score"]:
            best[b] = n
    out: dict[str, Any] = {"rows": rows, "best": best}
    if "centralized" in results and rows:
        c = score(results["centralized"])[1]
        label = score(results["centralized"])[0]
        if label == "success rate" and c > 0:
            out["of_centralized"] = {n: row["score"] / c for n, row in rows.items()}
    return out


def _step_lines(steps: dict[str, Any], h: str = "##") -> list[str]:
    rows, best = steps["rows"], steps["best"]
    if not any(r["base"] != n for n, r in rows.items()):
        return []
    lines = [
        "",
        f"{h} Server step",
        "",
        "Per federated method: its server optimiser and learning rate (empty: the optimiser's default), the "
        "server's epochs on the seed set per round (`server_epochs`), the sites' learning-rate scale, its score "
        "(the mean over seeds), "
        "the mean over rounds of |aggregate| / |FedAvg mean| (eq. 6's step against FedAvg's, before the server "
        "optimiser) and of the server step's norm. **Bold**: the best row of each swept method.",
        "",
        "| Method | Server opt | Server lr | Server epochs | Site lr x | Score | Of centralized | Result / mean norm "
        "| Server step norm |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    share = steps.get("of_centralized", {})
    for n, r in rows.items():
        swept = any(x["base"] == r["base"] and x is not r for x in rows.values())
        name = f"**{n}**" if swept and best.get(r["base"]) == n else n
        lr = "" if r["server_lr"] is None else f"{r['server_lr']:g}"
        pct = f"{100 * share[n]:.0f}%" if n in share else "-"
        lines.append(
            f"| {name} | {r['server_opt'] or ''} | {lr} | {r['server_epochs']} | {r['lr_scale']:g} | "
            f"{_num(r['score'], 3)} | {pct} | "
            f"{_num(r['norm_ratio'], 2)} | {_num(r['server_step_norm'], 3)} |"
        )
    return lines


def _ci_pct(mean: float | None, ci: Any) -> str:
    """A success rate in percent with its interval: ``52.0 [40.0, 63.3]``."""
    if mean is None:
        return "-"
    return f"{100 * mean:.1f}" + ("" if ci is None else f" [{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]")


def _success(r: dict[str, Any]) -> str:
    """A method's success in percent with its t interval over seeds; on one seed, the Wilson interval of
    its rollouts, labelled (it leaves out the seeds' spread): ``52.0 (rollouts only: [40.0, 63.3])``."""
    if r.get("success_ci") is not None or r.get("success_rate") is None or not r.get("success_wilson"):
        return _ci_pct(r.get("success_rate"), r.get("success_ci"))
    lo, hi = r["success_wilson"]
    return f"{100 * r['success_rate']:.1f} (rollouts only: [{100 * lo:.1f}, {100 * hi:.1f}])"


def _ci_num(mean: float | None, ci: Any, digits: int = 4) -> str:
    if mean is None:
        return "-"
    return _num(mean, digits) + ("" if ci is None else f" [{_num(ci[0], digits)}, {_num(ci[1], digits)}]")


def _signed(d: dict[str, Any], of_seeds: int | None = None) -> str:
    """A difference with its interval, in points for success rates; ``of_seeds``: the grid's seed count,
    so a difference on fewer of them (a method run on only some seeds) says so."""
    scale, digits, unit = (100.0, 1, " pts") if d["measure"] == "success" else (1.0, 4, "")
    if d["mean"] is None:
        return f"{d['a']} - {d['b']}: not measured"
    text = f"{d['a']} - {d['b']} {scale * d['mean']:+.{digits}f}{unit}"
    few = of_seeds is not None and d.get("seeds", of_seeds) < of_seeds
    if d["ci"] is None:
        return text + " (no interval: one seed" + (f" of {of_seeds})" if few else ")")
    lo, hi = d["ci"]
    text += f" [{scale * lo:+.{digits}f}, {scale * hi:+.{digits}f}]"
    return text + (f" (on {d['seeds']} of {of_seeds} seeds)" if few else "")


PAPER_LIBERO_GOAL = {
    "centralized": 75.8, "fedavg": 28.8, "forgevla": 55.2, "cp-only": 36.2, "ag-only": 49.0,
    "fedprox-0.1": 11.2, "fedprox-0.2": 8.4, "fedprox-0.5": 4.2,
}  # fmt: skip
"""The paper's LIBERO-Goal success rates (%, Tables 2, 3 and 5: its full-size VLA, 50 human demos per task),
shown beside a libero-goal run's own."""


def _table_lines(cfg: ExperimentConfig, methods: dict[str, dict[str, Any]], h: str) -> list[str]:
    ks = [str(k) for k in cfg.ks]
    paper = cfg.suite == "libero-goal"
    lines = [
        f"{h} Methods (Table 2)",
        "",
        "| Method | # Params (M) | # Trainable (M) | Success (%) | "
        + ("Paper (%) | " if paper else "")
        + " | ".join(f"Pass@{k} (%)" for k in ks)
        + " | Action error | Task distance | Margin | Train (min) |",
        "|---" * (8 + len(ks) + paper) + "|",
    ]
    for name, r in methods.items():
        pk = r.get("pass_at_k") or {}
        ref = PAPER_LIBERO_GOAL.get(name)
        lines.append(
            f"| {name} | {r['params'] / 1e6:.2f} | {r['trainable_params'] / 1e6:.2f} | "
            f"{_success(r)} | "
            + ((f"{ref:.1f} | " if ref is not None else "- | ") if paper else "")
            + " | ".join(_pct(pk.get(k)) for k in ks)
            + f" | {_ci_num(r.get('action_error'), r.get('action_error_ci'))}"
            + f" | {_ci_num(r.get('mean_nearest_distance'), r.get('mean_nearest_distance_ci'))}"
            + f" | {_ci_num(r.get('margin'), r.get('margin_ci'), 2)} | {(r.get('train_s') or 0) / 60:.1f} |"
        )
    if paper:
        lines += ["", "Paper: the paper's LIBERO-Goal figures (its full-size VLA, LIBERO's 50 human demos per task)."]
    prox = [n for n in methods if n.startswith("fedprox")]
    if prox:
        lines += ["", f"{h} FedProx (Table 3)", "", "| Method | mu | Success (%) | Action error |", "|---|---|---|---|"]
        for name in [n for n in ["fedavg", *prox, "forgevla"] if n in methods]:
            r = methods[name]
            lines.append(
                f"| {name} | {r['prox_mu']:g} | {_success(r)} | "
                f"{_ci_num(r.get('action_error'), r.get('action_error_ci'))} |"
            )
    abl = [n for n in ["fedavg", "cp-only", "ag-only", "forgevla"] if n in methods]
    if abl:
        head = "| CP loss | Adaptive aggregation | Method | Success (%) | Action error | Margin |"
        lines += ["", f"{h} Ablation (Table 5)", "", head, "|---|---|---|---|---|---|"]
        for name in abl:
            r = methods[name]
            lines.append(
                f"| {'yes' if r['cp'] else ''} | {'yes' if r['ag'] else ''} | {name} | "
                f"{_success(r)} | "
                f"{_ci_num(r.get('action_error'), r.get('action_error_ci'))} | "
                f"{_ci_num(r.get('margin'), r.get('margin_ci'), 2)} |"
            )
    return lines


def _per_task_lines(cfg: ExperimentConfig, methods: dict[str, dict[str, Any]], h: str) -> list[str]:
    """Rollout successes per task, pooled over seeds (successes / rollouts)."""
    from forgevla_cli.experiment.config import task_list
    from forgevla_cli.sim.suites import get_suite

    rows = {n: r["per_task_counts"] for n, r in methods.items() if r.get("per_task_counts")}
    tasks = task_list(cfg)
    if not rows or any(len(c) != len(tasks) for c in rows.values()):
        return []
    suite = get_suite(cfg.suite)
    lines = ["", f"{h} Per task", "", "Rollout successes / rollouts per task, pooled over seeds.", ""]
    lines += ["| Task | " + " | ".join(rows) + " |", "|---" * (1 + len(rows)) + "|"]
    for i, t in enumerate(tasks):
        cells = [f"{c[i][0]}/{c[i][1]}" for c in rows.values()]
        lines.append(f"| {t}: {suite.task(t).instruction} | " + " | ".join(cells) + " |")
    return lines


def _per_seed_lines(summary: dict[str, Any], h: str) -> list[str]:
    """Each method's score on each seed (what the paired differences are taken over)."""
    seeds = [str(s) for s in summary["seeds"]]
    if len(seeds) < 2:
        return []
    per_seed = summary["per_seed"]
    lines = [
        "",
        f"{h} Per seed",
        "",
        "Success (%) per seed, or the held-out action error where rollouts did not run.",
        "",
    ]
    lines += ["| Method | " + " | ".join(f"seed {s}" for s in seeds) + " |", "|---" * (1 + len(seeds)) + "|"]
    for name in summary["methods"]:
        cells = []
        for s in seeds:
            r = per_seed.get(s, {}).get(name)
            if r is None:
                cells.append("-")
            elif r.get("success_rate") is not None:
                cells.append(_pct(r["success_rate"]))
            else:
                cells.append(_num(r.get("action_error")))
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return lines


def _claim_lines(summary: dict[str, Any], h: str) -> list[str]:
    lines: list[str] = []
    n = len(summary["partial"]) if summary.get("partial") else len(summary["seeds"])
    if summary["claims"]:
        lines += ["", f"{h} Claims", ""]
        lines += [
            f"- {c['claim']}: **{c['verdict']}** ({'; '.join(_signed(d, n) for d in c['differences'])})"
            for c in summary["claims"]
        ]
    top = summary.get("headline")
    if top:
        lines += [
            "",
            f"{h} forgevla against the best tuned baseline",
            "",
            f"- {_signed(top)} ({top['label']}; {top['seeds']} seed(s)): **{top['verdict']}** "
            "(each row picked by its mean on these seeds, not corrected for the pick)",
        ]
    return lines


def _points(d: dict[str, Any]) -> str:
    """A success difference in points with its interval (or why it has none) and its verdict."""
    if d["status"] != "run":
        return d["status"]
    if d.get("mean") is None:
        return "not measured (no rollouts on a seed both ran)"
    text = f"{100 * d['mean']:+.1f} pts"
    if d["ci"] is None:
        text += f" ({d.get('reason') or 'no interval'})"
    else:
        text += f" [{100 * d['ci'][0]:+.1f}, {100 * d['ci'][1]:+.1f}]"
    return text + f" on {d['seeds']} seed(s): **{d['verdict']}**"


def _site_range(spread: dict[str, Any] | None) -> str:
    if not spread:
        return "-"
    return (
        f"{100 * spread['min']:.1f} ({spread['min_site']}) to {100 * spread['max']:.1f} ({spread['max_site']}), "
        f"{spread['sites']} sites"
    )


def _federating_lines(section: dict[str, Any] | None, h: str) -> list[str]:
    """ "Does federating pay?": the controls' success, then each recommended row minus each control."""
    if not section:
        return []
    lines = [
        "",
        f"{h} Does federating pay?",
        "",
        "Each federated row the report recommends (forgevla's best row; the best tuned baseline, picked as "
        "above) minus what the server or a site reaches without federating, and forgevla minus the best tuned "
        "baseline: success on the seeds both ran, paired t over seeds (95%); **holds**: the row is better. "
        "Own tasks: the row's success on each site's own tasks (the partition), the mean over sites, against "
        "local-only's sites on their own tasks. A control the grid has no row for: not run.",
    ]
    controls = section["controls"]
    if controls:
        lines += [
            "",
            "| Control | Success (%) | Own tasks (%) | Sites, all tasks: min to max of the means over seeds (%) "
            "| Sites, own tasks (%) |",
            "|---|---|---|---|---|",
        ]
        for name, c in controls.items():
            sites = c.get("sites") or {}
            lines.append(
                f"| {name} | {_ci_pct(c['success_rate'], c['success_ci'])} | "
                f"{_ci_pct(c.get('own_success_rate'), c.get('own_success_ci'))} | "
                f"{_site_range(sites.get('all'))} | {_site_range(sites.get('own'))} |"
            )
    for row in section["rows"]:
        lines += ["", f"- **{row['method']}** ({row['role']}):"]
        for d in row["comparisons"]:
            tasks = ", own tasks" if d["tasks"] == "own" else ""
            lines.append(f"  - minus {d['against']} ({d['what']}{tasks}): {_points(d)}")
    return lines


def _run_line(run: dict[str, Any] | None) -> str:
    """The grid's wall time and machine, as one sentence."""
    if not run:
        return "Wall time and machine: not recorded."
    wall = run.get("wall_s")
    text = "Wall time: not recorded"
    if wall is not None:
        text = f"Wall time: {wall / 60:.1f} min over {run['invocations']} invocation(s)"
        text += f" ({run['started']} to {run['finished']})"
    seeds = run.get("seeds_wall_s")
    if seeds is not None and (wall is None or round(seeds) != round(wall)):
        text += f"; {seeds / 60:.1f} min summed over its seeds' own logs (processes run one seed each included"
        text += ", those run side by side counted each)"
    m = run.get("machine") or {}
    if m:
        text += f"; machine: {m.get('platform')}, {m.get('cores')} cores ({m.get('usable_cores')} usable)"
        text += f", Python {m.get('python')}" + (f", torch {m['torch']}" if m.get("torch") else "")
    text += _threads_text(run.get("torch_threads") or [], m.get("torch_threads"))
    return text + "."


def _threads_text(per_invocation: list[int | None], last: int | None) -> str:
    """The torch threads the grid trained on, as its log records them per invocation (a log from before
    they were recorded: the last invocation's, said as such)."""
    known = sorted({t for t in per_invocation if t is not None})
    unknown = sum(t is None for t in per_invocation)
    if not known:
        return f", the last invocation on {last} torch thread(s)" if last else ""
    if len(known) == 1 and not unknown:
        return f", {known[0]} torch thread(s)"
    text = f", torch threads {' / '.join(map(str, known))} over its invocations"
    return text + (f" ({unknown} not recorded)" if unknown else "")


def statistics_text() -> str:
    """The report's paragraph on its intervals, the simulated coverage quoted from the figures the
    coverage test pins (``stats.SIMULATED_COVERAGE``)."""
    from forgevla_cli.experiment.stats import SIMULATED_COVERAGE

    diff, one, old = (SIMULATED_COVERAGE[k] for k in ("difference", "method", "bootstrap"))
    return (
        "Intervals are 95%. Every interval over seeds is Student's t with n - 1 degrees of freedom on the "
        "per-seed values: success (a seed's success is the mean over tasks of each task's rollout success, so "
        "its rollouts' noise is in it; the interval cut to [0, 100]), action error, task distance and margin. "
        "A claim is a set of paired differences on the seeds both methods ran, each a paired Student t over "
        "seeds, n-1 degrees of "
        "freedom, on the per-seed differences; coverage simulated at n = 3 and 5 in "
        f"tests/analysis/test_coverage.py: {100 * diff[3]:.1f}% and {100 * diff[5]:.1f}% (one method's "
        f"success: {100 * one[3]:.1f}% and {100 * one[5]:.1f}%; the two-level bootstrap over seeds and "
        f"rollouts used before: {100 * old[3]:.1f}% at n = 3). A claim **holds** when every difference's interval "
        "lies above 0 (for >=, at or above 0), **does not hold** when one lies entirely below 0, and is **not "
        "resolved at 95%** otherwise; each interval is 95% on its own, without a correction for the several a "
        "claim needs. With one seed there is no interval over seeds: a success rate shows the Wilson interval "
        'of its pooled rollouts, labelled "rollouts only" (it leaves out the seeds\' spread), and a '
        "difference on one seed has no interval, so it decides no claim."
    )


def markdown(summary: dict[str, Any], level: int = 1, title: str | None = None) -> str:
    """RESULTS.md from a results.json summary alone (``level`` 2 for a section of a combined report)."""
    from forgevla_cli.experiment.config import VARY

    cfg = config_from_dict(summary["config"])
    h1, h2 = "#" * level, "#" * (level + 1)
    seeds = summary["seeds"]
    vary = f'; vary = "{cfg.vary}": {VARY[cfg.vary]}' if len(seeds) > 1 else ""
    lines = [
        f"{h1} {title or f'Experiment on `{cfg.suite}`'}",
        "",
        f"N = {cfg.clients} clients, s = {cfg.tasks_per_client} tasks per client, E = {cfg.rounds} rounds x "
        f"P = {cfg.local_epochs} local epochs; {cfg.episodes_per_task} expert episodes per task "
        f"(seed-set fraction p = {cfg.seed_fraction:g}), {cfg.held_out_per_task} held-out per task; "
        f"rollouts: {cfg.eval_episodes_per_task} per task" + ("" if cfg.rollouts else " (not run)") + ".",
        "",
        f"Seeds: {', '.join(map(str, seeds))} ({len(seeds)}){vary}. "
        + (
            "Cells: the mean over seeds [95% t interval over seeds]."
            if len(seeds) > 1
            else "Cells: the one seed's figures; success with the Wilson interval of its rollouts only."
        ),
        "",
        _run_line(summary.get("run")),
        "",
        *_partial_line(summary),
    ]
    methods = summary["methods"]
    lines += _table_lines(cfg, methods, h2)
    lines += _per_task_lines(cfg, methods, h2)
    lines += _step_lines(step_sizes(methods), h2)
    lines += _annotation_lines(summary, h2)
    lines += _per_seed_lines(summary, h2)
    lines += _claim_lines(summary, h2)
    lines += _federating_lines(summary.get("federating"), h2)
    lines += [
        "",
        statistics_text(),
        "",
        "Action error: mean L1 of the predicted action chunk on held-out episodes, in normalised units. "
        "Task distance: mean cosine distance from each task's mean latent to the nearest other task's; "
        "margin: that over the mean within-task spread (`forgevla diagnose`). Larger = less collapse; a model "
        "whose latents ignore the frame and state has almost no spread, so its margin can be large while its "
        "tasks sit together: read both.",
        "",
    ]
    return "\n".join(lines)


def combined(sections: list[tuple[str, dict[str, Any]]], sources: list[str]) -> str:
    """One markdown of several grids (e.g. for pipelines/experiments/results/RESULTS.md), each a section;
    ``sources`` are the folders as the command was given them, so its line pastes back."""
    head = [
        "# Experiments",
        "",
        "Written by `forgevla experiment report " + " ".join(map(shlex.quote, sources)) + "` from each "
        "folder's results.json.",
        "",
        "",
    ]
    parts = [markdown(s, 2, f"`{name}`: `{s['config']['suite']}`") for name, s in sections]
    return "\n".join(head) + "\n".join(parts)


ROUND_PLOTS = {
    "norm_ratio": "|result| / |fedavg mean|",
    "mean_pairwise_cosine": "mean pairwise cosine of the updates",
    "server_step_norm": "norm of the server step",
    "fedavg_norm": "norm of the fedavg mean",
}
"""The aggregation diagnostics plotted per round and federated method."""


def annotation(per_seed: PerSeed) -> dict[str, Any] | None:
    """Under ``labels = "classifier"``: per client, the episodes annotated and accepted and the accuracy
    against the simulator's labels, summed (counts) and averaged (accuracies) over seeds."""
    records = [next((r["annotation"] for r in rows.values() if "annotation" in r), None) for rows in per_seed.values()]
    found = [r for r in records if r]
    if not found:
        return None
    out: dict[str, Any] = {}
    for client in sorted({c for r in found for c in r}):
        rows = [r[client] for r in found if client in r]
        accs = [x["accuracy"] for x in rows if x.get("accuracy") is not None]
        kept = [x["accuracy_accepted"] for x in rows if x.get("accuracy_accepted") is not None]
        out[client] = {
            "seeds": len(rows),
            "episodes": sum(int(x["episodes"]) for x in rows),
            "accepted": sum(int(x["accepted"]) for x in rows),
            "accuracy": sum(accs) / len(accs) if accs else None,
            "accuracy_accepted": sum(kept) / len(kept) if kept else None,
        }
    return out


def _annotation_lines(summary: dict[str, Any], h: str) -> list[str]:
    record = summary.get("annotation")
    if not record:
        return []
    cfg = config_from_dict(summary["config"])
    lines = [
        "",
        f"{h} Annotation",
        "",
        f"Each client's episodes labelled by `forgevla annotate` with a classifier trained on the seed set "
        f"({cfg.classifier_epochs} epochs at most), episodes under confidence {cfg.min_confidence:g} rejected; "
        "accuracy against the simulator's labels, the mean over seeds.",
        "",
        "| client | accepted / episodes | accuracy | accuracy of the accepted |",
        "|---|---|---|---|",
    ]
    for client, row in record.items():
        lines.append(
            f"| {client} | {row['accepted']} / {row['episodes']} | {_pct(row['accuracy'])} "
            f"| {_pct(row['accuracy_accepted'])} |"
        )
    return lines


def build_summary(
    cfg: ExperimentConfig, per_seed: PerSeed, run: dict[str, Any] | None, partition: Partition | None = None
) -> dict[str, Any]:
    """results.json: the config, each seed's raw per-method results (the source of every number), and what
    is derived from them (the means with intervals, the claims, the headline, does federating pay, the
    server step). ``partition``: each site's tasks, for the own-task comparison where local-only's
    results do not name them."""
    methods = summarize(cfg, per_seed)
    top = headline(cfg, per_seed, methods)
    return {
        "format": FORMAT,
        "config": asdict(cfg),
        "seeds": [s for s in cfg.seed_list if s in per_seed] + sorted(set(per_seed) - set(cfg.seed_list)),
        "vary": cfg.vary,
        "methods": methods,
        "claims": claims(cfg, per_seed, methods),
        "headline": top,
        "federating": federating(cfg, per_seed, methods, top, partition),
        "server_step": step_sizes(methods),
        "annotation": annotation(per_seed),
        "run": run,
        "per_seed": {str(s): r for s, r in per_seed.items()},
    }


def read_partition(folder: Path, seeds: list[int]) -> Partition | None:
    """Each site's tasks from the partition.json a run wrote (in a seed's folder, or the folder itself
    for a one-seed run; the partition depends on the config alone, so any seed's serves); None if none."""
    from forgevla_cli.errors import ForgevlaError

    for file in [folder / "partition.json", *(folder / f"seed-{s}" / "partition.json" for s in seeds)]:
        if not file.exists():
            continue
        try:
            data = json.loads(file.read_text())
            return {str(c): sorted(int(t) for t, n in tasks.items() if int(n) > 0) for c, tasks in data.items()}
        except (OSError, ValueError, TypeError, AttributeError) as err:
            raise ForgevlaError(f"{file}: not a partition ({type(err).__name__}: {err})") from err
    return None


def write_report(
    cfg: ExperimentConfig, out: Path, per_seed: PerSeed, run: dict[str, Any] | None = None
) -> dict[str, Any]:
    """OUT/results.json, OUT/RESULTS.md (from the summary alone, as `forgevla experiment report` writes
    it) and OUT/plots/ (the means over seeds)."""
    summary = build_summary(cfg, per_seed, run, read_partition(out, list(per_seed)))
    atomic_write_json(out / "results.json", summary)
    atomic_write_bytes(out / "RESULTS.md", markdown(summary).encode())
    _plots(cfg, out, summary["methods"])
    return summary


def load_summary(path: Path) -> dict[str, Any]:
    """A run folder's (or a results.json file's) summary, derived afresh from its per-seed results; a
    results.json of an older forgevla (one seed, ``methods`` holding the raw results) reads as one seed,
    its wall time from the experiment.log beside it where there is one. A grid folder without a
    results.json yet (its seeds still running) gives the partial summary of what its seeds hold."""
    from forgevla_cli.errors import ForgevlaError

    if path.is_dir() and not (path / "results.json").exists() and (path / "config.json").exists():
        return partial_summary(path)
    file = path / "results.json" if path.is_dir() else path
    try:
        data = json.loads(file.read_text())
        cfg = config_from_dict(data["config"])
        if "per_seed" in data:
            per_seed = {int(s): r for s, r in data["per_seed"].items()}
            run = data.get("run")
        else:
            per_seed = {cfg.seed: data["methods"]}
            log = file.parent / "experiment.log"
            run = wall_time(log.read_text()) if log.exists() else None
        return build_summary(cfg, per_seed, run, read_partition(file.parent, list(per_seed)))
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as err:  # a file a run did not write
        raise ForgevlaError(f"{file}: not an experiment's results.json ({type(err).__name__}: {err})") from err


def finished_rows(cfg: ExperimentConfig, folder: Path) -> dict[str, Any]:
    """The rows one seed's folder has finished: each ``methods/NAME/result.json`` of the config's grid
    (written when the row ends), read only for the config's method names, so no directory listing
    becomes a name; a file that is not a row's result is named in the error."""
    from forgevla_cli.errors import ForgevlaError

    rows: dict[str, Any] = {}
    for method in cfg.grid():
        file = folder / "methods" / method.name / "result.json"
        if not file.exists():
            continue
        try:
            row = json.loads(file.read_text())
            if not isinstance(row, dict):
                raise TypeError("not a mapping")
        except (OSError, ValueError, TypeError) as err:
            raise ForgevlaError(f"{file}: not a finished row's result ({type(err).__name__}: {err})") from err
        rows[method.name] = row
    return rows


def partial_summary(folder: Path) -> dict[str, Any]:
    """A running grid's summary from what its seed folders hold: each finished row's
    ``seed-N/methods/NAME/result.json`` (written when the row ends; the seed's own results.json waits for
    the end of its invocation), marked partial with the rows each seed holds, so a report can be read and
    compared before the grid's command writes the final one. Only the config's seeds and rows are read."""
    from forgevla_cli.errors import ForgevlaError

    try:
        cfg = config_from_dict(json.loads((folder / "config.json").read_text()))
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as err:
        raise ForgevlaError(
            f"{folder / 'config.json'}: not an experiment's config ({type(err).__name__}: {err})"
        ) from err
    per_seed: PerSeed = {}
    for seed in cfg.seed_list:
        rows = finished_rows(cfg.for_seed(seed), folder / f"seed-{seed}")
        if rows:
            per_seed[seed] = rows
    if not per_seed:
        raise ForgevlaError(f"{folder}: no results.json, and no seed folder holds a finished row yet")
    logs = (folder / f"seed-{seed}" / "experiment.log" for seed in cfg.seed_list)
    run = {"wall_s": None, "seeds_wall_s": logs_wall_s(logs)}
    summary = build_summary(cfg, per_seed, run, read_partition(folder, list(cfg.seed_list)))
    summary["partial"] = {str(s): sorted(per_seed.get(s, {})) for s in cfg.seed_list}
    return summary


def _partial_line(summary: dict[str, Any]) -> list[str]:
    """What a partial report holds, per seed, so it is not read as the grid's."""
    rows = summary.get("partial")
    if not rows:
        return []
    held = "; ".join(f"seed {s}: {', '.join(r) if r else 'none yet'}" for s, r in rows.items())
    return [
        f"**Partial**: written from the seed folders while the grid runs ({held}); the grid's command "
        "writes its report when every seed holds the rows.",
        "",
    ]


def regenerate(paths: list[Path], out: Path | None) -> str:
    """Rewrite each folder's RESULTS.md from its results.json; the combined markdown of several (or of
    one, with ``out``) goes to ``out`` and is returned."""
    sections = []
    for path in paths:
        summary = load_summary(path)
        folder = path if path.is_dir() else path.parent
        atomic_write_bytes(folder / "RESULTS.md", markdown(summary).encode())
        sections.append((folder.name, summary))
    if len(sections) == 1 and out is None:
        return markdown(sections[0][1])
    text = combined(sections, [str(p) for p in paths])
    if out is not None:
        atomic_write_bytes(out, text.encode())
    return text


def _plots(cfg: ExperimentConfig, out: Path, results: dict[str, dict[str, Any]]) -> None:
    from forgevla_cli.plots import plot_bars, plot_lines

    if not results:
        return
    bars = (
        ("success_rate", "success.png", "success rate (mean over seeds)", "rollout success per method"),
        ("action_error", "action-error.png", "action error (normalised L1)", "held-out action error"),
        ("margin", "margin.png", "margin", "task margin of the latents"),
    )
    for key, name, label, title in bars:
        if all(r.get(key) is not None for r in results.values()):
            plot_bars({n: r[key] for n, r in results.items()}, out / "plots" / name, label, f"{cfg.suite}: {title}")
    series = {
        n: [(x["round"], x["task_loss"]) for x in r["rounds"] if x.get("task_loss") is not None]
        for n, r in results.items()
    }
    plot_lines(series, out / "plots" / "loss.png", "round", "mean local task loss", f"{cfg.suite}: losses per round")
    for key, label in ROUND_PLOTS.items():
        series = {
            n: [(x["round"], x[key]) for x in r["rounds"] if x.get(key) is not None]
            for n, r in results.items()
            if not r.get("centralized")
        }
        if any(series.values()):
            name = key.replace("_", "-")
            plot_lines(series, out / "plots" / f"{name}.png", "round", label, f"{cfg.suite}: {label} per round")
