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
from forgevla_cli.models.policy import VLAPolicy, policy_from_checkpoint
from forgevla_cli.training.options import RoundOptions
from forgevla_cli.training.policy import PolicyData, mean_latents, train_round


def local_round(
    checkpoint: dict[str, Any],
    base_sha256: str,
    data: PolicyData,
    options: RoundOptions,
    client: str,
    progress: Callable[[int, int, float], None] | None = None,
    model: VLAPolicy | None = None,
) -> tuple[dict[str, Any], dict[str, float]]:
    """Train from the global weights on the site's samples; the update file's content and the timing."""
    model = model or policy_from_checkpoint(checkpoint)
    instructions = list(checkpoint["instructions"])
    names = list(checkpoint["trainable"])
    start = {n: p.detach().clone() for n, p in model.named_parameters() if n in set(names)}
    metrics, timing = train_round(model, data, instructions, checkpoint["bank"], options, progress)
    latents = mean_latents(model, data, instructions)
    own = dict(model.named_parameters())
    delta = {n: (own[n].detach() - start[n]).contiguous() for n in names}
    metrics.update({"episodes": float(data.episodes), "samples": float(len(data))})
    config = {k: v for k, v in asdict(options).items() if v is not None}
    update = make_update(checkpoint, base_sha256, client, len(data), delta, latents, metrics, config)
    return update, timing


def update_path(template: Path, round_index: int, client: str) -> Path:
    """``--out`` with ``{round}`` (4 digits) and ``{client}`` filled in."""
    try:
        return Path(str(template).format(round=f"{round_index:04d}", client=client))
    except (KeyError, IndexError, ValueError) as err:
        raise UsageError(f"--out {template}: only {{round}} and {{client}} can be filled in ({err})") from err
