"""``forgevla aggregate``: validate the sites' update files and write the next global checkpoint."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from forgevla_cli.cli.common import echo_json, error_line, info
from forgevla_cli.cli.options import bounded, json_option
from forgevla_cli.errors import EXIT_FAILURE, UsageError
from forgevla_cli.federated.checkpoint import next_checkpoint_path
from forgevla_cli.federated.options import BOUNDS, DEFAULTS, SERVER_OPTIMIZERS, STRATEGIES
from forgevla_cli.validate import NON_NEGATIVE_COUNT

SERVER_EPOCHS = 2
"""The server's epochs on its seed set per round when given one (the headline grids' server_epochs)."""

EXAMPLE = """\b
Examples:
  forgevla aggregate updates/*.pt
  forgevla aggregate updates/*.pt --global global/ --out global/global-0003.pt
  forgevla aggregate updates/*.pt --strategy fedavg
  forgevla aggregate updates/*.pt --server-opt fedadam --server-lr 0.05   # state kept in the checkpoint
  forgevla aggregate updates/*.pt --seed-set seed-triplets/   # + 2 epochs on the public seed set (the recipe)
  forgevla aggregate updates/*.pt --skip-invalid --max-update-norm 50
  forgevla aggregate --seed-set seed-triplets/ --global server-alone/   # no sites: the server-alone control
  forgevla aggregate updates/*.pt --participation-prob 0.5 --population-samples 120000

The output defaults to the next global-NNNN.pt beside the global checkpoint (never over an existing
file); the report goes beside it as global-NNNN.json. An --out named global-NNNN.pt must carry the next
round's number (sites and the next step read the round from it); any other name is a trial checkpoint
that only whoever names it uses. A step that does not publish its checkpoint leaves no report.
With --seed-set and no UPDATE, the round is the server's seed step alone (the control a site compares
the federation with: what the public seed set gives without any site).
"""


@click.command("aggregate", epilog=EXAMPLE)
@click.argument("updates", metavar="[UPDATE]...", nargs=-1, type=click.Path(path_type=Path))
@click.option("--global", "global_path", type=click.Path(path_type=Path), help="Global checkpoint (file or folder).")
@click.option("--out", "-o", type=click.Path(path_type=Path), help="Checkpoint to write [default: the next one].")
@click.option("--strategy", type=click.Choice(STRATEGIES), default=DEFAULTS.strategy, show_default=True)
@click.option("--alpha-ag", type=bounded(BOUNDS["alpha_ag"]), default=DEFAULTS.alpha_ag, show_default=True)
@click.option(
    "--eps-ag",
    type=bounded(BOUNDS["eps_ag"]),
    default=DEFAULTS.eps_ag,
    show_default=True,
    help="Regulariser of ||g_i||^2, relative to the updates' mean squared norm.",
)
@click.option(
    "--participation-prob",
    type=bounded(BOUNDS["participation_prob"]),
    help="Clients were sampled with this probability: weights w_i / p (unbiased with --population-samples).",
)
@click.option(
    "--population-samples",
    type=bounded(BOUNDS["population_samples"]),
    help="Samples of all clients (sampled or not) [default: the participants' / p, a biased ratio estimate].",
)
@click.option(
    "--server-opt",
    type=click.Choice(SERVER_OPTIMIZERS),
    default=DEFAULTS.server_opt,
    show_default=True,
    help="Server optimiser over the aggregate: sgd, FedAvgM, FedAdam or FedYogi (as Flower defines them).",
)
@click.option(
    "--server-lr",
    type=bounded(BOUNDS["server_lr"]),
    help="Server learning rate [default: 1 sgd and fedavgm, 0.1 fedadam, 0.01 fedyogi; at most 10 for sgd and "
    "fedavgm, 1 for fedadam and fedyogi].",
)
@click.option("--server-momentum", type=bounded(BOUNDS["server_momentum"]), default=DEFAULTS.server_momentum,
              show_default=True, help="FedAvgM's momentum.")  # fmt: skip
@click.option("--server-beta1", type=bounded(BOUNDS["server_beta1"]), default=DEFAULTS.server_beta1,
              show_default=True, help="FedAdam/FedYogi first-moment decay.")  # fmt: skip
@click.option("--server-beta2", type=bounded(BOUNDS["server_beta2"]), default=DEFAULTS.server_beta2,
              show_default=True, help="FedAdam/FedYogi second-moment decay.")  # fmt: skip
@click.option("--server-tau", type=bounded(BOUNDS["server_tau"]), default=DEFAULTS.server_tau,
              show_default=True, help="FedAdam/FedYogi adaptivity (added to sqrt(v)).")  # fmt: skip
@click.option(
    "--seed-set",
    type=click.Path(path_type=Path, exists=True, file_okay=False),
    help="The public annotated seed set (triplets) the server trains each aggregate on (with --server-epochs).",
)
@click.option(
    "--server-epochs",
    type=bounded(NON_NEGATIVE_COUNT),
    help=f"Epochs on --seed-set after each aggregation [default with --seed-set: {SERVER_EPOCHS}]; its "
    "optimiser state is kept beside the checkpoints.",
)
@click.option("--skip-invalid", is_flag=True, help="Aggregate the valid updates, list the others, exit 1.")
@click.option("--max-update-norm", type=bounded(BOUNDS["max_update_norm"]), help="Reject larger updates.")
@click.option("--clip-update-norm", type=bounded(BOUNDS["clip_update_norm"]), help="Scale larger updates down.")
@json_option
def aggregate_command(
    updates: tuple[Path, ...],
    global_path: Path | None,
    out: Path | None,
    strategy: str,
    alpha_ag: float,
    eps_ag: float,
    participation_prob: float | None,
    population_samples: int | None,
    skip_invalid: bool,
    max_update_norm: float | None,
    clip_update_norm: float | None,
    server_opt: str,
    server_lr: float | None,
    server_momentum: float,
    server_beta1: float,
    server_beta2: float,
    server_tau: float,
    seed_set: Path | None,
    server_epochs: int | None,
    as_json: bool,
) -> None:
    """Aggregate UPDATE files into the next global checkpoint and refresh the task bank.

    Every update is validated first (format, base checkpoint and round, tensors, numbers, duplicates);
    nothing is written unless all pass, or --skip-invalid is given. forgevla: the paper's adaptive
    aggregation (eq. 6) solved through the N x N Gram matrix; fedavg: the sample-weighted mean. Both
    refresh the bank rows of the tasks the clients uploaded.
    """
    from forgevla_cli.federated.aggregate import NothingValid
    from forgevla_cli.federated.options import aggregate_options
    from forgevla_cli.jobs.aggregate import InvalidUpdates, server_step
    from forgevla_cli.jobs.checkpoints import global_checkpoint

    options = aggregate_options(
        {
            "strategy": strategy,
            "alpha_ag": alpha_ag,
            "eps_ag": eps_ag,
            "participation_prob": participation_prob,
            "population_samples": population_samples,
            "max_update_norm": max_update_norm,
            "clip_update_norm": clip_update_norm,
            "server_opt": server_opt,
            "server_lr": server_lr,
            "server_momentum": server_momentum,
            "server_beta1": server_beta1,
            "server_beta2": server_beta2,
            "server_tau": server_tau,
        }
    )
    if not updates and seed_set is None:
        raise UsageError("no UPDATE file given (a round without sites, the server-alone control, needs --seed-set)")
    if not updates and server_epochs == 0:
        raise UsageError("no UPDATE file and --server-epochs 0: the round would change nothing")
    path, ckpt, sha = global_checkpoint(global_path, verify=True)
    if server_epochs and seed_set is None:
        raise UsageError("--server-epochs needs --seed-set DIR (the public seed set the server holds)")
    if server_epochs is None:
        server_epochs = SERVER_EPOCHS
    refine = None
    if seed_set is not None and server_epochs:
        from forgevla_cli.jobs.aggregate import REFINE_STATE, seed_set_refine

        target = out or next_checkpoint_path(path, ckpt.round)
        refine = seed_set_refine(seed_set, server_epochs, target.parent / REFINE_STATE, ckpt.round)

    def listed(rejected: list[tuple[str, str]]) -> None:
        for _, reason in rejected:
            error_line(reason)

    try:
        done = server_step(path, ckpt, sha, updates, options, out, skip_invalid, on_rejected=listed, refine=refine)
    except InvalidUpdates as err:
        info(f"{len(err.rejected)} of {err.total} update(s) invalid; nothing written (--skip-invalid "
             "aggregates the others)")  # fmt: skip
        sys.exit(EXIT_FAILURE)
    except NothingValid:
        info("no valid update left; nothing written")
        sys.exit(EXIT_FAILURE)
    report = done.report
    if as_json:
        echo_json(report)
    elif not updates:
        r = report["server_refine"]
        info(f"round {report['round']} (server alone): {server_epochs} epoch(s) on {r['episodes']} seed-set "
             f"episodes, task loss {r['task_loss']:.4f}, |step| {r['round_step_norm']:.4g} -> {done.path}")  # fmt: skip
    else:
        for c in report["clients"]:
            info(
                f"  {c['client']:<16} n={c['num_samples']:<7} w={c['weight']:.3f} beta={c['beta']:.3f} "
                f"|g|={c['update_norm']:.4g} proj fedavg {c['projection_fedavg']:.3f} -> {c['projection_result']:.3f}"
            )
        info(
            f"round {report['round']} ({options.strategy}, server {options.server_opt}, {len(report['clients'])} "
            f"updates): |fedavg| {report['fedavg_norm']:.4g}, |step| {report['server_step_norm']:.4g}, mean cosine "
            f"{_maybe(report['mean_pairwise_cosine'])}; bank rows refreshed "
            f"{len(report['bank_refreshed'])}/{len(ckpt.instructions)} -> {done.path}"
        )
        if "server_refine" in report:
            r = report["server_refine"]
            after = _maybe(r["norm_ratio_after_seed_step"])
            info(f"  server seed step: {server_epochs} epoch(s) on {r['episodes']} episodes, task loss "
                 f"{r['task_loss']:.4f}, |step| / |fedavg| after it {after}")  # fmt: skip
    for note in report.get("server_refine", {}).get("state_notes", []):
        info(f"note: {note}")
    if done.rejected:
        sys.exit(EXIT_FAILURE)


def _maybe(value: float | None) -> str:
    return "-" if value is None else f"{value:.3f}"
