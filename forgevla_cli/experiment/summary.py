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
SUCCESS_INTERVAL = "t over seeds"
WILSON_ONLY = "one seed: Wilson interval of its rollouts only"
"""How a method's success interval was taken (``success_interval`` in results.json)."""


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
    """One method over its seeds: mean success with the t interval over its per-seed success rates
    (with one seed: none, and the pooled rollouts' Wilson interval, labelled, in its place), the
    seed-level figures with t intervals, the rounds averaged."""
    first = next(iter(by_seed.values()))
    out: dict[str, Any] = {k: first.get(k) for k in STATIC}
    out["base"] = out["base"] or first.get("method")
    out["control"] = first.get("control")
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
        rates = [stats.success_rate(t) for t in seeds]
        out["success_rate"] = _mean(rates)
        out["success_ci"] = stats.t_interval(rates, within=stats.RATE)
        out["success_interval"] = SUCCESS_INTERVAL if len(rates) > 1 else WILSON_ONLY
        out["success_wilson"] = stats.wilson(sum(k for t in seeds for k, _ in t), sum(n for t in seeds for _, n in t))
        out["per_seed_success"] = {str(s): rate for s, rate in zip(by_seed, rates, strict=True)}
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


def _success(result: dict[str, Any], cfg: ExperimentConfig) -> float | None:
    tally = counts(result, cfg)
    return None if tally is None else stats.success_rate(tally)


def _value(result: dict[str, Any], cfg: ExperimentConfig, measure: str) -> float | None:
    return _success(result, cfg) if measure == "success" else _seed_value(result, measure)


def paired(
    values_a: list[float], values_b: list[float], strict: bool = True, within: stats.Interval | None = None
) -> dict[str, Any]:
    """The mean of the per-seed differences ``a - b``, their paired t interval (cut to ``within``) and its
    side of 0 (with one seed: no interval, and the reason)."""
    ci = stats.paired_t(values_a, values_b, within=within)
    mean = _mean([x - y for x, y in zip(values_a, values_b, strict=True)])
    out = {"seeds": len(values_a), "mean": mean, "ci": ci, "side": stats.side(ci, strict)}
    return out | ({"reason": stats.ONE_SEED} if len(values_a) == 1 else {})


def difference(
    cfg: ExperimentConfig, per_seed: PerSeed, a: str, b: str, measure: str, strict: bool = True
) -> dict[str, Any]:
    """``a - b`` on the seeds both ran: the mean over seeds and the paired t interval of the per-seed
    differences (success: each seed's mean task success), and on which side of 0 it lies."""
    seeds = [s for s, r in per_seed.items() if a in r and b in r]
    va, vb = ([_value(per_seed[s][m], cfg, measure) for s in seeds] for m in (a, b))
    measured = bool(seeds) and all(v is not None for v in (*va, *vb))
    d = (
        paired(
            [float(v) for v in va if v is not None],
            [float(v) for v in vb if v is not None],
            strict,
            stats.RATE_DIFFERENCE if measure == "success" else None,
        )
        if measured
        else {"seeds": len(seeds), "mean": None, "ci": None, "side": None}
    )
    return {
        "a": a,
        "b": b,
        "relation": ">" if strict else ">=",
        "measure": measure,
        **d,
        "interval": "paired t over seeds",
    }


def _claim(text: str, measure: str, diffs: list[dict[str, Any]]) -> dict[str, Any]:
    verdict = stats.verdict([d["side"] for d in diffs])
    out = {"claim": text, "measure": measure, "verdict": verdict, "holds": verdict == "holds", "differences": diffs}
    return out | _reason(diffs, verdict)


def _reason(diffs: list[dict[str, Any]], verdict: str) -> dict[str, Any]:
    """Why a claim is not resolved where a difference stood on one seed (no interval over seeds)."""
    return {"reason": stats.ONE_SEED} if verdict != "does not hold" and any(d.get("reason") for d in diffs) else {}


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


def is_control(name: str, result: dict[str, Any]) -> bool:
    """A control row (what a site or the server gets without federating, a data-free twin, FedAvg at
    forgevla's norm ratio): compared against, never picked as forgevla's row or the tuned baseline."""
    return bool(result.get("control")) or name in CONTROL_ROWS or name.endswith(("-datafree", "-datafree-cold"))


