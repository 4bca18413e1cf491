"""Grids side by side: the same methods in runs that differ in one or two settings (the averaging period P
with E x P fixed, the partition, where the labels come from), each method's success per run with its
interval, and its paired difference from the first run on the seeds both ran.

A row is a method by name, or ``BASE*``: per run, the best of BASE's server-lr sweep rows there (the tuned
baseline of that run, its learning rate named in the cell). Differences pair runs by seed: the same seed's
success of one method in two runs, through the experiment's paired t interval over seeds (none on one
seed, and then no verdict)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from forgevla_cli.errors import UsageError
from forgevla_cli.experiment import stats
from forgevla_cli.experiment.config import config_from_dict
from forgevla_cli.experiment.summary import counts, paired

IGNORED = {"workers", "methods", "fedprox_mu", "server_lrs", "variants", "seeds", "seed", "data_seed", "policy"}
"""Config keys that do not tell two runs apart (which rows ran, parallelism, which seeds)."""
COMPARE_FORMAT = 1


def varying(configs: list[dict[str, Any]]) -> list[str]:
    """The config keys whose values differ between the runs (their labels)."""
    keys = sorted({k for c in configs for k in c} - IGNORED)
    return [k for k in keys if len({repr(c.get(k)) for c in configs}) > 1]


def _best(summary: dict[str, Any], base: str) -> str | None:
    """The best (by mean success) of ``base``'s server-lr sweep rows in one run."""
    rows = [
        (m.get("success_rate"), name)
        for name, m in summary["methods"].items()
        if m.get("base") == base and name != base and name.startswith(f"{base}-lr")
    ]
    rows = [(s, n) for s, n in rows if s is not None]
    return max(rows)[1] if rows else None


def _row_names(summaries: list[dict[str, Any]]) -> list[str]:
    names: list[str] = []
    for s in summaries:
        names += [n for n in s["methods"] if n not in names]
    bases = sorted({n.split("-lr")[0] for n in names if "-lr" in n})
    return names + [f"{b}*" for b in bases]


def _method(summary: dict[str, Any], row: str) -> str | None:
    if row.endswith("*"):
        return _best(summary, row[:-1])
    return row if row in summary["methods"] else None


def _counts(summary: dict[str, Any], method: str) -> dict[int, Any]:
    cfg = config_from_dict(summary["config"])
    out = {}
    for seed, rows in summary["per_seed"].items():
        if method in rows:
            c = counts(rows[method], cfg)
            if c is not None:
                out[int(seed)] = c
    return out


def _difference(a: dict[int, Any], b: dict[int, Any]) -> dict[str, Any] | None:
    """mean success(b) - success(a) on the seeds both have, with the paired t interval over them."""
    seeds = sorted(set(a) & set(b))
    xa, xb = [a[s] for s in seeds], [b[s] for s in seeds]
    if not seeds or any(
        len(x) != len(y) or [n for _, n in x] != [n for _, n in y] for x, y in zip(xa, xb, strict=True)
    ):
        return None  # other tasks or another number of rollouts: not the same measurement
    d = paired([stats.success_rate(y) for y in xb], [stats.success_rate(x) for x in xa], within=stats.RATE_DIFFERENCE)
    word = {True: "higher", False: "lower", None: "not resolved at 95%"}[d["side"]]
    return {"seeds": seeds, "mean": d["mean"], "ci": d["ci"], "verdict": word} | (
        {"reason": d["reason"]} if "reason" in d else {}
    )


def compare(summaries: list[tuple[str, dict[str, Any]]]) -> dict[str, Any]:
    """The comparison of several runs' summaries (name, summary), the first one the reference."""
    if len(summaries) < 2:
        raise UsageError("compare needs two runs or more")
    suites = {s["config"]["suite"] for _, s in summaries}
    if len(suites) > 1:
        raise UsageError(f"compare: the runs are on different suites ({', '.join(sorted(suites))})")
    keys = varying([s["config"] for _, s in summaries])
    runs = [{"name": n, "setting": {k: s["config"].get(k) for k in keys}, "seeds": s["seeds"]} for n, s in summaries]
    rows = []
    ref = summaries[0][1]
    for row in _row_names([s for _, s in summaries]):
        cells: list[dict[str, Any] | None] = []
        ref_method = _method(ref, row)
        ref_counts = _counts(ref, ref_method) if ref_method else {}
        for i, (_, s) in enumerate(summaries):
            method = _method(s, row)
            if method is None:
                cells.append(None)
                continue
            m = s["methods"][method]
            cell = {"method": method, "success": m.get("success_rate"), "ci": m.get("success_ci"), "seeds": m["seeds"]}
            if i and ref_method:
                cell["vs_first"] = _difference(ref_counts, _counts(s, method))
            cells.append(cell)
        rows.append({"row": row, "cells": cells})
    return {"format": COMPARE_FORMAT, "suite": suites.pop(), "varying": keys, "runs": runs, "rows": rows}


