"""pipelines/experiments/RESULTS.md from the grids' summaries: one narrative per suite whose every figure is
read from a results.json (means, t intervals, verdicts, seeds, rollouts, wall times, machine) and whose
wording follows the verdicts, so the page cannot say more than the statistics do, nor go stale unseen.

Pure: the grids (their summaries as :func:`forgevla_cli.experiment.report.load_summary` gives them, and their
grid files' commands) in, Markdown out. Reading the committed files is the caller's
(``pipelines/experiments/write_results.py``)."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from forgevla_cli.experiment.config import ExperimentConfig, config_from_dict, seed_episodes, task_list
from forgevla_cli.experiment.report import PAPER_LIBERO_GOAL, statistics_text

RESULTS = "pipelines/experiments/results"
"""Where the grids' run folders live, as the page's commands name them."""


@dataclass(frozen=True)
class Grid:
    """One grid as the page reports it: its grid file's facts, and what its committed folder holds."""

    name: str
    suite: str
    config: str  # the grid file, relative to the repository
    command: str  # the grid file's own command line (its header)
    planned: tuple[str, ...]  # the rows the grid file lists
    seeds: tuple[int, ...]  # the seeds the grid file lists
    summary: dict[str, Any] | None = None  # None: no finished row committed
    started: bool = False  # its folder is committed (config written) though no row finished
    waiting: dict[int, tuple[str, ...]] = field(default_factory=dict)  # seed -> rows finished in the seed's
    # folder that the grid's results.json does not hold yet
    history: str = ""  # for a grid of an earlier protocol: the commit that committed its results


@dataclass(frozen=True)
class Figure:
    """A comparison file written by `forgevla experiment compare`."""

    path: str  # relative to pipelines/experiments
    command: str
    grids: tuple[str, ...]
    plot: str = ""  # its PNG, relative to pipelines/experiments


@dataclass(frozen=True)
class HistoryFile:
    """A committed file that is no result of the current grids, kept for the record."""

    path: str
    commit: str
    what: str


SUITES = {"tabletop-reach": "tabletop-reach", "tabletop-goal": "tabletop-goal", "libero-goal": "LIBERO-Goal"}
"""The suites the page narrates, in its order, with their headings."""

PREFACE = """# Experiments at CPU scale

Written by `python pipelines/experiments/write_results.py` (`make reports`) from the committed results alone:
each grid's `pipelines/experiments/results/<grid>/results.json`, or, for a grid still running, its seed
folders' finished rows. Every figure on this page is filled in from those files, and every word about a
claim follows the verdict the statistics give (below); `tests/analysis/test_narrative.py` fails when this
file differs from what the generator writes. Each grid's own report (every table, per task and per seed) is
the `RESULTS.md` in its folder, written by `forgevla experiment report`. Earlier runs and their write-ups
are in CHANGELOG.md and the git history."""

LIBERO_PREFACE = (
    "Each LIBERO-Goal grid so far is **one training seed**: a row's interval is the Wilson interval of its "
    "pooled rollouts, which leaves out the training's spread, and no claim is decided on one seed. These grids "
    "also depart from LeRobot's LIBERO protocol: soft resets (the simulation is reused between rollouts, where "
    "LeRobot rebuilds it), a 16-D proprioceptive state, frames rendered at 128 x 128 and seen by the policy at "
    "64 x 64, and design choices (the policy's inputs, the schedule) made on the very init states 0-9 the "
    "rollouts report. The committed grids ran before evaluation followed LeRobot's protocol (hard resets, its "
    "8-D state, init states by list); the protocol-conformant grids are `libero-goal-tune` (settings chosen on "
    "init states 40-49) and `libero-goal-claims` (3 seeds, reported on 0-9), below; until they run, read "
    "these rows as the compact policy's learnability on LIBERO-Goal, not as the paper's benchmark."
)
PAPER_SETTING = (
    "The paper's column is its Tables 2 and 5 in another setting: 50 rollouts per task, a 3.9 B-parameter "
    "InternVLA-M1 (LoRA), 50 human demonstrations per task"
)