def headline(cfg: ExperimentConfig, per_seed: PerSeed, methods: dict[str, Any]) -> dict[str, Any] | None:
    """forgevla's best row minus the best tuned baseline (FedAvg, FedProx, the server optimisers, any of
    their server-lr rows; no control row), each picked by its mean over its seeds; a baseline run on only
    some of forgevla's seeds competes only when none ran on all of them (a one-seed mean is not set
    against a three-seed one). The selection is not corrected for, so with many rows the interval is
    somewhat optimistic for the baseline picked."""

    def baseline(n: str, r: dict[str, Any]) -> bool:
        return not r.get("centralized") and r.get("base", n) not in ABLATION_FAMILY and not is_control(n, r)

    rows = {n: r for n, r in methods.items() if not is_control(n, r)}
    measure = score_measure(cfg, per_seed, list(rows))
    ours = _best(rows, lambda n, r: r.get("base", n) == "forgevla", measure)
    if ours is None:
        return None
    covered = set(methods[ours].get("seeds") or [])
    theirs = _best(rows, lambda n, r: baseline(n, r) and covered <= set(r.get("seeds") or []), measure)
    theirs = theirs or _best(rows, baseline, measure)
    if theirs is None:
        return None
    d = difference(cfg, per_seed, ours, theirs, measure, True)
    return d | {"verdict": stats.verdict([d["side"]]), "label": MEASURES[measure][0]}


# -- does federating pay? ---------------------------------------------------------------------------------
CONTROL_ROWS = ("server-alone", "local-only", "fedavg-ratio", "forgevla-datafree-cold")
"""The control rows by name (besides each method's ``<method>-datafree`` twin)."""
Partition = dict[str, list[int]]
"""client -> the suite's task indices it holds (a seed folder's partition.json)."""


def _own_tasks(result: dict[str, Any], partition: Partition | None) -> list[list[int]] | None:
    """Each site's tasks: local-only's ``per_site`` where it names them, else the grid's partition."""
    sites = result.get("per_site") or []
    if sites and all(site.get("tasks") for site in sites):
        return [[int(t) for t in site["tasks"]] for site in sites]
    return [list(tasks) for tasks in partition.values()] if partition else None


def own_success(result: dict[str, Any], tasks: list[list[int]]) -> float | None:
    """A federated row's success on each site's own tasks, the mean over sites (as local-only's
    ``own_success_rate`` is taken); None where its per-task results lack one of them."""
    rate = {int(t["task"]): int(t["successes"]) / int(t["episodes"]) for t in result.get("per_task") or []
            if int(t["episodes"]) > 0}  # fmt: skip
    if not tasks or any(t not in rate for site in tasks for t in site):
        return None
    return float(np.mean([np.mean([rate[t] for t in site]) for site in tasks]))


def _local_own(result: dict[str, Any]) -> float | None:
    if result.get("own_success_rate") is not None:
        return float(result["own_success_rate"])
    sites = [s.get("own_success_rate") for s in result.get("per_site") or []]
    return float(np.mean(sites)) if sites and all(v is not None for v in sites) else None


def _own_difference(per_seed: PerSeed, row: str, partition: Partition | None) -> dict[str, Any] | None:
    """``row`` on each site's own tasks minus local-only's own-task success, paired by seed; None where
    either side's figures are missing on a seed both ran."""
    ours, theirs = [], []
    for rows in per_seed.values():
        if row not in rows or "local-only" not in rows:
            continue
        tasks = _own_tasks(rows["local-only"], partition)
        mine = own_success(rows[row], tasks) if tasks else None
        local = _local_own(rows["local-only"])
        if mine is None or local is None:
            return None
        ours.append(mine)
        theirs.append(local)
    return paired(ours, theirs, within=stats.RATE_DIFFERENCE) if ours else None


def _spread(values: dict[str, list[float]]) -> dict[str, Any] | None:
    """min / max over sites of each site's mean over seeds, with the sites' names."""
    means = {c: float(np.mean(v)) for c, v in values.items() if v}
    if not means:
        return None
    lo, hi = min(means, key=lambda c: means[c]), max(means, key=lambda c: means[c])
    return {"min": means[lo], "min_site": lo, "max": means[hi], "max_site": hi, "sites": len(means)}


