"""``forgevla experiment``: the paper's protocol on a simulated suite, every method, resumable."""

from __future__ import annotations

from pathlib import Path

import click

from forgevla_cli.cli.common import echo_json, state
from forgevla_cli.cli.options import json_option

EXAMPLE = """\b
Examples:
  forgevla experiment pipelines/experiments/tabletop-reach.toml --out build/exp/reach
  forgevla experiment pipelines/experiments/tabletop-goal.toml --out build/exp/goal --only fedavg,forgevla

\b
CONFIG.toml (every key but suite has a default):
  suite = "tabletop-reach"
  seed = 0
  [data]        episodes_per_task = 20, seed_fraction = 0.1, held_out_per_task = 2
  [partition]   clients = 10, tasks_per_client = 3
  [federation]  rounds = 10, local_epochs = 3, batch_size = 32, lr_encoder = 3e-4, lr_decoder = 1e-4,
                warmup_steps = 20, alpha_cp = 0.2, tau = 0.07, alpha_ag = 0.1, max_steps
  [methods]     run = ["centralized", "fedavg", "fedprox", "forgevla", "cp-only", "ag-only"],
                fedprox_mu = [0.01, 0.1]
  [evaluate]    rollouts = true, episodes_per_task = 5, ks = [1, 3, 5], diagnose = true, tsne = true,
                workers = 2
  [policy]      chunk, execute, decoder_hidden (the policy's config)
"""


@click.command("experiment", epilog=EXAMPLE)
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
@json_option
def experiment_command(config: Path, out: Path, only: str | None, threads: int, as_json: bool) -> None:
    """Run the paper's protocol from CONFIG: simulated data, a public seed set, a task-level non-i.i.d.
    split over N clients, E rounds x P local epochs per method, and the evaluation of each final model.

    \b
    Methods: centralized (one model on the union of the clients' data, same epochs), fedavg, fedprox
    (once per mu), forgevla (CP loss + adaptive aggregation), cp-only, ag-only. Each final checkpoint
    gets rollouts (success rate, Pass@K), the held-out action error and the collapse diagnostics.
    Writes OUT/results.json, OUT/RESULTS.md and OUT/plots/; a killed run continues where it stopped
    when started again with the same CONFIG and OUT.
    """
    import torch

    from forgevla_cli.experiment.config import load_experiment
    from forgevla_cli.experiment.runner import Experiment, stderr_log

    cfg = load_experiment(config)
    torch.set_num_threads(threads)
    methods = tuple(m.strip() for m in only.split(",")) if only else ()
    log = None if state().quiet else stderr_log
    summary = Experiment(cfg, out, log).run(methods)
    if as_json:
        echo_json(summary)
    else:
        click.echo((out / "RESULTS.md").read_text())
