"""``forgevla aggregate``, the one server step that the command, the experiment and the Flower strategy
run: under the checkpoint folder's lock, gather and validate the update files, aggregate the valid ones,
write the report, then the next global checkpoint (which marks the round done)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from forgevla_cli.errors import UsageError
from forgevla_cli.federated.aggregate import NothingValid, aggregate
from forgevla_cli.federated.checkpoint import GLOBAL_RE, GlobalCheckpoint, next_checkpoint_path, publish_checkpoint
from forgevla_cli.federated.options import AggregateOptions
from forgevla_cli.federated.update import UpdateError, gather
from forgevla_cli.fsutil import FolderBusy, folder_lock
from forgevla_cli.training.options import RoundOptions

SERVER_LOCK = ".forgevla-server.lock"
"""Held by the server step in the checkpoint folder: two aggregations at once are refused."""

Rejected = list[tuple[str, str]]
"""(update file, one-line reason) for each update left out."""


class NoValidUpdate(UsageError):
    """No update passed the metadata and layout checks."""


class InvalidUpdates(UpdateError):
    """Some updates failed their checks and the step was not told to skip them: nothing was written."""

    def __init__(self, rejected: Rejected, total: int) -> None:
        super().__init__(f"{len(rejected)} of {total} update(s) invalid; nothing written")
        self.rejected = rejected
        self.total = total


@dataclass
class Published:
    """What the step wrote: the checkpoint, its sha256 and report, and the updates it left out."""

    path: Path
    sha256: str
    report: dict[str, Any]
    rejected: Rejected


Refine = Callable[[GlobalCheckpoint, dict[str, Any]], GlobalCheckpoint]
"""The aggregate the server step writes instead of ``result`` (its report may be added to in place)."""
REFINE_STATE = "server-refine.optimizer.pt"
"""Beside the global checkpoints: the optimiser state of the server's training on its seed set."""
SERVER_CLIENT = "(server)"
"""Whose state the server's seed step keeps: a name no site can have (site ids start with a letter or digit)."""


def seed_set_refine(
    seed_set: Path, epochs: int, state_file: Path | None, round_index: int, options: RoundOptions | None = None
) -> Refine:
    """The server's own training of the aggregate on the public seed set it already holds, ``epochs``
    passes per round (task loss, and the CP loss against the refreshed bank when ``alpha_cp`` > 0),
    its AdamW state carried between rounds in ``state_file`` like a site's (None: a fresh one), as
    client :data:`SERVER_CLIENT` of the aggregate's federation; what the report's ``state_notes`` say
    of it is for the user.

    Client drift at several local epochs pulls the average towards each site's few tasks; a few steps on
    a set that holds every task pull it back (pipelines/experiments/results/reach-headline: fedavg against
    fedavg-noserver, the same rounds without this step)."""
    from forgevla_cli.jobs.local_round import load_carried, save_carried
    from forgevla_cli.models.policy import policy_from_checkpoint, stored_params
    from forgevla_cli.training.options import round_options
    from forgevla_cli.training.policy import site_data, train_round

    base = replace(options or round_options({"seed": 1_000_003 * (round_index + 1)}), epochs=epochs, prox_mu=0.0)

    def refine(result: GlobalCheckpoint, report: dict[str, Any]) -> GlobalCheckpoint:
        model = policy_from_checkpoint(result)
        data = site_data(result, seed_set, model)
        carried = None
        if state_file is not None:
            carried = load_carried(state_file, round_index, SERVER_CLIENT, result.origin_sha256)
        metrics, _ = train_round(model, data, list(result.instructions), result.bank, base, None, carried)
        notes = []
        if carried is not None and state_file is not None:
            save_carried(state_file, carried, round_index)
            notes = [f"{state_file}: {n}" for n in carried.notes()]
        report["server_refine"] = {"seed_set": str(seed_set), "episodes": data.episodes, **metrics}
        if notes:
            report["server_refine"]["state_notes"] = notes
        return replace(result, params=stored_params(model))

    return refine


def check_target(target: Path, round_index: int) -> None:
    """Refuse an output named ``global-NNNN.pt`` for another round than the next one: the folder's highest
    number is what sites and the next step take as the current round, so a wrong number stalls the
    federation. Any other name is a checkpoint only whoever names it uses (a trial aggregation)."""
    found = GLOBAL_RE.fullmatch(target.name)
    if found is not None and int(found.group(1)) != round_index + 1:
        expected = next_checkpoint_path(target, round_index).name
        raise UsageError(
            f"{target}: this step writes round {round_index + 1}, so a global-NNNN.pt name must be {expected} "
            "(sites and the next step read the round from the name)"
        )