ROLLOUT_SEEDS = {
    "shared": "every seed rolls out from the same starting conditions",
    "per-seed": "each seed rolls out from its own starting conditions",
}


# -- numbers ------------------------------------------------------------------------------------------
def _pct(v: float) -> str:
    return f"{100 * v:.1f}"


def success(row: dict[str, Any]) -> str:
    """A row's success in percent: the mean [t interval over seeds]; on one seed, labelled, the Wilson
    interval of its rollouts alone."""
    rate = row.get("success_rate")
    if rate is None:
        return "no rollouts"
    ci = row.get("success_ci")
    if ci is not None:
        return f"{_pct(rate)} [{_pct(ci[0])}, {_pct(ci[1])}]"
    lo, hi = row.get("success_wilson") or (0.0, 1.0)
    return f"{_pct(rate)} (one seed; rollouts only: [{_pct(lo)}, {_pct(hi)}])"


def _num(v: Any, digits: int) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def _figure(row: dict[str, Any], key: str, digits: int) -> str:
    ci = row.get(f"{key}_ci")
    text = _num(row.get(key), digits)
    return text if ci is None else f"{text} [{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]"


def amount(d: dict[str, Any]) -> str:
    """A difference's mean and paired interval, in points for success rates (or why it has none)."""
    scale, digits, unit = (100.0, 1, " points") if d.get("measure", "success") == "success" else (1.0, 4, "")
    if d.get("mean") is None:
        return "not measured"
    text = f"{scale * d['mean']:+.{digits}f}{unit}"
    if d.get("ci") is None:
        return text + " (one seed: no interval over seeds)"
    lo, hi = d["ci"]
    return text + f" [{scale * lo:+.{digits}f}, {scale * hi:+.{digits}f}]"


def difference(d: dict[str, Any]) -> str:
    """``a - b`` with its paired interval."""
    return f"{d['a']} - {d['b']}" + (": not measured" if d.get("mean") is None else f" {amount(d)}")


def side_words(d: dict[str, Any]) -> str:
    """Where one difference's interval lies, in words that never claim more than its side."""
    if d.get("mean") is None:
        return "not measured"
    if d.get("ci") is None:
        return "undecided (one seed)"
    if d.get("side") is True:
        return "at or above 0" if d.get("relation") == ">=" else "above 0"
    if d.get("side") is False:
        return "below 0"
    return "not separated from 0"


def verdict_words(verdict: str | None) -> str:
    """A verdict in bold, as the statistics give it: the page's only way to say "holds"."""
    if verdict == "holds":
        return "**holds**"
    if verdict == "does not hold":
        return "**does not hold**"
    return "**not resolved at 95%**"


def plainly(d: dict[str, Any], a: str, b: str) -> str:
    """What a one-difference verdict means, in plain words (never more than the verdict)."""
    verdict = d.get("verdict")
    if verdict == "holds":
        return f"{a} is above {b}"
    if verdict == "does not hold":
        return f"{a} is below {b}"
    if d.get("mean") is not None and d.get("ci") is None:
        return "one seed decides nothing"
    return "the interval does not exclude 0"


# -- one grid -----------------------------------------------------------------------------------------
def _cfg(grid: Grid) -> ExperimentConfig | None:
    return config_from_dict(grid.summary["config"]) if grid.summary else None


