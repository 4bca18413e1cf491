"""The update file a site sends after a local round, and its validation against the global checkpoint.

An update holds only model deltas over the trainable parameters, per-task mean latents and counts, and
plain metadata: never raw data. It is read with ``torch.load(weights_only=True, mmap=True)`` only.
Validation runs before any math and names the file and the problem in one line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from forgevla_cli.errors import ForgevlaError
from forgevla_cli.federated.checkpoint import GlobalCheckpoint
from forgevla_cli.fsutil import atomic_file, resolved
from forgevla_cli.torchfiles import check_finite, load_format_file
from forgevla_cli.validate import is_name

FORMAT = {"name": "forgevla-update", "version": 1}
REQUIRED = (
    "format",
    "round",
    "base_sha256",
    "client",
    "num_samples",
    "delta",
    "prototypes",
    "prototype_counts",
    "metrics",
    "config",
)


class UpdateError(ForgevlaError):
    """An update file that cannot be aggregated."""


def make_update(
    checkpoint: GlobalCheckpoint,
    base_sha256: str,
    client: str,
    num_samples: int,
    delta: dict[str, torch.Tensor],
    latents: tuple[torch.Tensor, torch.Tensor],
    metrics: dict[str, float],
    config: dict[str, Any],
) -> dict[str, Any]:
    """An update file's content for a round of ``checkpoint``: deltas, per-task mean latents and their
    counts, plain metadata; never raw data."""
    prototypes, counts = latents
    return {
        "format": dict(FORMAT),
        "round": checkpoint.round,
        "base_sha256": base_sha256,
        "client": client,
        "num_samples": num_samples,
        "delta": delta,
        "prototypes": prototypes,
        "prototype_counts": counts,
        "metrics": metrics,
        "config": config,
    }


def save_update(path: Path, update: dict[str, Any], force: bool = False) -> None:
    """Write atomically; refuses to overwrite unless ``force``."""
    if path.exists() and not force:
        raise UpdateError(f"{path}: exists; use --force to replace it")
    check_finite(update, path, "update", UpdateError)
    with atomic_file(path) as f:
        torch.save(update, f)


def load_update(path: Path) -> dict[str, Any]:
    """Load (memory-mapped) and check the format; the content is checked by :func:`validate_update`."""
    return load_format_file(path, FORMAT, "update", UpdateError, REQUIRED, mmap=True)


@dataclass
class ValidUpdate:
    """An update that passed validation. Its deltas are not held: the aggregator maps them from the file
    (:func:`open_deltas`) and streams them, so memory does not grow with the number of updates."""

    path: Path
    client: str
    num_samples: int
    prototypes: torch.Tensor
    counts: torch.Tensor
    metrics: dict[str, Any]


def open_deltas(path: Path) -> dict[str, torch.Tensor]:
    """The delta tensors of a validated update file, memory-mapped (nothing is read until used)."""
    data = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
    deltas: dict[str, torch.Tensor] = data["delta"]
    return deltas


def _finite(t: torch.Tensor) -> bool:
    return bool(torch.isfinite(t).all()) if t.is_floating_point() else True


def validate_update(
    path: Path, data: dict[str, Any], checkpoint: GlobalCheckpoint, base_sha256: str, check_values: bool = True
) -> ValidUpdate:
    """Everything :mod:`forgevla_cli.federated.aggregate` relies on, checked; :class:`UpdateError` otherwise.

    ``check_values=False`` leaves the NaN/Inf scan of the deltas to the caller (the aggregator does it
    within its streaming pass, so that the files are read once)."""

    def bad(problem: str) -> UpdateError:
        return UpdateError(f"{path}: {problem}")

    if data["base_sha256"] != base_sha256:
        theirs = data["base_sha256"]
        shown = f"{theirs[:12]}..." if isinstance(theirs, str) else repr(theirs)
        raise bad(
            f"was trained from another global checkpoint (base_sha256 {shown}, the global's is {base_sha256[:12]}...)"
        )
    if not isinstance(data["round"], int) or isinstance(data["round"], bool) or data["round"] != checkpoint.round:
        raise bad(f"is for round {data['round']!r}, the global checkpoint is round {checkpoint.round}")
    client = data["client"]
    if not is_name(client):  # it names the client in reports and log files: never a path
        raise bad(f"client id {client!r} is not a valid name (1-128 letters, digits, '_', '.', '-')")
    n = data["num_samples"]
    if not isinstance(n, int) or isinstance(n, bool) or n <= 0:
        raise bad(f"num_samples must be a positive integer, not {n!r}")
    delta = data["delta"]
    if not isinstance(delta, dict):
        raise bad("delta is not a dict of tensors")
    trainable = list(checkpoint.trainable)
    params = checkpoint.params
    missing = [k for k in trainable if k not in delta]
    extra = [k for k in delta if k not in set(trainable)]
    if missing:
        raise bad(f"delta lacks {len(missing)} trainable tensor(s), e.g. {missing[0]}")
    if extra:
        raise bad(f"delta holds {len(extra)} tensor(s) that are not trainable, e.g. {extra[0]}")
    for name in trainable:
        t, ref = delta[name], params[name]
        if not isinstance(t, torch.Tensor):
            raise bad(f"delta {name} is not a tensor")
        if tuple(t.shape) != tuple(ref.shape):
            raise bad(f"delta {name} has shape {tuple(t.shape)}, expected {tuple(ref.shape)}")
        if t.dtype != ref.dtype:
            raise bad(f"delta {name} is {t.dtype}, expected {ref.dtype}")
        if check_values and not _finite(t):
            raise bad(f"delta {name} holds NaN or Inf")
    bank = checkpoint.bank
    protos, counts = data["prototypes"], data["prototype_counts"]
    if (
        not isinstance(protos, torch.Tensor)
        or tuple(protos.shape) != tuple(bank.shape)
        or not protos.is_floating_point()
    ):
        shape = tuple(protos.shape) if isinstance(protos, torch.Tensor) else type(protos).__name__
        raise bad(f"prototypes must be a float {tuple(bank.shape)} tensor, not {shape}")
    if not _finite(protos):
        raise bad("prototypes hold NaN or Inf")
    if (
        not isinstance(counts, torch.Tensor)
        or tuple(counts.shape) != (bank.shape[0],)
        or counts.is_floating_point()
        or bool((counts < 0).any())
    ):
        raise bad(f"prototype_counts must be {bank.shape[0]} non-negative integers")
    metrics = data["metrics"]
    if not isinstance(metrics, dict):
        raise bad("metrics is not a dict")
    for key, value in metrics.items():
        if isinstance(value, float) and not math.isfinite(value):
            raise bad(f"metric {key} is NaN or Inf")
    return ValidUpdate(path, client, n, protos.clone(), counts.clone(), metrics)


@dataclass
class Gathered:
    """Updates whose metadata and layout passed, and (path, one-line reason) for the others."""

    valid: list[ValidUpdate] = field(default_factory=list)
    rejected: list[tuple[str, str]] = field(default_factory=list)  # (path, one-line reason)


def gather(paths: list[Path], checkpoint: GlobalCheckpoint, base_sha256: str) -> Gathered:
    """Load and check every update's metadata and tensor layout (no tensor data is read); the same path
    twice and the same client twice are rejected. Values (NaN/Inf, copies) are checked by the Gram pass."""
    out = Gathered()
    seen_paths: dict[Path, Path] = {}
    seen_client: dict[str, Path] = {}
    for path in paths:
        try:
            real = resolved(path, UpdateError)
            if real in seen_paths:
                raise UpdateError(f"{path}: given twice")
            seen_paths[real] = path
            update = validate_update(path, load_update(path), checkpoint, base_sha256, check_values=False)
            if update.client in seen_client:
                raise UpdateError(f"{path}: client {update.client!r} already sent {seen_client[update.client]}")
            seen_client[update.client] = path
            out.valid.append(update)
        except ForgevlaError as err:
            out.rejected.append((str(path), str(err)))
    return out
