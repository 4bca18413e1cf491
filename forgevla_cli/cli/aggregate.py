"""``forgevla aggregate``: validate the sites' update files and write the next global checkpoint."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from forgevla_cli.cli.common import echo_json, error_line, info, json_option
from forgevla_cli.cli.federation import global_checkpoint
from forgevla_cli.errors import EXIT_FAILURE, UsageError
from forgevla_cli.fsutil import FolderBusy, folder_lock

if TYPE_CHECKING:
    from forgevla_cli.federated.aggregate import AggregateOptions

SERVER_LOCK = ".forgevla-server.lock"
"""Held by the server step in the checkpoint folder: two aggregations at once are refused."""

EXAMPLE = """\b
Examples:
  forgevla aggregate updates/*.pt
  forgevla aggregate updates/*.pt --global global/ --out global/global-0003.pt
  forgevla aggregate updates/*.pt --strategy fedavg
  forgevla aggregate updates/*.pt --skip-invalid --max-update-norm 50
  forgevla aggregate updates/*.pt --participation-prob 0.5 --population-samples 120000

The output defaults to the next global-NNNN.pt beside the global checkpoint (never over an existing
file); the report goes beside it as global-NNNN.json.
"""


@click.command("aggregate", epilog=EXAMPLE)
@click.argument("updates", metavar="UPDATE...", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--global", "global_path", type=click.Path(path_type=Path), help="Global checkpoint (file or folder).")
@click.option("--out", "-o", type=click.Path(path_type=Path), help="Checkpoint to write [default: the next one].")
@click.option("--strategy", type=click.Choice(["forgevla", "fedavg"]), default="forgevla", show_default=True)
@click.option("--alpha-ag", type=click.FloatRange(min=0, min_open=True), default=0.1, show_default=True)
@click.option(
    "--eps-ag",
    type=click.FloatRange(min=0),
    default=1e-8,
    show_default=True,
    help="Regulariser of ||g_i||^2, relative to the updates' mean squared norm.",
)
@click.option(
    "--participation-prob",
    type=click.FloatRange(0, 1, min_open=True),
    help="Clients were sampled with this probability: unbiased weights w_i / p.",
)
@click.option(
    "--population-samples",
    type=click.IntRange(min=1),
    help="Samples of all clients (sampled or not) [default: estimated as the participants' / p].",
)
@click.option("--skip-invalid", is_flag=True, help="Aggregate the valid updates, list the others, exit 1.")
@click.option("--max-update-norm", type=click.FloatRange(min=0, min_open=True), help="Reject larger updates.")
@click.option("--clip-update-norm", type=click.FloatRange(min=0, min_open=True), help="Scale larger updates down.")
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
    as_json: bool,
) -> None:
    """Aggregate UPDATE files into the next global checkpoint and refresh the task bank.

    Every update is validated first (format, base checkpoint and round, tensors, numbers, duplicates);
    nothing is written unless all pass, or --skip-invalid is given. forgevla: the paper's adaptive
    aggregation (eq. 6) solved through the N x N Gram matrix; fedavg: the sample-weighted mean. Both
    refresh the bank rows of the tasks the clients uploaded.
    """
    from forgevla_cli.federated.aggregate import AggregateOptions, next_checkpoint_path

    if population_samples is not None and participation_prob is None:
        raise UsageError("--population-samples needs --participation-prob")
    options = AggregateOptions(
        strategy=strategy,
        alpha_ag=alpha_ag,
        eps_ag=eps_ag,
        participation_prob=participation_prob,
        population_samples=population_samples,
        max_update_norm=max_update_norm,
        clip_update_norm=clip_update_norm,
    )
    path, ckpt, sha = global_checkpoint(global_path)
    target = out or next_checkpoint_path(path, int(ckpt["round"]))
    try:
        with folder_lock(target.parent, SERVER_LOCK):
            _aggregate(updates, path, ckpt, sha, target, skip_invalid, as_json, options)
    except FolderBusy as err:
        raise UsageError(str(err)) from err


def _aggregate(
    updates: tuple[Path, ...],
    path: Path,
    ckpt: dict[str, Any],
    sha: str,
    target: Path,
    skip_invalid: bool,
    as_json: bool,
    options: AggregateOptions,
) -> None:
    from forgevla_cli.federated.aggregate import NothingValid, aggregate, gather
    from forgevla_cli.federated.checkpoint import save_checkpoint
    from forgevla_cli.fsutil import atomic_write_json

    if target.exists():
        raise UsageError(f"{target}: exists; the server never writes over a checkpoint")
    gathered = gather(list(updates), ckpt, sha)

    def refuse(rejected: list[tuple[str, str]]) -> None:
        for _, reason in rejected:
            error_line(reason)
        if rejected and not skip_invalid:
            info(f"{len(rejected)} of {len(updates)} update(s) invalid; nothing written (--skip-invalid "
                 "aggregates the others)")  # fmt: skip
            sys.exit(EXIT_FAILURE)

    refuse(gathered.rejected)
    if not gathered.valid:
        raise UsageError("no valid update to aggregate")
    try:
        result, report, screened = aggregate(ckpt, sha, gathered.valid, options)
    except NothingValid as err:
        for _, reason in err.rejected:
            error_line(reason)
        info("no valid update left; nothing written")
        sys.exit(EXIT_FAILURE)
    refuse(screened)
    rejected = gathered.rejected + screened
    report.update(
        {"global": str(path), "out": str(target), "rejected": [{"file": f, "reason": r} for f, r in rejected]}
    )
    target.parent.mkdir(parents=True, exist_ok=True)
    # the report first: the checkpoint marks the round done, so a kill in between leaves no checkpoint
    # without its report (a re-run rewrites the report)
    atomic_write_json(target.with_suffix(".json"), report)
    save_checkpoint(target, result)
    if as_json:
        echo_json(report)
    else:
        for c in report["clients"]:
            info(
                f"  {c['client']:<16} n={c['num_samples']:<7} w={c['weight']:.3f} beta={c['beta']:.3f} "
                f"|g|={c['update_norm']:.4g} proj fedavg {c['projection_fedavg']:.3f} -> {c['projection_result']:.3f}"
            )
        info(
            f"round {report['round']} ({options.strategy}, {len(report['clients'])} updates): bank rows refreshed "
            f"{len(report['bank_refreshed'])}/{len(ckpt['instructions'])} -> {target}"
        )
    if rejected:
        sys.exit(EXIT_FAILURE)