def _cell(cell: dict[str, Any] | None, row: str) -> str:
    if cell is None or cell["success"] is None:
        return "-"
    ci = cell["ci"]
    text = f"{100 * cell['success']:.1f}" + (f" [{100 * ci[0]:.0f}, {100 * ci[1]:.0f}]" if ci else "")
    if row.endswith("*"):
        text += f" ({cell['method'].split('-lr')[-1]})"
    d = cell.get("vs_first")
    if d and d["ci"]:
        text += f"; {100 * d['mean']:+.1f} [{100 * d['ci'][0]:+.0f}, {100 * d['ci'][1]:+.0f}] {d['verdict']}"
    elif d:
        text += f"; {100 * d['mean']:+.1f} (no interval: one seed) {d['verdict']}"
    return text


def compare_markdown(result: dict[str, Any], command: str) -> str:
    """A table: a row per method, a column per run (success [95%], and from the second run on its paired
    difference from the first run's, with the computed verdict)."""
    heads = [
        f"`{r['name']}`"
        + (" (" + ", ".join(f"{k} = {v}" for k, v in r["setting"].items()) + ")" if r["setting"] else "")
        for r in result["runs"]
    ]
    lines = [
        f"Written by `{command}` from each run's results.json. Success in % over seeds "
        f"({', '.join(str(len(r['seeds'])) for r in result['runs'])} seeds) [95% t interval over seeds]; from "
        "the second column on, the paired difference from the first column on the same seeds [95%, paired t "
        "over seeds] and whether it is higher, lower or not resolved at 95% (one seed: no interval, not "
        "resolved). `BASE*`: the best server learning rate of BASE's sweep in that run (named in brackets).",
        "",
        "| method | " + " | ".join(heads) + " |",
        "|---|" + "---|" * len(heads),
    ]
    for row in result["rows"]:
        if all(c is None or c["success"] is None for c in row["cells"]):
            continue
        lines.append(f"| {row['row']} | " + " | ".join(_cell(c, row["row"]) for c in row["cells"]) + " |")
    return "\n".join(lines) + "\n"


def select_rows(result: dict[str, Any], rows: list[str]) -> dict[str, Any]:
    """``result`` with only the named rows, in its own order; a name that is no row is refused with the
    rows there are (a typo would otherwise give an empty table)."""
    known = [r["row"] for r in result["rows"]]
    unknown = [r for r in rows if r not in known]
    if unknown:
        raise UsageError(f"--rows: no row {', '.join(unknown)} in these runs (rows: {', '.join(known)})")
    return {**result, "rows": [r for r in result["rows"] if r["row"] in rows]}


def plot_compare(result: dict[str, Any], path: Path) -> None:
    """Success against the one numeric setting the runs differ in (e.g. local_epochs), a line per
    method with its 95% intervals as error bars."""
    from forgevla_cli.plots import plot_intervals

    numeric = [k for k in result["varying"] if all(isinstance(r["setting"][k], int | float) for r in result["runs"])]
    if len(numeric) < 1:
        raise UsageError(f"--plot: the runs differ in no numeric setting ({', '.join(result['varying'])})")
    key = "local_epochs" if "local_epochs" in numeric else numeric[0]
    series: dict[str, list[tuple[float, float, float, float]]] = {}
    for row in result["rows"]:
        points = []
        for run, cell in zip(result["runs"], row["cells"], strict=True):
            if cell and cell["success"] is not None and cell["ci"]:
                points.append((float(run["setting"][key]), cell["success"], cell["ci"][0], cell["ci"][1]))
        if len(points) > 1:
            series[row["row"]] = points
    plot_intervals(series, path, key, "success rate (95% interval)", f"{result['suite']}: success against {key}")
