"""``forgevla experiment``: the paper's protocol on a simulated suite, every method, resumable, over seeds;
``forgevla experiment report DIR...``: the report again from results.json alone."""

from __future__ import annotations

import shlex
from pathlib import Path

import click

from forgevla_cli.cli.common import echo_json, state
from forgevla_cli.cli.options import SEED_TYPE, json_option

EXAMPLE = """\b
Examples:
  forgevla experiment pipelines/experiments/tabletop-reach.toml --out build/exp/reach
  forgevla experiment pipelines/experiments/tabletop-goal.toml --out build/exp/goal --only fedavg,forgevla
  forgevla experiment grid.toml --out build/exp/g --seed 0 &   (one seed per process, one per core;
  forgevla experiment grid.toml --out build/exp/g --seed 1      then without --seed: the report)
  forgevla experiment report build/exp/reach build/exp/goal --out RESULTS.md

\b
CONFIG.toml (every key but suite has a default):
  suite = "tabletop-reach"
  seeds = [0, 1, 2]   (or seed = 0: one seed; each seed runs in OUT/seed-N/)
  vary = "all"        ("all": data, round-0 model and training follow each seed;
                       "training": data and round 0 from the first seed, only the
                       local training's seeds vary)
  [data]        episodes_per_task = 20, seed_fraction = 0.1, held_out_per_task = 2
  [partition]   clients = 10, tasks_per_client = 3
  [federation]  rounds = 10, local_epochs = 3, batch_size = 32, lr_encoder = 1e-3, lr_decoder = 1e-3,
                warmup_steps = 5, alpha_cp = 0.2, tau = 0.07, alpha_ag = 0.1, max_steps,
                lr_schedule = "constant", round_decay = 1.0, cooldown_rounds = 0 (the last K
                rounds anneal both rates along one cosine to 0), pretrain_epochs = 0,
                carry_optimizer = false, server_epochs = 0, server_opt, server_lr
  [methods]     run = ["centralized", "fedavg", "fedprox", "forgevla", "cp-only", "ag-only"],
                fedprox_mu = [0.01, 0.1]; the controls "server-alone" (the seed step alone),
                "local-only" (each site alone), "fedavg-ratio" (FedAvg at forgevla's norm ratio),
                "NAME-datafree" / "NAME-datafree-cold" (no seed step; no warm start either)
  [evaluate]    rollouts = true, episodes_per_task = 5, ks = [1, 3, 5], diagnose = true, tsne = true,
                workers = 2, rollout_seeds = "per-seed" (each seed its own starting conditions;
                "shared": every seed the same ones)
  [policy]      chunk, execute, decoder_hidden, state_delta, patch (8 or 16), dropout, cameras
                (the policy's config)

\b
Intervals (95%): Student t over the seeds (success, action error, task distance, margin; a claim's
differences paired on the same seeds), the coverage checked by simulation at 3 and 5 seeds. Each
claim is a set of paired differences: "holds", "does not hold" or "not resolved at 95%".
"""


