"""results.json, a Markdown table shaped like the paper's Tables 2, 3 and 5, the claims, and the plots."""

from __future__ import annotations

import math
from dataclasses import asdict
from pathlib import Path
from typing import Any

from forgevla_cli.experiment.config import ExperimentConfig
from forgevla_cli.fsutil import atomic_write_bytes, atomic_write_json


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


def claims(results: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """The paper's claims, each checked on these results (a claim whose methods did not run: left out)."""
    out: list[dict[str, Any]] = []
    fedprox = sorted(n for n in results if n.startswith("fedprox"))

    def shown(names: list[str]) -> dict[str, float]:
        label = score(results[names[0]])[0]
        key = "success_rate" if label == "success rate" else "action_error"
        return {n: float(results[n][key]) for n in names}

    def s(name: str) -> float:
        return score(results[name])[1]

    order = ["centralized", "forgevla", "fedavg"]
    if all(n in results for n in order):
        c, f, a = (s(n) for n in order)
        holds = c >= f > a and all(a > s(p) for p in fedprox)
        text = "centralized >= forgevla > fedavg" + (" > fedprox" if fedprox else "")
        label = score(results["fedavg"])[0]
        out.append({"claim": f"{text} ({label})", "holds": holds, "values": shown([*order, *fedprox])})
    abl = ["fedavg", "cp-only", "ag-only", "forgevla"]
    if all(n in results for n in abl):
        none, cp, ag, both = (s(n) for n in abl)
        label = score(results["fedavg"])[0]
        out.append({"claim": f"ablation: none < cp-only, ag-only < both ({label})",
                    "holds": none < cp < both and none < ag < both, "values": shown(abl)})  # fmt: skip
    names = ["centralized", "fedavg", *fedprox, "forgevla"]
    if all(results.get(n, {}).get("margin") is not None for n in ["centralized", "fedavg", "forgevla"]):
        m = {n: float(results[n]["margin"]) for n in names if results.get(n, {}).get("margin") is not None}
        d = {n: float(results[n]["mean_nearest_distance"]) for n in m}
        for label, values in (("margin", m), ("task distance", d)):
            fp = [values[p] for p in fedprox if p in values]
            out.append(
                {
                    "claim": f"collapse: {label} of fedavg" + (", fedprox" if fp else "") + " < centralized",
                    "holds": values["fedavg"] < values["centralized"] and all(p < values["centralized"] for p in fp),
                    "values": values,
                }
            )
            out.append({"claim": f"collapse reduced by forgevla: {label} forgevla > fedavg",
                        "holds": values["forgevla"] > values["fedavg"], "values": values})  # fmt: skip
    return out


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


def _step_lines(steps: dict[str, Any]) -> list[str]:
    rows, best = steps["rows"], steps["best"]
    if not any(r["base"] != n for n, r in rows.items()):
        return []
    lines = [
        "",
        "## Server step",
        "",
        "Per federated method: its server optimiser and learning rate (empty: the optimiser's default), its score, "
        "the mean over rounds of |aggregate| / |FedAvg mean| (eq. 6's step against FedAvg's, before the server "
        "optimiser) and of the server step's norm. **Bold**: the best row of each swept method.",
        "",
        "| Method | Server opt | Server lr | Score | Of centralized | Result / mean norm | Server step norm |",
        "|---|---|---|---|---|---|---|",
    ]
    share = steps.get("of_centralized", {})
    for n, r in rows.items():
        swept = any(x["base"] == r["base"] and x is not r for x in rows.values())
        name = f"**{n}**" if swept and best.get(r["base"]) == n else n
        lr = "" if r["server_lr"] is None else f"{r['server_lr']:g}"
        pct = f"{100 * share[n]:.0f}%" if n in share else "-"
        lines.append(
            f"| {name} | {r['server_opt'] or ''} | {lr} | {_num(r['score'], 3)} | {pct} | "
            f"{_num(r['norm_ratio'], 2)} | {_num(r['server_step_norm'], 3)} |"
        )
    return lines


def markdown(cfg: ExperimentConfig, results: dict[str, dict[str, Any]], checked: list[dict[str, Any]]) -> str:
    ks = [str(k) for k in cfg.ks]
    lines = [
        f"# Experiment on `{cfg.suite}`",
        "",
        f"N = {cfg.clients} clients, s = {cfg.tasks_per_client} tasks per client, E = {cfg.rounds} rounds x "
        f"P = {cfg.local_epochs} local epochs; {cfg.episodes_per_task} expert episodes per task "
        f"(seed-set fraction p = {cfg.seed_fraction:g}), {cfg.held_out_per_task} held-out per task; "
        f"rollouts: {cfg.eval_episodes_per_task} per task" + ("" if cfg.rollouts else " (not run)") + ".",
        "",
        "## Methods (Table 2)",
        "",
        "| Method | # Params (M) | # Trainable (M) | Success (%) | "
        + " | ".join(f"Pass@{k} (%)" for k in ks)
        + " | Action error | Task distance | Margin | Train (min) |",
        "|---" * (8 + len(ks)) + "|",
    ]
    for name, r in results.items():
        pk = r.get("pass_at_k") or {}
        lines.append(
            f"| {name} | {r['params'] / 1e6:.2f} | {r['trainable_params'] / 1e6:.2f} | {_pct(r.get('success_rate'))} | "
            + " | ".join(_pct(pk.get(k)) for k in ks)
            + f" | {_num(r.get('action_error'))} | {_num(r.get('mean_nearest_distance'))} | {_num(r.get('margin'), 2)}"
            + f" | {r['train_s'] / 60:.1f} |"
        )
    prox = [n for n in results if n.startswith("fedprox")]
    if prox:
        lines += ["", "## FedProx (Table 3)", "", "| Method | mu | Success (%) | Action error |", "|---|---|---|---|"]
        for name in ["fedavg", *prox, "forgevla"]:
            if name in results:
                r = results[name]
                lines.append(
                    f"| {name} | {r['prox_mu']:g} | {_pct(r.get('success_rate'))} | {_num(r.get('action_error'))} |"
                )
    abl = [n for n in ["fedavg", "cp-only", "ag-only", "forgevla"] if n in results]
    if abl:
        head = "| CP loss | Adaptive aggregation | Method | Success (%) | Action error | Margin |"
        lines += ["", "## Ablation (Table 5)", "", head, "|---|---|---|---|---|---|"]
        for name in abl:
            r = results[name]
            marks = f"| {'yes' if r['cp'] else ''} | {'yes' if r['ag'] else ''} | {name} | "
            lines.append(
                marks + f"{_pct(r.get('success_rate'))} | {_num(r.get('action_error'))} | {_num(r.get('margin'), 2)} |"
            )
    lines += _step_lines(step_sizes(results))
    if checked:
        lines += ["", "## Claims", ""]
        for c in checked:
            verdict = "holds" if c["holds"] else "does NOT hold"
            vals = ", ".join(f"{k} {_num(v, 3)}" for k, v in c["values"].items())
            lines.append(f"- {c['claim']}: **{verdict}** ({vals})")
    lines += [
        "",
        "Action error: mean L1 of the predicted action chunk on held-out episodes, in normalised units. "
        "Task distance: mean cosine distance from each task's mean latent to the nearest other task's; "
        "margin: that over the mean within-task spread (`forgevla diagnose`). Larger = less collapse; a model "
        "whose latents ignore the frame and state has almost no spread, so its margin can be large while its "
        "tasks sit together: read both.",
        "",
    ]
    return "\n".join(lines)


ROUND_PLOTS = {
    "norm_ratio": "|result| / |fedavg mean|",
    "mean_pairwise_cosine": "mean pairwise cosine of the updates",
    "server_step_norm": "norm of the server step",
    "fedavg_norm": "norm of the fedavg mean",
}
"""The aggregation diagnostics plotted per round and federated method."""


def write_report(cfg: ExperimentConfig, out: Path, results: dict[str, dict[str, Any]]) -> dict[str, Any]:
    from forgevla_cli.plots import plot_bars, plot_lines

    checked = claims(results)
    summary = {"config": asdict(cfg), "methods": results, "claims": checked, "server_step": step_sizes(results)}
    atomic_write_json(out / "results.json", summary)
    atomic_write_bytes(out / "RESULTS.md", markdown(cfg, results, checked).encode())
    if results:
        if all(r.get("success_rate") is not None for r in results.values()):
            plot_bars(
                {n: r["success_rate"] for n, r in results.items()},
                out / "plots" / "success.png",
                "success rate",
                f"{cfg.suite}: rollout success per method",
            )
        plot_bars(
            {n: r["action_error"] for n, r in results.items()},
            out / "plots" / "action-error.png",
            "action error (normalised L1)",
            f"{cfg.suite}: held-out action error",
        )
        if all(r.get("margin") is not None for r in results.values()):
            plot_bars(
                {n: r["margin"] for n, r in results.items()},
                out / "plots" / "margin.png",
                "margin",
                f"{cfg.suite}: task margin of the latents",
            )
        series = {n: [(x["round"], x["task_loss"]) for x in r["rounds"]] for n, r in results.items()}
        plot_lines(
            series, out / "plots" / "loss.png", "round", "mean local task loss", f"{cfg.suite}: losses per round"
        )
        for key, label in ROUND_PLOTS.items():
            series = {
                n: [(x["round"], x[key]) for x in r["rounds"] if x.get(key) is not None]
                for n, r in results.items()
                if not r.get("centralized")
            }
            if any(series.values()):
                name = key.replace("_", "-")
                plot_lines(series, out / "plots" / f"{name}.png", "round", label, f"{cfg.suite}: {label} per round")
    return summary