def setting(cfg: ExperimentConfig, seeds: list[int]) -> str:
    """The grid's setting, from its config: sites, rounds, data, seeds, rollouts."""
    tasks = len(task_list(cfg))
    labels = "the simulator's" if cfg.labels == "simulator" else "`forgevla annotate` with a seed-set classifier"
    server = f"the server's seed step {cfg.server_epochs} epoch(s) a round" if cfg.server_epochs else "no seed step"
    who = "one training seed" if len(seeds) == 1 else f"{len(seeds)} seeds ({', '.join(map(str, seeds))})"
    rollouts = (
        f"{cfg.eval_episodes_per_task} rollouts per task ({tasks} tasks, {tasks * cfg.eval_episodes_per_task} per "
        f"row and seed), {ROLLOUT_SEEDS.get(cfg.rollout_seeds, cfg.rollout_seeds)}"
        if cfg.rollouts
        else "no rollouts"
    )
    return (
        f"N = {cfg.clients} sites, s = {cfg.tasks_per_client} of {tasks} tasks each, E = {cfg.rounds} rounds x "
        f"P = {cfg.local_epochs} local epochs, {cfg.episodes_per_task} expert episodes per task "
        f"({seed_episodes(cfg)} in the public seed set), {server}, labels: {labels}; {who}; {rollouts}."
    )


def wall(run: dict[str, Any] | None) -> str:
    """The grid's wall time and machine, as its results record them."""
    if not run:
        return "Wall time and machine: not recorded."
    parts = []
    if run.get("seeds_wall_s") is not None:
        parts.append(f"{run['seeds_wall_s'] / 60:.0f} min summed over its seeds' own logs")
    if run.get("wall_s") is not None:
        span = f", {run['started']} to {run['finished']}" if run.get("started") else ""
        parts.append(
            f"{run['wall_s'] / 60:.1f} min in the grid's own command ({run.get('invocations')} invocation(s){span})"
        )
    text = "Wall time: " + ("; ".join(parts) if parts else "not recorded")
    m = run.get("machine") or {}
    if m:
        threads = sorted({t for t in run.get("torch_threads") or [] if t is not None}) or [m.get("torch_threads")]
        text += (
            f". Machine: {m.get('platform')}, {m.get('cores')} cores ({m.get('usable_cores')} usable), Python "
            f"{m.get('python')}, torch {m.get('torch')}, {' / '.join(map(str, threads))} torch thread(s)"
        )
    else:
        text += ". Machine: not recorded in a partial report"
    return text + "."


def roles(summary: dict[str, Any]) -> dict[str, str]:
    """Which row the report picked as forgevla's and as the best tuned baseline."""
    top = summary.get("headline") or {}
    out = {}
    if top.get("a"):
        out[top["a"]] = "forgevla's row"
    if top.get("b"):
        out[top["b"]] = "best tuned baseline"
    return out


def rows_table(summary: dict[str, Any], paper: bool = False) -> list[str]:
    """Every row: seeds, success, per-seed success, held-out action error, margin, task distance."""
    picked = roles(summary)
    head = "| Row | Seeds | Success (%) | Per seed (%) | " + ("Paper (%) | " if paper else "")
    head += "Action error | Margin | Task distance |"
    lines = [head, "|---" * (7 + paper) + "|"]
    for name, row in summary["methods"].items():
        per_seed = row.get("per_seed_success") or {}
        seeds = " / ".join(_pct(v) for v in per_seed.values()) if len(per_seed) > 1 else "-"
        label = name + (f" ({picked[name]})" if name in picked else "") + (" (control)" if row.get("control") else "")
        ref = PAPER_LIBERO_GOAL.get(name)
        lines.append(
            f"| {label} | {', '.join(map(str, row.get('seeds') or []))} | {success(row)} | {seeds} | "
            + ((f"{ref:.1f} | " if ref is not None else "- | ") if paper else "")
            + f"{_figure(row, 'action_error', 4)} | {_figure(row, 'margin', 2)} | "
            f"{_figure(row, 'mean_nearest_distance', 3)} |"
        )
    return lines


