"""``forgevla local-round``: a site trains from the global weights on its triplets and writes only the
deltas, its per-task mean latents and their counts. The command, the experiment and the Flower client
all run :func:`local_round`."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

from forgevla_cli.errors import UsageError
from forgevla_cli.federated.update import make_update
from forgevla_cli.fsutil import atomic_file
from forgevla_cli.models.policy import VLAPolicy, policy_from_checkpoint
from forgevla_cli.torchfiles import check_finite, load_format_file
from forgevla_cli.training.options import RoundOptions, for_round
from forgevla_cli.training.policy import CarriedOptimizer, PolicyData, mean_latents, train_round
from forgevla_cli.validate import check_name, fill_template


def local_round(
    checkpoint: dict[str, Any],
    base_sha256: str,
    data: PolicyData,
    options: RoundOptions,
    client: str,
    progress: Callable[[int, int, float], None] | None = None,
    model: VLAPolicy | None = None,
    carried: CarriedOptimizer | None = None,
) -> tuple[dict[str, Any], dict[str, float]]:
    """Train from the global weights on the site's samples; the update file's content and the timing.
    ``carried`` is the site's optimiser state from its previous round (updated in place)."""
    model = model or policy_from_checkpoint(checkpoint)
    instructions = list(checkpoint["instructions"])
    names = list(checkpoint["trainable"])
    start = {n: p.detach().clone() for n, p in model.named_parameters() if n in set(names)}
    round_options = for_round(options, int(checkpoint["round"]))
    metrics, timing = train_round(model, data, instructions, checkpoint["bank"], round_options, progress, carried)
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


SITE_OPTIMIZER = {"name": "forgevla-site-optimizer", "version": 1}


def load_carried(path: Path, round_index: int) -> CarriedOptimizer:
    """The site's optimiser state for global round ``round_index`` (``--optimizer-state``).

    The file holds the state before and after the last round it trained, so that a round run again (its
    update was lost, or a kill came between the two writes) starts from the same state as the first
    time; a file of an older round, or none, starts afresh. A damaged file is one clear error (delete it
    to start afresh)."""
    if not path.exists():
        return CarriedOptimizer()
    data = load_format_file(path, SITE_OPTIMIZER, "site optimiser state", UsageError, ("round", "before", "after"))
    saved = data["round"]
    if not isinstance(saved, int) or any(
        not (s is None or isinstance(s, dict)) for s in (data["before"], data["after"])
    ):
        raise UsageError(f"{path}: site optimiser state is malformed")
    if saved == round_index:
        return CarriedOptimizer(data["before"], start=data["before"])
    if saved == round_index - 1:
        return CarriedOptimizer(data["after"], start=data["after"])
    return CarriedOptimizer(reset=f"the state is of round {saved}, not {round_index - 1}; started afresh")


def save_carried(path: Path, carried: CarriedOptimizer, round_index: int) -> None:
    """Keep the optimiser state on the site (atomically; never part of an update). Written before the
    update file, so a kill in between runs the round again from the same state."""
    import torch

    state = {"format": dict(SITE_OPTIMIZER), "round": round_index, "before": carried.start, "after": carried.state}
    check_finite(state, path, "site optimiser state", UsageError)
    with atomic_file(path) as f:
        torch.save(state, f)
