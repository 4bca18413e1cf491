"""From each seed's per-method results to the figures over seeds: means with intervals, the paper's claims
as paired differences with a computed verdict, and forgevla against the best tuned baseline.

Works on results.json contents only (no checkpoints, no torch), so a committed results.json regenerates
its report anywhere. The interval methods are those of :mod:`forgevla_cli.experiment.stats`."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from forgevla_cli.experiment import stats
from forgevla_cli.experiment.config import ExperimentConfig

PerSeed = dict[int, dict[str, dict[str, Any]]]
"""seed -> method name -> that method's result.json on that seed."""
SEED_FIGURES = ("action_error", "margin", "mean_nearest_distance", "mean_spread")
"""Per-seed figures given as a mean over seeds with a t interval."""
STATIC = (
    "cp", "ag", "prox_mu", "centralized", "server_opt", "server_lr", "base", "lr_scale", "server_epochs", "params",
    "trainable_params",
)  # fmt: skip
"""What a method's rows share on every seed (taken from its first seed)."""
ABLATION_FAMILY = ("forgevla", "cp-only", "ag-only")
"""Methods (and their server-lr rows) that carry one of forgevla's two parts: not baselines."""


def counts(result: dict[str, Any], cfg: ExperimentConfig) -> list[tuple[int, int]] | None:
    """Per task (successes, rollouts); from the per-task rates where an older result.json lacks counts."""
    if result.get("per_task"):
        return [(int(t["successes"]), int(t["episodes"])) for t in result["per_task"]]
    if result.get("per_task_success"):
        n = cfg.eval_episodes_per_task
        return [(round(rate * n), n) for rate in result["per_task_success"]]
    return None


def _mean(values: list[float]) -> float | None:
    return float(np.mean(values)) if values else None