class DefaultRun(click.Group):
    """``forgevla experiment CONFIG --out DIR`` is ``forgevla experiment run CONFIG --out DIR``: anything
    but a subcommand's name (or the help flag) first means ``run``, so the command line of old works."""

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        if args and args[0] not in self.commands and args[0] not in ctx.help_option_names:
            args = ["run", *args]
        return super().parse_args(ctx, args)

    def format_usage(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        formatter.write_usage(ctx.command_path, "[run] CONFIG --out DIR [OPTIONS] | report DIR... [--out FILE]")


@click.group("experiment", cls=DefaultRun, epilog=EXAMPLE, invoke_without_command=False, no_args_is_help=True)
def experiment_command() -> None:
    """The paper's protocol on a simulated suite, once per seed, with intervals and the paper's claims
    checked (`forgevla experiment CONFIG --out DIR`, i.e. `run`); `report` writes the report again from
    results.json alone."""


@experiment_command.command("run", epilog=EXAMPLE)
@click.argument("config", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--out", "-o", required=True, type=click.Path(file_okay=False, path_type=Path), help="Run folder.")
@click.option("--only", help="Comma-separated methods to run now (the others later, or never).")
@click.option(
    "--threads",
    type=click.IntRange(min=1),
    default=1,
    show_default=True,
    help="Torch threads for training (one per core is fastest only on an otherwise idle machine).",
)
@click.option(
    "--seed",
    type=SEED_TYPE,
    help="Run only this one of the config's seeds, in OUT/seed-N/ (one process per seed side by side; "
    "then the command without --seed writes the grid's report).",
)
@json_option
def run_command(config: Path, out: Path, only: str | None, threads: int, seed: int | None, as_json: bool) -> None:
    """Run the paper's protocol from CONFIG: simulated data, a public seed set, a task-level non-i.i.d.
    split over N clients, E rounds x P local epochs per method, and the evaluation of each final model;
    once per seed, each in OUT/seed-N/.

    \b
    Methods: centralized (one model on the union of the clients' data, same epochs), fedavg, fedprox
    (once per mu), forgevla (CP loss + adaptive aggregation), cp-only, ag-only. Each final checkpoint
    gets rollouts (success rate, Pass@K), the held-out action error and the collapse diagnostics.
    Writes OUT/results.json, OUT/RESULTS.md (means over seeds with 95% intervals, the claims as paired
    differences) and OUT/plots/, and the same per seed in OUT/seed-N/; a killed run continues where it
    stopped when started again with the same CONFIG and OUT.
    """
    import torch

    from forgevla_cli.experiment.config import load_experiment
    from forgevla_cli.experiment.runner import stderr_log
    from forgevla_cli.experiment.seeds import SeedGrid, seed_folder

    cfg = load_experiment(config)
    torch.set_num_threads(threads)
    methods = tuple(m.strip() for m in only.split(",")) if only else ()
    log = None if state().quiet else stderr_log
    grid = SeedGrid(cfg, out, log)
    summary = grid.run(methods) if seed is None else grid.run_seed(seed, methods)
    folder = out if seed is None else seed_folder(out, seed)
    if as_json:
        echo_json(summary)
    else:
        click.echo((folder / "RESULTS.md").read_text())


@experiment_command.command("report")
@click.argument("dirs", nargs=-1, required=True, type=click.Path(exists=True, path_type=Path))
@click.option(
    "--out", "-o", type=click.Path(dir_okay=False, path_type=Path), help="Also write the combined markdown here."
)
def report_command(dirs: tuple[Path, ...], out: Path | None) -> None:
    """Write each run folder's RESULTS.md again from its results.json alone (no checkpoints needed; a
    results.json file may stand for its folder), and print the report (several DIRs: one combined
    markdown, a section per grid; --out FILE writes that combined markdown to FILE). A grid whose seeds
    still run (no results.json yet) reports the rows its seed folders have finished, marked partial."""
    from forgevla_cli.experiment.report import regenerate

    click.echo(regenerate(list(dirs), out), nl=False)


@experiment_command.command("compare")
@click.argument("dirs", nargs=-1, required=True, type=click.Path(exists=True, path_type=Path))
@click.option("--out", "-o", type=click.Path(dir_okay=False, path_type=Path), help="Write the markdown table here.")
@click.option("--plot", type=click.Path(dir_okay=False, path_type=Path), help="PNG: success against the setting.")
@click.option("--rows", help="Comma-separated rows for the table and the plot [default: every row].")
@json_option
def compare_command(
    dirs: tuple[Path, ...], out: Path | None, plot: Path | None, rows: str | None, as_json: bool
) -> None:
    """Runs side by side (e.g. the same grid at P = 1, 2, 3, 5): each method's success per run with its
    95% interval and its paired difference from the first run on the same seeds; BASE* rows are BASE's
    best server learning rate in each run. --plot draws success against the numeric setting that varies.
    The table's first line is the command that wrote it.

    \b
    Example:
      forgevla experiment compare results/drift-p1 results/drift-p2 results/drift-p3 \\
          --rows 'fedavg,forgevla,fedavgm*' --plot drift.png --out drift.md
    """
    from forgevla_cli.experiment.compare import compare, compare_markdown, plot_compare, select_rows
    from forgevla_cli.experiment.report import load_summary
    from forgevla_cli.fsutil import atomic_write_bytes

    result = compare([(p.name if p.is_dir() else p.parent.name, load_summary(p)) for p in dirs])
    chosen = [r.strip() for r in rows.split(",") if r.strip()] if rows else None
    if chosen:
        result = select_rows(result, chosen)
    args = [*map(str, dirs)] + (["--rows", ",".join(chosen)] if chosen else [])
    args += (["--plot", str(plot)] if plot else []) + (["--out", str(out)] if out else [])
    command = " ".join(["forgevla experiment compare", *map(shlex.quote, args)])
    text = compare_markdown(result, command)
    if out is not None:
        atomic_write_bytes(out, text.encode())
    if plot is not None:
        plot_compare(result, plot)
    if as_json:
        echo_json(result)
    else:
        click.echo(text, nl=False)
