"""``forgevla local-round``: a site trains from the global weights on its triplets and writes only the
deltas, its per-task mean latents and their counts. The command, the experiment and the Flower client
all run :func:`local_round`."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

from forgevla_cli.errors import UsageError
from forgevla_cli.federated.checkpoint import GlobalCheckpoint
from forgevla_cli.federated.update import make_update
from forgevla_cli.fsutil import atomic_file
from forgevla_cli.models.policy import VLAPolicy, policy_from_checkpoint
from forgevla_cli.torchfiles import check_finite, load_format_file
from forgevla_cli.training.options import RoundOptions, for_round
from forgevla_cli.training.policy import (
    CarriedOptimizer,
    PolicyData,
    mean_latents,
    optimizer_state_problem,
    train_round,
)
from forgevla_cli.validate import check_name, fill_template


def local_round(
    checkpoint: GlobalCheckpoint,
    base_sha256: str,
    data: PolicyData,
    options: RoundOptions,
    client: str,
    progress: Callable[[int, int, float], None] | None = None,
    model: VLAPolicy | None = None,
    carried: CarriedOptimizer | None = None,
) -> tuple[dict[str, Any], dict[str, float]]:
    """Train from the global weights on the site's samples; the update file's content and the timing.
    ``carried`` is the site's optimiser state from its previous round (its ``state`` replaced by the new
    one; the state it held is left as it was, in ``start``)."""
    model = model or policy_from_checkpoint(checkpoint)
    instructions = list(checkpoint.instructions)
    names = list(checkpoint.trainable)
    start = {n: p.detach().clone() for n, p in model.named_parameters() if n in set(names)}
    round_options = for_round(options, checkpoint.round)
    metrics, timing = train_round(model, data, instructions, checkpoint.bank, round_options, progress, carried)
    latents = mean_latents(model, data, instructions)
    own = dict(model.named_parameters())
    delta = {n: (own[n].detach() - start[n]).contiguous() for n in names}
    metrics.update({"episodes": float(data.episodes), "samples": float(len(data))})
    config = {k: v for k, v in asdict(options).items() if v is not None}
    update = make_update(checkpoint, base_sha256, client, len(data), delta, latents, metrics, config)
    return update, timing


def update_path(template: Path, round_index: int, client: str) -> Path:
    """``--out`` with ``{round}`` (4 digits) and ``{client}`` (a checked name, so never ``..`` or a
    separator) filled in by plain substitution."""
    values = {"round": f"{round_index:04d}", "client": check_name(client, "client id")}
    return Path(fill_template(str(template), values, "--out"))


SITE_OPTIMIZER = {"name": "forgevla-site-optimizer", "version": 2}
"""Version 2 records whose state it is (client, federation) and the true state before the round."""
_STATE = "site optimiser state"


def load_carried(path: Path, round_index: int, client: str, origin: str) -> CarriedOptimizer:
    """The optimiser state of ``client`` for global round ``round_index`` of the federation whose round-0
    checkpoint has sha256 ``origin`` (:meth:`~forgevla_cli.federated.checkpoint.GlobalCheckpoint.federation_origin`;
    "" when the checkpoint does not say) from its file (``--optimizer-state``).

    The file holds the state before and after the last round it trained, so that a round run again (its
    update was lost, or a kill came between the two writes) starts from the same state as the first
    time; a file of an older round, or none, starts afresh. A file of another client or federation, or a
    damaged one, is one clear error (delete it to start afresh); only its moments and step counts are
    used, never its hyper-parameters."""
    fresh = CarriedOptimizer(client=client, origin=origin, source=str(path))
    if not path.exists():
        return fresh
    try:
        data = load_format_file(path, SITE_OPTIMIZER, _STATE, UsageError,
                                ("round", "client", "origin_sha256", "before", "after"))  # fmt: skip
    except UsageError:
        if not _is_version_1(path):
            raise
        fresh.reset = "written by an older forgevla, without its client and federation; started afresh"
        return fresh
    saved, owner, saved_origin = data["round"], data["client"], data["origin_sha256"]
    if not isinstance(saved, int) or isinstance(saved, bool) or saved < 0:
        raise UsageError(f"{path}: {_STATE} round must be a non-negative integer, not {saved!r}")
    if not isinstance(owner, str) or not isinstance(saved_origin, str):
        raise UsageError(f"{path}: {_STATE} client and origin_sha256 must be strings")
    if owner != client:
        raise UsageError(f"{path}: {_STATE} of client {owner!r}, not {client!r} (each site keeps its own)")
    if saved_origin and origin and saved_origin != origin:
        raise UsageError(
            f"{path}: {_STATE} of another federation (round-0 checkpoint {saved_origin[:12]}..., this "
            f"federation's {origin[:12]}...)"
        )
    for key in ("before", "after"):
        problem = None if data[key] is None else optimizer_state_problem(data[key])
        if problem is not None:
            raise UsageError(f"{path}: {_STATE} {key} {problem}")
    if saved == round_index:
        carried = CarriedOptimizer(data["before"], start=data["before"])
    elif saved == round_index - 1:
        carried = CarriedOptimizer(data["after"], start=data["after"])
    else:
        carried = CarriedOptimizer(reset=f"the state is of round {saved}, not {round_index - 1}; started afresh")
    carried.client, carried.origin, carried.source = client, origin, str(path)
    if not (saved_origin and origin):
        carried.unchecked = (
            "its federation is not checked (a checkpoint or state of an older forgevla names no round 0)"
        )
    return carried


def _is_version_1(path: Path) -> bool:
    """Whether ``path`` is a state file of format version 1 (no client or federation recorded, and its
    ``before`` written with the ``after`` values)."""
    try:
        load_format_file(path, {**SITE_OPTIMIZER, "version": 1}, _STATE, UsageError, ())
    except UsageError:
        return False
    return True


def save_carried(path: Path, carried: CarriedOptimizer, round_index: int) -> None:
    """Keep the optimiser state on the site (atomically; never part of an update): the state the round
    started from and the one it ended with, with its client and federation. Written before the update
    file, so a kill in between runs the round again from the same state."""
    import torch

    state = {"format": dict(SITE_OPTIMIZER), "round": round_index, "client": carried.client,
             "origin_sha256": carried.origin, "before": carried.start, "after": carried.state}  # fmt: skip
    check_finite(state, path, _STATE, UsageError)
    with atomic_file(path) as f:
        torch.save(state, f)