def _mean_rounds(rows: list[list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """Round by round, the mean over seeds of each figure the rounds report."""
    out = []
    for r, group in enumerate(zip(*rows, strict=False), start=1):
        # first-seen order, not a set's: the same results give the same bytes in every process
        keys = dict.fromkeys(k for row in group for k, v in row.items() if isinstance(v, int | float) and k != "round")
        out.append({"round": r, **{k: _mean([float(x[k]) for x in group if x.get(k) is not None]) for k in keys}})
    return out


def summarize_method(cfg: ExperimentConfig, by_seed: dict[int, dict[str, Any]]) -> dict[str, Any]:
    """One method over its seeds: mean success with the two-level bootstrap interval (and the pooled
    Wilson interval as a cross-check), the seed-level figures with t intervals, the rounds averaged."""
    first = next(iter(by_seed.values()))
    out: dict[str, Any] = {k: first.get(k) for k in STATIC}
    out["base"] = out["base"] or first.get("method")
    out["seeds"] = sorted(by_seed)
    out["train_s"] = _mean([float(r["train_s"]) for r in by_seed.values()])
    for key in SEED_FIGURES:
        values = [float(r[key]) for r in by_seed.values() if r.get(key) is not None]
        if len(values) == len(by_seed):
            out[key] = _mean(values)
            out[f"{key}_ci"] = stats.t_interval(values)
    tallies = [counts(r, cfg) for r in by_seed.values()]
    if all(t is not None for t in tallies):
        seeds = [t for t in tallies if t is not None]
        out["success_rate"] = _mean([stats.success_rate(t) for t in seeds])
        out["success_ci"] = stats.bootstrap_success(seeds)
        out["success_wilson"] = stats.wilson(sum(k for t in seeds for k, _ in t), sum(n for t in seeds for _, n in t))
        out["per_seed_success"] = {str(s): stats.success_rate(t) for s, t in zip(by_seed, seeds, strict=True)}
        if len({len(t) for t in seeds}) == 1:  # per task, pooled over seeds: [successes, rollouts]
            out["per_task_counts"] = [
                [sum(t[i][0] for t in seeds), sum(t[i][1] for t in seeds)] for i in range(len(seeds[0]))
            ]
        ks = set.intersection(*(set(r.get("pass_at_k") or {}) for r in by_seed.values()))
        out["pass_at_k"] = {k: _mean([float(r["pass_at_k"][k]) for r in by_seed.values()]) for k in sorted(ks)}
    out["rounds"] = _mean_rounds([r.get("rounds", []) for r in by_seed.values()])
    return out


def summarize(cfg: ExperimentConfig, per_seed: PerSeed) -> dict[str, dict[str, Any]]:
    """Every method that ran on at least one seed, in the grid's order (a method run on only some seeds
    with ``--only`` is summarised over those)."""
    names: list[str] = []
    for results in per_seed.values():
        names += [n for n in results if n not in names]
    return {n: summarize_method(cfg, {s: r[n] for s, r in per_seed.items() if n in r}) for n in names}


# -- paired differences ---------------------------------------------------------------------------------
MEASURES: dict[str, tuple[str, str]] = {
    "success": ("success rate", "points"),
    "action_error": ("held-out action error, lower is better: differences of minus the error", ""),
    "margin": ("margin", ""),
    "mean_nearest_distance": ("task distance", ""),
}
"""measure -> (how a claim names it, the unit its differences are shown in)."""


def _seed_value(result: dict[str, Any], measure: str) -> float | None:
    """A method's figure on one seed, oriented so that larger is better."""
    if measure == "action_error":
        return None if result.get("action_error") is None else -float(result["action_error"])
    value = result.get(measure)
    return None if value is None else float(value)


def difference(
    cfg: ExperimentConfig, per_seed: PerSeed, a: str, b: str, measure: str, strict: bool = True
) -> dict[str, Any]:
    """``a - b`` on the seeds both ran: the mean over seeds and a 95% interval (success: the paired
    two-level bootstrap; the other measures: the paired t interval), and on which side of 0 it lies."""
    seeds = [s for s, r in per_seed.items() if a in r and b in r]
    ci: stats.Interval | None = None
    mean: float | None = None
    if seeds and measure == "success":
        ta, tb = ([counts(per_seed[s][m], cfg) for s in seeds] for m in (a, b))
        if all(t is not None for t in (*ta, *tb)):
            xa, xb = [t for t in ta if t is not None], [t for t in tb if t is not None]
            mean = _mean([stats.success_rate(x) - stats.success_rate(y) for x, y in zip(xa, xb, strict=True)])
            ci = stats.bootstrap_paired(xa, xb)
    elif seeds:
        va, vb = ([_seed_value(per_seed[s][m], measure) for s in seeds] for m in (a, b))
        if all(v is not None for v in (*va, *vb)):
            fa, fb = [float(v) for v in va if v is not None], [float(v) for v in vb if v is not None]
            mean = _mean([x - y for x, y in zip(fa, fb, strict=True)])
            ci = stats.paired_t(fa, fb)
    return {
        "a": a,
        "b": b,
        "relation": ">" if strict else ">=",
        "measure": measure,
        "seeds": len(seeds),
        "mean": mean,
        "ci": ci,
        "interval": "paired bootstrap over seeds and rollouts" if measure == "success" else "paired t over seeds",
        "side": stats.side(ci, strict),
    }


def _claim(text: str, measure: str, diffs: list[dict[str, Any]]) -> dict[str, Any]:
    verdict = stats.verdict([d["side"] for d in diffs])
    return {"claim": text, "measure": measure, "verdict": verdict, "holds": verdict == "holds", "differences": diffs}


def score_measure(cfg: ExperimentConfig, per_seed: PerSeed, names: list[str]) -> str:
    """Success where every one of these methods has rollouts on every seed, else the action error."""
    ok = all(counts(r[n], cfg) is not None for r in per_seed.values() for n in names if n in r)
    return "success" if ok else "action_error"


def claims(cfg: ExperimentConfig, per_seed: PerSeed, methods: dict[str, Any]) -> list[dict[str, Any]]:
    """The paper's claims as paired differences on the same seeds (a claim whose methods did not run is
    left out): the success order, the ablation, and the two collapse claims per collapse figure."""
    out: list[dict[str, Any]] = []
    fedprox = sorted(n for n in methods if n.startswith("fedprox"))

    def diff(measure: str) -> Callable[[str, str, bool], dict[str, Any]]:
        def d(a: str, b: str, strict: bool) -> dict[str, Any]:
            return difference(cfg, per_seed, a, b, measure, strict)

        return d

    if all(n in methods for n in ("centralized", "forgevla", "fedavg")):
        m = score_measure(cfg, per_seed, ["centralized", "forgevla", "fedavg", *fedprox])
        d = diff(m)
        diffs = [d("centralized", "forgevla", False), d("forgevla", "fedavg", True)]
        diffs += [d("fedavg", p, True) for p in fedprox]
        text = "centralized >= forgevla > fedavg" + (" > fedprox" if fedprox else "")
        out.append(_claim(f"{text} ({MEASURES[m][0]})", m, diffs))
    if all(n in methods for n in ("fedavg", "cp-only", "ag-only", "forgevla")):
        m = score_measure(cfg, per_seed, ["fedavg", "cp-only", "ag-only", "forgevla"])
        d = diff(m)
        pairs = [("cp-only", "fedavg"), ("ag-only", "fedavg"), ("forgevla", "cp-only"), ("forgevla", "ag-only")]
        out.append(_claim(f"ablation: none < cp-only, ag-only < both ({MEASURES[m][0]})", m,
                          [d(a, b, True) for a, b in pairs]))  # fmt: skip
    if all(methods.get(n, {}).get("margin") is not None for n in ("centralized", "fedavg", "forgevla")):
        prox = [p for p in fedprox if methods[p].get("margin") is not None]
        for m in ("margin", "mean_nearest_distance"):
            d, label = diff(m), MEASURES[m][0]
            below = [d("centralized", n, True) for n in ("fedavg", *prox)]
            out.append(_claim(f"collapse: {label} of fedavg" + (", fedprox" if prox else "") + " < centralized",
                              m, below))  # fmt: skip
            out.append(_claim(f"collapse reduced by forgevla: {label} forgevla > fedavg", m,
                              [d("forgevla", "fedavg", True)]))  # fmt: skip
    return out


def _best(methods: dict[str, Any], keep: Callable[[str, dict[str, Any]], bool], measure: str) -> str | None:
    key = "success_rate" if measure == "success" else "action_error"
    sign = 1.0 if measure == "success" else -1.0
    rows = [(sign * float(r[key]), n) for n, r in methods.items() if keep(n, r) and r.get(key) is not None]
    return max(rows)[1] if rows else None


def headline(cfg: ExperimentConfig, per_seed: PerSeed, methods: dict[str, Any]) -> dict[str, Any] | None:
    """forgevla's best row minus the best tuned baseline (FedAvg, FedProx, the server optimisers, any of
    their server-lr rows), each picked by its mean over its seeds; a baseline run on only some of
    forgevla's seeds competes only when none ran on all of them (a one-seed mean is not set against a
    three-seed one). The selection is not corrected for, so with many rows the interval is somewhat
    optimistic for the baseline picked."""

    def baseline(n: str, r: dict[str, Any]) -> bool:
        return not r.get("centralized") and r.get("base", n) not in ABLATION_FAMILY

    measure = score_measure(cfg, per_seed, list(methods))
    ours = _best(methods, lambda n, r: r.get("base", n) == "forgevla", measure)
    if ours is None:
        return None
    covered = set(methods[ours].get("seeds") or [])
    theirs = _best(methods, lambda n, r: baseline(n, r) and covered <= set(r.get("seeds") or []), measure)
    theirs = theirs or _best(methods, baseline, measure)
    if theirs is None:
        return None
    d = difference(cfg, per_seed, ours, theirs, measure, True)
    return d | {"verdict": stats.verdict([d["side"]]), "label": MEASURES[measure][0]}