def headline_sentence(summary: dict[str, Any]) -> str:
    top = summary.get("headline")
    if not top:
        return "forgevla against the best tuned baseline: not computed (no forgevla row, or no tuned baseline)."
    label = "" if top.get("measure") == "success" else f" ({top.get('label')})"
    return (
        f"forgevla's best row ({top['a']}) minus the best tuned baseline ({top['b']}, picked by its mean and not "
        f"corrected for the pick){label}: {difference(top)} on {top['seeds']} seed(s): "
        f"{verdict_words(top['verdict'])}, {plainly(top, top['a'], top['b'])}."
    )


def claim_lines(summary: dict[str, Any]) -> list[str]:
    """The paper's claims with their verdicts, each difference with the side of 0 it lies on."""
    if not summary.get("claims"):
        return ["- No claim of the paper's can be stated on these rows."]
    out = []
    for c in summary["claims"]:
        diffs = "; ".join(f"{difference(d)}, {side_words(d)}" for d in c["differences"])
        out.append(f"- {c['claim']}: {verdict_words(c['verdict'])} ({diffs}).")
    return out


def _verb(verdict: str, n: int) -> str:
    """A verdict as the verb of a count of claims: "1 holds", "2 do not hold"."""
    one = {"holds": "holds", "does not hold": "does not hold", "not resolved at 95%": "is not resolved at 95%"}
    many = {"holds": "hold", "does not hold": "do not hold", "not resolved at 95%": "are not resolved at 95%"}
    return (one if n == 1 else many)[verdict]


def claims_prose(summary: dict[str, Any]) -> str:
    """How many of the paper's claims hold, do not hold, are not resolved: one sentence."""
    groups: dict[str, list[str]] = {"holds": [], "does not hold": [], "not resolved at 95%": []}
    for c in summary.get("claims") or []:
        groups.setdefault(c["verdict"], []).append(f"*{c['claim']}*")
    if not any(groups.values()):
        return "No claim of the paper's can be stated on these rows (they lack forgevla or FedAvg)."
    parts = [f"{len(v)} {_verb(k, len(v))} ({'; '.join(v)})" for k, v in groups.items() if v]
    return f"Of the paper's claims on this grid, {', '.join(parts)}."


def _points(d: dict[str, Any]) -> str:
    """A success difference in points with its interval, or why it has none."""
    text = f"{100 * d['mean']:+.1f} points"
    if d.get("ci") is None:
        return text + f" ({d.get('reason') or 'no interval'})"
    return text + f" [{100 * d['ci'][0]:+.1f}, {100 * d['ci'][1]:+.1f}]"


def federating_lines(summary: dict[str, Any]) -> list[str]:
    """The "Does federating pay?" lines: each recommended row minus each control (or "not run")."""
    section = summary.get("federating")
    if not section:
        return ["- Not computed: the rows lack rollouts on some seed, so there is no success to compare."]
    out = []
    controls = section.get("controls") or {}
    if controls:
        out.append(
            "- Controls' success: "
            + "; ".join(f"{n} {success(summary['methods'].get(n, c))}" for n, c in controls.items())
            + "."
        )
    for row in section["rows"]:
        for d in row["comparisons"]:
            own = ", own tasks" if d["tasks"] == "own" else ""
            head = f"- {row['method']} ({row['role']}) minus {d['against']} ({d['what']}{own}): "
            if d["status"] != "run":
                out.append(head + d["status"] + ".")
            elif d.get("mean") is None:
                out.append(head + "not measured (no rollouts on a seed both ran).")
            else:
                says = plainly(d, row["method"], d["against"])
                out.append(head + f"{_points(d)} on {d['seeds']} seed(s): {verdict_words(d['verdict'])}, {says}.")
    return out


def _by_row(rows: Mapping[int, Iterable[str]], order: tuple[str, ...]) -> str:
    """Rows and the seeds each concerns: ``fedavg (seeds 0, 1), forgevla (seed 2)``."""
    seeds: dict[str, list[int]] = {}
    for s, names in sorted(rows.items()):
        for name in names:
            seeds.setdefault(name, []).append(s)
    names = sorted(seeds, key=lambda n: (order.index(n) if n in order else len(order), n))
    return ", ".join(f"{n} (seed{'s' if len(seeds[n]) > 1 else ''} {', '.join(map(str, seeds[n]))})" for n in names)