def server_step(
    global_path: Path,
    checkpoint: GlobalCheckpoint,
    base_sha256: str,
    updates: Sequence[Path],
    options: AggregateOptions,
    target: Path | None = None,
    skip_invalid: bool = False,
    on_rejected: Callable[[Rejected], None] | None = None,
    report_extra: dict[str, Any] | None = None,
    unread: Sequence[tuple[str, str]] = (),
    refine: Refine | None = None,
) -> Published:
    """Aggregate ``updates`` of the round of ``checkpoint`` into ``target`` (default: the next
        ``global-NNNN.pt`` beside it). ``on_rejected`` hears of the updates left out as each check finds them;
    ``unread`` lists what never became an update file (a malformed Flower reply), reported with them;
    ``refine(result, report)`` may change the aggregate in place before it is written (the server's own
    training on its seed set).

        Raises :class:`InvalidUpdates` (unless ``skip_invalid``), :class:`NoValidUpdate` or
        :class:`~forgevla_cli.federated.aggregate.NothingValid` when the metadata or the value checks leave
        nothing, ``UsageError`` when the folder is busy or the target exists."""
    target = target or next_checkpoint_path(global_path, checkpoint.round)
    check_target(target, checkpoint.round)
    try:
        with folder_lock(target.parent, SERVER_LOCK):
            return _step(global_path, checkpoint, base_sha256, list(updates), options, target, skip_invalid,
                         on_rejected or (lambda _: None), report_extra or {}, list(unread), refine)  # fmt: skip
    except FolderBusy as err:
        raise UsageError(str(err)) from err


def _step(
    global_path: Path,
    checkpoint: GlobalCheckpoint,
    base_sha256: str,
    updates: list[Path],
    options: AggregateOptions,
    target: Path,
    skip_invalid: bool,
    on_rejected: Callable[[Rejected], None],
    report_extra: dict[str, Any],
    unread: Rejected,
    refine: Refine | None,
) -> Published:
    if target.exists():
        raise UsageError(f"{target}: exists; the server never writes over a checkpoint")
    if not updates and not unread:
        if refine is None:
            raise NoValidUpdate("no update file given (a round without sites needs the server's --seed-set)")
        return _server_alone(global_path, checkpoint, base_sha256, target, report_extra, refine)
    gathered = gather(updates, checkpoint, base_sha256)

    def refuse(rejected: Rejected) -> None:
        on_rejected(rejected)
        if rejected and not skip_invalid:
            raise InvalidUpdates(rejected, len(updates))

    refuse(gathered.rejected)
    if not gathered.valid:
        raise NoValidUpdate("no valid update to aggregate")
    try:
        result, report, screened = aggregate(checkpoint, base_sha256, gathered.valid, options)
    except NothingValid as err:
        on_rejected(err.rejected)
        raise
    refuse(screened)
    if refine is not None:
        before = result.params
        result = refine(result, report)
        if "server_refine" in report:  # the seed step's own report (a refine of another kind may not write one)
            report["server_refine"].update(seed_step_norms(checkpoint, before, result, report.get("fedavg_norm")))
    rejected = gathered.rejected + screened + unread
    report.update(
        {
            "global": str(global_path),
            "out": str(target),
            **report_extra,
            "rejected": [{"file": f, "reason": r} for f, r in rejected],
        }
    )
    sha = publish_checkpoint(target, result, report)
    return Published(target, sha, report, rejected)


def _norm(a: dict[str, Any], b: dict[str, Any], names: Sequence[str]) -> float:
    """||a - b|| over the trainable tensors ``names`` (float64 sums: the figures compare across rounds)."""
    total = 0.0
    for name in names:
        d = a[name].double() - b[name].double()
        total += float((d * d).sum())
    return total**0.5


def seed_step_norms(
    checkpoint: GlobalCheckpoint, aggregated: dict[str, Any], result: GlobalCheckpoint, fedavg_norm: float | None
) -> dict[str, Any]:
    """The seed step's size, and the round's whole step against FedAvg's: ``norm_ratio`` in the report is
    measured before the server trains the aggregate; ``norm_ratio_after_seed_step`` is ||new - old|| /
    ||FedAvg's step|| once it has (the step-size control compares FedAvg at that server rate)."""
    names = list(checkpoint.trainable)
    seed_norm = _norm(result.params, aggregated, names)
    total = _norm(result.params, checkpoint.params, names)
    out: dict[str, Any] = {"seed_step_norm": seed_norm, "round_step_norm": total}
    out["norm_ratio_after_seed_step"] = total / fedavg_norm if fedavg_norm else None
    return out


def _server_alone(
    global_path: Path,
    checkpoint: GlobalCheckpoint,
    base_sha256: str,
    target: Path,
    report_extra: dict[str, Any],
    refine: Refine,
) -> Published:
    """A round without sites: the next checkpoint is the current one after the server's seed step alone
    (the server-alone control: what the public seed set gives without the federation). The bank and the
    server optimiser's state stay as they are (no update moved them)."""
    result = checkpoint.next_round(base_sha256)
    report: dict[str, Any] = {"round": result.round, "strategy": "server-alone", "clients": []}
    result = refine(result, report)
    report["server_refine"]["round_step_norm"] = _norm(result.params, checkpoint.params, checkpoint.trainable)
    report.update({"global": str(global_path), "out": str(target), **report_extra, "rejected": []})
    sha = publish_checkpoint(target, result, report)
    return Published(target, sha, report, [])