def _control(per_seed: PerSeed, methods: dict[str, Any], name: str) -> dict[str, Any]:
    """A control row's success over seeds; local-only's own-task success and its sites' spread too."""
    m = methods[name]
    out = {"success_rate": m.get("success_rate"), "success_ci": m.get("success_ci"), "seeds": m["seeds"]}
    if name != "local-only":
        return out
    results = [rows[name] for rows in per_seed.values() if name in rows]
    own = [_local_own(r) for r in results]
    if own and all(v is not None for v in own):
        values = [float(v) for v in own if v is not None]
        out |= {
            "own_success_rate": float(np.mean(values)),
            "own_success_ci": stats.t_interval(values, within=stats.RATE),
        }
    sites: dict[str, dict[str, list[float]]] = {"all": {}, "own": {}}
    for r in results:
        for site in r.get("per_site") or []:
            for key, into in (("success_rate", sites["all"]), ("own_success_rate", sites["own"])):
                if site.get(key) is not None:
                    into.setdefault(str(site["client"]), []).append(float(site[key]))
    return out | {"sites": {k: _spread(v) for k, v in sites.items()}}


CONTROL_WHAT = {
    "server-alone": "the server alone: its seed-set step each round, no site data",
    "local-only": "each site alone",
    "forgevla-datafree-cold": "forgevla without the seed step or the warm start",
    "fedavg-ratio": "FedAvg at forgevla's mean norm ratio as server lr",
}
"""What each control row stands for, as the report names it."""


def _entry(against: str, what: str, tasks: str, d: dict[str, Any] | None, status: str = "run") -> dict[str, Any]:
    """One comparison of the federating section: ``row - against`` with its verdict, or why it is not."""
    out: dict[str, Any] = {"against": against, "what": what, "tasks": tasks, "status": status}
    if d is None:
        return out
    out |= {k: d[k] for k in ("seeds", "mean", "ci", "side") if k in d} | {"verdict": stats.verdict([d["side"]])}
    return out | ({"reason": d["reason"]} if d.get("reason") else {})


def federating(
    cfg: ExperimentConfig,
    per_seed: PerSeed,
    methods: dict[str, Any],
    top: dict[str, Any] | None,
    partition: Partition | None = None,
) -> dict[str, Any] | None:
    """Does federating pay? Each federated row the report recommends (forgevla's best row and the best
    tuned baseline, as the headline picks them) minus the server alone on its seed set, minus each site
    alone (all tasks, and each site's own tasks), forgevla also minus the best tuned baseline; and minus
    the data-free twins and FedAvg at forgevla's norm ratio where the grid ran them. Success only (None
    without rollouts); a control the grid did not run is listed as not run."""
    if top is None or top["measure"] != "success":
        return None
    picks = [(top["a"], "forgevla"), (top["b"], "best tuned baseline")]
    out_rows = []
    for row, role in picks:
        items: list[dict[str, Any]] = []
        add = items.append
        for control in ("server-alone", "local-only"):
            if control in methods:
                add(_entry(control, CONTROL_WHAT[control], "all", difference(cfg, per_seed, row, control, "success")))
            else:
                add(_entry(control, CONTROL_WHAT[control], "all", None, "not run"))
        if "local-only" in methods:
            own = _own_difference(per_seed, row, partition)
            status = "run" if own else "not computed: no per-site tasks or no per-task results"
            add(_entry("local-only", CONTROL_WHAT["local-only"], "own", own, status))
        if role == "forgevla":
            add(_entry(top["b"], "the best tuned baseline", "all", top))
        extras = [f"{row}-datafree"] + (["forgevla-datafree-cold", "fedavg-ratio"] if role == "forgevla" else [])
        for twin in extras:
            if twin in methods and twin != row:
                what = CONTROL_WHAT.get(twin, "its data-free twin (no seed step, warm start kept)")
                add(_entry(twin, what, "all", difference(cfg, per_seed, row, twin, "success")))
        out_rows.append({"method": row, "role": role, "comparisons": items})
    controls = {
        n: _control(per_seed, methods, n)
        for n, r in methods.items()
        if is_control(n, r) and methods[n].get("success_rate") is not None
    }
    return {"rows": out_rows, "controls": controls}