def status_lines(grid: Grid) -> list[str]:
    """What the grid file asks for that the committed results do not hold, and the command that continues."""
    summary = grid.summary
    held: dict[int, set[str]] = {s: set() for s in grid.seeds}
    if summary is not None:
        for s, rows in (summary.get("partial") or summary["per_seed"]).items():
            held.setdefault(int(s), set()).update(rows)
    for s, rows in grid.waiting.items():
        held.setdefault(s, set()).update(rows)
    missing = {s: [r for r in grid.planned if r not in held.get(s, set())] for s in grid.seeds}
    lines = []
    if summary is not None and summary.get("partial"):
        lines.append("**Still running**: written from its seed folders' finished rows, not the grid's results.json.")
    empty = [s for s, rows in missing.items() if rows and not held.get(s)]
    if empty:
        lines.append(f"- Seeds with no finished row yet: {', '.join(map(str, empty))}.")
    late = _by_row({s: rows for s, rows in missing.items() if held.get(s)}, grid.planned)
    if late:
        lines.append(f"- Not finished yet: {late}.")
    waiting = _by_row(grid.waiting, grid.planned)
    if waiting:
        lines.append(f"- Finished in the seed folders, not yet in the grid's results.json: {waiting}.")
    todo = [r for r in grid.planned if any(r in rows for rows in missing.values())]
    if todo or grid.waiting:
        rows = todo or sorted({r for rows in grid.waiting.values() for r in rows})
        lines.append(
            f"- Continue it (finished rows are kept): `forgevla experiment {grid.config} --out {RESULTS}/{grid.name} "
            f"--only {','.join(rows)}` (one process per seed: add `--seed N --threads 1`; then the same without "
            "`--seed` writes the grid's report)."
        )
    return lines


def not_run(grid: Grid) -> list[str]:
    if grid.started:
        return [f"Started, no row finished yet: continue with `{grid.command}`."]
    return [f"Not run yet: `{grid.command}`."]


def full_section(grid: Grid, role: str) -> list[str]:
    """A headline or claims grid: setting, rows, the claims, forgevla against the best baseline, does
    federating pay, wall time, command."""
    lines = ["", f"### `{grid.name}`: {role}", ""]
    cfg = _cfg(grid)
    if cfg is None or grid.summary is None:
        return lines + not_run(grid)
    summary = grid.summary
    lines += [setting(cfg, summary["seeds"]), ""]
    status = status_lines(grid)
    lines += status + ([""] if status else [])
    top = summary.get("headline") or {}
    lead = _short(summary, ["centralized", "fedavg", top.get("b", ""), top.get("a", "")])
    many = len(summary["seeds"]) > 1
    lines += [f"Success (%, {'the mean over seeds [95% t interval]' if many else 'one seed'}): {lead}.", ""]
    lines += rows_table(summary, paper=cfg.suite == "libero-goal")
    lines += ["", headline_sentence(summary), "", claims_prose(summary)]
    if summary.get("claims"):
        lines += ["", "The paper's claims, each difference with its paired interval:", "", *claim_lines(summary)]
    if summary.get("federating") or summary.get("headline"):
        lines += ["", "Does federating pay? (success, paired t over the seeds both ran)", ""]
        lines += federating_lines(summary)
    lines += ["", wall(summary.get("run")), ""]
    lines += [f"Command (the grid file's): `{grid.command}`. Report: [`results/{grid.name}/RESULTS.md`]"
              f"(results/{grid.name}/RESULTS.md)."]  # fmt: skip
    return lines


def _short(summary: dict[str, Any], names: Iterable[str]) -> str:
    methods = summary["methods"]
    return ", ".join(f"{n} {success(methods[n])}" for n in dict.fromkeys(names) if n in methods)


