"""The server step: validate update files, aggregate them (adaptive aggregation or FedAvg) and refresh
the task bank, streaming the updates tensor by tensor so memory does not grow with their number.

Two passes over the memory-mapped deltas: the first accumulates the N x N Gram matrix block by block
(all clients at once), the second forms sum_j beta_j g_j. Between them, an N x N solve
(:func:`~forgevla_cli.federated.math.adaptive_coefficients`).
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from forgevla_cli.errors import ForgevlaError, UsageError
from forgevla_cli.federated import math as fm
from forgevla_cli.federated.update import UpdateError, ValidUpdate, delta_tensor, load_update, validate_update

BLOCK_ELEMENTS = 1 << 22  # elements of all clients' deltas held at once (32 MiB of float64)
STRATEGIES = ("forgevla", "fedavg")


@dataclass
class AggregateOptions:
    strategy: str = "forgevla"
    alpha_ag: float = 0.1
    eps_ag: float = 1e-8  # relative to the mean squared update norm (see math.scaled_eps)
    participation_prob: float | None = None
    population_samples: int | None = None
    max_update_norm: float | None = None
    clip_update_norm: float | None = None
    skip_invalid: bool = False


@dataclass
class Gathered:
    valid: list[ValidUpdate] = field(default_factory=list)
    rejected: list[tuple[str, str]] = field(default_factory=list)  # (path, one-line reason)


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def gather(paths: list[Path], checkpoint: dict[str, Any], base_sha256: str) -> Gathered:
    """Load and validate every update; duplicates (same path, same bytes, same client) are rejected."""
    out = Gathered()
    seen_paths: dict[Path, Path] = {}
    seen_hash: dict[str, Path] = {}
    seen_client: dict[str, Path] = {}
    for path in paths:
        try:
            real = path.resolve()
            if real in seen_paths:
                raise UpdateError(f"{path}: given twice")
            seen_paths[real] = path
            if not path.is_file():
                raise UpdateError(f"{path}: no such update file")
            digest = file_sha256(path)
            if digest in seen_hash:
                raise UpdateError(f"{path}: the same file as {seen_hash[digest]}")
            seen_hash[digest] = path
            update = validate_update(path, load_update(path), checkpoint, base_sha256)
            if update.client in seen_client:
                raise UpdateError(f"{path}: client {update.client!r} already sent {seen_client[update.client]}")
            seen_client[update.client] = path
            out.valid.append(update)
        except ForgevlaError as err:
            out.rejected.append((str(path), str(err)))
    return out


def _blocks(
    updates: list[ValidUpdate], names: list[str], scales: np.ndarray
) -> Iterator[tuple[str, slice, torch.Tensor]]:
    """(name, element slice, N x block float64 matrix of the scaled deltas) over every trainable tensor.

    Each tensor is mapped from every file, consumed block by block and released before the next, so
    what is resident is one tensor per client plus one block."""
    n = len(updates)
    step = max(1, BLOCK_ELEMENTS // n)
    s = torch.from_numpy(scales)[:, None]
    for name in names:
        flat = [delta_tensor(u.path, name).reshape(-1) for u in updates]
        size = flat[0].numel()
        for lo in range(0, size, step):
            sl = slice(lo, min(size, lo + step))
            yield name, sl, torch.stack([f[sl].double() for f in flat]) * s
        del flat


def gram_matrix(updates: list[ValidUpdate], names: list[str], scales: np.ndarray | None = None) -> np.ndarray:
    """G_ij = g_i . g_j over the trainable tensors (``scales`` multiply each client's update)."""
    n = len(updates)
    sc = np.ones(n) if scales is None else scales
    gram = torch.zeros(n, n, dtype=torch.float64)
    for _, _, block in _blocks(updates, names, sc):
        gram += block @ block.T
    return gram.numpy()


def weighted_sum(
    updates: list[ValidUpdate], names: list[str], coeffs: np.ndarray, params: dict[str, torch.Tensor]
) -> dict[str, torch.Tensor]:
    """sum_j coeffs_j g_j, tensor by tensor, in each parameter's dtype."""
    c = torch.from_numpy(np.asarray(coeffs, dtype=np.float64))
    out: dict[str, torch.Tensor] = {}
    for name in names:
        acc = torch.zeros(params[name].numel(), dtype=torch.float64)
        for _, sl, block in _blocks(updates, [name], np.ones(len(updates))):
            acc[sl] = c @ block
        out[name] = acc.view(params[name].shape).to(params[name].dtype)
    return out


def next_checkpoint_path(current: Path, round_index: int) -> Path:
    """``global-NNNN.pt`` for the next round, beside the current checkpoint."""
    return current.with_name(f"global-{round_index + 1:04d}.pt")


GLOBAL_RE = re.compile(r"global-(\d{4,})\.pt$")


def resolve_global(path: Path) -> Path:
    """A checkpoint file, or a folder: its highest-numbered ``global-NNNN.pt``."""
    if path.is_dir():
        found = sorted((int(m.group(1)), p) for p in path.iterdir() if (m := GLOBAL_RE.fullmatch(p.name)))
        if not found:
            raise UsageError(f"{path}: holds no global-NNNN.pt checkpoint")
        return found[-1][1]
    if not path.is_file():
        raise UsageError(f"{path}: no such global checkpoint")
    return path


def aggregate(
    checkpoint: dict[str, Any], base_sha256: str, updates: list[ValidUpdate], options: AggregateOptions
) -> tuple[dict[str, Any], dict[str, Any]]:
    """The next global checkpoint and the report, from validated updates (at least one)."""
    if options.strategy not in STRATEGIES:
        raise UsageError(f"unknown strategy {options.strategy!r} (known: {', '.join(STRATEGIES)})")
    if not updates:
        raise UsageError("no valid update to aggregate")
    names = list(checkpoint["trainable"])
    params = checkpoint["params"]
    n = len(updates)
    raw_gram = gram_matrix(updates, names)
    norms = np.sqrt(np.maximum(np.diag(raw_gram), 0.0))
    scales = np.ones(n)
    if options.clip_update_norm is not None:
        scales = np.where(norms > options.clip_update_norm, options.clip_update_norm / np.maximum(norms, 1e-300), 1.0)
    gram = raw_gram * np.outer(scales, scales)
    weights = fm.sample_weights(
        [u.num_samples for u in updates], options.participation_prob, options.population_samples
    )
    eps = fm.scaled_eps(gram, options.eps_ag)
    if options.strategy == "forgevla":
        beta = fm.adaptive_coefficients(gram, weights, options.alpha_ag, eps)
    else:
        beta = weights.copy()
    step = weighted_sum(updates, names, beta * scales, params)
    new_params = {k: v.clone() for k, v in params.items()}
    for name in names:
        new_params[name] = (params[name].double() + step[name].double()).to(params[name].dtype)
    protos = np.stack([u.prototypes.double().numpy() for u in updates])
    counts = np.stack([u.counts.numpy() for u in updates])
    bank, refreshed = fm.refresh_bank(checkpoint["bank"].double().numpy(), protos, counts)
    result = dict(checkpoint)
    result.update(
        {
            "round": int(checkpoint["round"]) + 1,
            "params": new_params,
            "bank": torch.from_numpy(bank).float(),
            "parent_sha256": base_sha256,
        }
    )
    proj_avg = fm.projection_coefficients(gram, weights, eps)
    proj_res = fm.projection_coefficients(gram, beta, eps)
    report = {
        "round": int(checkpoint["round"]) + 1,
        "strategy": options.strategy,
        "alpha_ag": options.alpha_ag,
        "eps_ag": options.eps_ag,
        "eps_ag_absolute": eps,
        "participation_prob": options.participation_prob,
        "clients": [
            {
                "client": u.client,
                "file": str(u.path),
                "num_samples": u.num_samples,
                "weight": float(weights[i]),
                "beta": float(beta[i]),
                "update_norm": float(norms[i]),
                "clip_scale": float(scales[i]),
                "projection_fedavg": float(proj_avg[i]),
                "projection_result": float(proj_res[i]),
                "metrics": {k: v for k, v in u.metrics.items() if isinstance(v, int | float | str)},
            }
            for i, u in enumerate(updates)
        ],
        "result_norm": float(np.sqrt(max(float(beta @ gram @ beta), 0.0))),
        "fedavg_norm": float(np.sqrt(max(float(weights @ gram @ weights), 0.0))),
        "bank_refreshed": refreshed,
    }
    return result, report


def outsized(updates: list[ValidUpdate], names: list[str], limit: float) -> list[tuple[ValidUpdate, float]]:
    """Updates whose norm exceeds ``limit`` (one pass per update over its own tensors)."""
    out = []
    for u in updates:
        norm = float(np.sqrt(gram_matrix([u], names)[0, 0]))
        if norm > limit:
            out.append((u, norm))
    return out