def compact_item(grid: Grid) -> list[str]:
    """A grid beside the headline: its setting, the rows the comparison reads, forgevla against the best
    baseline, the claims' verdicts, wall time and command."""
    head = f"- **`{grid.name}`**" + (f" (history: committed in {grid.history})" if grid.history else "")
    cfg = _cfg(grid)
    if cfg is None or grid.summary is None:
        return [f"{head}: " + not_run(grid)[0]]
    summary = grid.summary
    top = summary.get("headline") or {}
    names = ["centralized", "fedavg", top.get("b", ""), top.get("a", ""), *summary["methods"]]
    rows = _short(summary, names if len(summary["seeds"]) == 1 or len(summary["methods"]) <= 6 else names[:4])
    verdicts = "; ".join(f"{c['claim']} {verdict_words(c['verdict'])}" for c in summary.get("claims") or [])
    lines = [
        f"{head}: {setting(cfg, summary['seeds'])}",
        f"  Success (%): {rows}.",
        f"  {headline_sentence(summary)}",
    ]
    if verdicts:
        lines.append(f"  Claims: {verdicts}.")
    lines.append(f"  {wall(summary.get('run'))}")
    lines.append(
        f"  Command: `{grid.command}`. Report: [`results/{grid.name}/RESULTS.md`](results/{grid.name}/RESULTS.md)."
    )
    lines += ["  " + s for s in status_lines(grid)]
    return lines


def figure_lines(figures: list[Figure]) -> list[str]:
    if not figures:
        return []
    lines = ["", "Comparisons across grids, paired on the same seeds (each file written by its command):", ""]
    for f in figures:
        plot = f" and [`{f.plot}`]({f.plot})" if f.plot else ""
        lines.append(f"- [`{f.path}`]({f.path}){plot} ({', '.join(f.grids)}): `{f.command}`")
    return lines


# -- the page -----------------------------------------------------------------------------------------
def _role(name: str) -> str:
    if name.endswith("-headline"):
        return "headline"
    return "claims" if name.endswith("-claims") else "other"


def _counts(summary: dict[str, Any]) -> str:
    verdicts = [c["verdict"] for c in summary.get("claims") or []]
    if not verdicts:
        return "no claim of the paper's stated"
    order = ("holds", "does not hold", "not resolved at 95%")
    return "of the paper's claims " + ", ".join(
        f"{verdicts.count(v)} {_verb(v, verdicts.count(v))}" for v in order if verdicts.count(v)
    )


def _state(grid: Grid) -> str:
    if grid.summary is None:
        return "started, no row finished yet" if grid.started else "not run yet"
    seeds = ", ".join(map(str, grid.summary["seeds"]))
    if grid.summary.get("partial"):
        one = len(grid.summary["seeds"]) == 1
        return f"still running (seed{'' if one else 's'} {seeds} hold{'s' if one else ''} finished rows)"
    return f"reported on seeds {seeds}"


def lead(grids: list[Grid]) -> list[str]:
    """The suite in short: the headline grid's comparison and claims, and whether federating pays
    against the controls (from the claims grid where it has rows, else the headline grid)."""
    heads = [g for g in grids if _role(g.name) == "headline"]
    claims = [g for g in grids if _role(g.name) == "claims"]
    parts = []
    for g in heads:
        if g.summary is None:
            parts.append(f"`{g.name}` is {_state(g)}.")
            continue
        top = g.summary.get("headline")
        versus = (
            f"forgevla minus the best tuned baseline ({top['b']}) is {amount(top)}: {verdict_words(top['verdict'])}"
            if top
            else "forgevla against the best tuned baseline is not computed"
        )
        parts.append(
            f"On `{g.name}` (seeds {', '.join(map(str, g.summary['seeds']))}), {versus}; {_counts(g.summary)}."
        )
    for g in claims:
        parts.append(f"`{g.name}`, which adds the controls on new seeds, is {_state(g)}.")
    source = next((g for g in claims if g.summary), None) or next((g for g in heads if g.summary), None)
    if source is not None and source.summary is not None and source.summary.get("federating"):
        ours = source.summary["federating"]["rows"][0]
        said = []
        for d in ours["comparisons"]:
            if d["against"] in ("server-alone", "local-only") and d["tasks"] == "all":
                if d["status"] != "run" or d.get("mean") is None:
                    said.append(f"minus {d['against']}: {d['status']}")
                else:
                    said.append(f"minus {d['against']}: {_points(d)}, {verdict_words(d['verdict'])}")
        parts.append(f"Does federating pay (`{source.name}`, {ours['method']}): {'; '.join(said)}.")
    return ["", " ".join(parts)] if parts else []


def suite_section(suite: str, grids: list[Grid], figures: list[Figure]) -> list[str]:
    lines = ["", f"## {SUITES.get(suite, suite)}"]
    current = [g for g in grids if not g.history]
    history = [g for g in grids if g.history]
    if suite == "libero-goal":
        lines += ["", LIBERO_PREFACE]
        done = [g.summary for g in current if g.summary]
        if done:
            cfgs = [config_from_dict(d["config"]) for d in done]
            params = sorted({round((r.get("params") or 0) / 1e6, 2) for d in done for r in d["methods"].values()})
            rollouts = sorted({c.eval_episodes_per_task for c in cfgs})
            demos = sorted({c.episodes_per_task for c in cfgs})
            lines += [
                "",
                f"{PAPER_SETTING}; here: {' or '.join(map(str, rollouts))} rollouts per task, a "
                f"{' or '.join(f'{p:.2f}' for p in params)} M-parameter compact policy, "
                f"{' or '.join(map(str, demos))} scripted demonstrations per task.",
            ]
        # the base grid first, then its variants; the grids with no finished row last
        for g in sorted(current, key=lambda g: (g.summary is None, g.name != suite, g.name)):
            role = "one training seed" if g.summary and len(g.summary["seeds"]) == 1 else "LIBERO-Goal grid"
            lines += full_section(g, role) if g.summary else ["", f"### `{g.name}`", "", *not_run(g)]
        return lines + figure_lines(figures)
    lines += lead(current)
    for g in current:
        if _role(g.name) == "headline":
            lines += full_section(g, "the headline grid")
    for g in current:
        if _role(g.name) == "claims":
            lines += full_section(g, "the claims grid (does federating pay?)")
    others = [g for g in current if _role(g.name) == "other"]
    if others:
        lines += ["", "### The drift, i.i.d. and annotation grids", ""]
        for g in others:
            lines += compact_item(g)
    lines += figure_lines(figures)
    if history:
        lines += [
            "",
            "### History: grids of an earlier protocol",
            "",
            "Run before the headline grids' recipe was fixed, on one seed each; kept because their results are "
            "committed, regenerated with today's statistics (one seed: rollouts-only intervals, no verdict).",
            "",
        ]
        for g in history:
            lines += compact_item(g)
    return lines


def markdown(grids: list[Grid], figures: list[Figure], history: list[HistoryFile]) -> str:
    """The whole page: the preface, one section per suite, the files kept as history, the statistics."""
    lines = [PREFACE]
    suite_of = {g.name: g.suite for g in grids}
    for suite in [*SUITES, *sorted({g.suite for g in grids} - set(SUITES))]:
        mine = [g for g in grids if g.suite == suite]
        figs = [f for f in figures if f.grids and suite_of.get(f.grids[0]) == suite]
        if mine:
            lines += suite_section(suite, mine, figs)
    if history:
        lines += ["", "## Files kept as history", ""]
        lines += [f"- `{h.path}` (committed in {h.commit}): {h.what}" for h in history]
    lines += ["", "## Statistics", "", statistics_text(), ""]
    return "\n".join(lines)
