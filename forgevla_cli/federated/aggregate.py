"""The server's aggregation over validated update files (adaptive aggregation or FedAvg) and the bank
refresh, streaming the updates tensor by tensor so memory does not grow with their number.

The deltas are memory-mapped and read block by block, all clients at once. The Gram pass accumulates
the N x N Gram matrix G_ij = g_i . g_j and, from its diagonal per tensor, finds NaN/Inf (so the files are
read once for both). Then an N x N solve (:func:`~forgevla_cli.federated.algebra.adaptive_coefficients`)
gives beta (FedAvg: beta = w), and the sum pass forms theta + sum_j beta_j g_j. After each block its
pages are dropped from the process (``madvise``), so what is resident is one block of every client plus
the new parameters, whatever N is.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import torch

from forgevla_cli.errors import UsageError
from forgevla_cli.federated import algebra
from forgevla_cli.federated.checkpoint import GlobalCheckpoint
from forgevla_cli.federated.memory import release_pages, return_freed_memory
from forgevla_cli.federated.options import STRATEGIES, AggregateOptions, server_opt_config
from forgevla_cli.federated.server_opt import ServerOptimizer
from forgevla_cli.federated.update import UpdateError, ValidUpdate, open_deltas

BLOCK_ELEMENTS = 1 << 20  # elements of all clients' deltas held at once (8 MiB of float64)
SUM_BLOCK = 1 << 16  # elements per accumulator block of the sum pass (512 KiB of float64: stays in cache)
DUPLICATE_TOL = 1e-6  # ||g_i - g_j||^2 <= tol * ||g_i||^2: the same deltas (within float32 products)


class NothingValid(UpdateError):
    """Every update failed the value checks; ``rejected`` holds (path, reason) for each."""

    def __init__(self, rejected: list[tuple[str, str]]) -> None:
        super().__init__(rejected[0][1] if len(rejected) == 1 else f"none of {len(rejected)} updates is valid")
        self.rejected = rejected


def _tensor_blocks(views: list[torch.Tensor], step: int) -> Iterator[tuple[slice, torch.Tensor]]:
    size = views[0].numel()
    for lo in range(0, size, step):
        sl = slice(lo, min(size, lo + step))
        yield sl, torch.stack([v[sl] for v in views])


def _weighted_sum_into(
    new: torch.Tensor, ref: torch.Tensor, views: list[torch.Tensor], coeffs: list[float], step: int
) -> None:
    """new = ref + sum_j coeffs_j views_j, block by block: each client's slice is read once and added into
    a float64 accumulator that stays in cache (no N x block copy), then its pages are released."""
    for lo in range(0, ref.numel(), step):
        sl = slice(lo, min(ref.numel(), lo + step))
        acc = ref[sl].double()
        for v, cj in zip(views, coeffs, strict=True):
            acc.add_(v[sl].double(), alpha=cj)
            release_pages(v[sl])
        new[sl] = acc.to(new.dtype)
        release_pages(ref[sl])
    release_pages(ref)
    for v in views:
        release_pages(v)


def gram_pass(updates: list[ValidUpdate], names: list[str]) -> tuple[np.ndarray, dict[int, str]]:
    """G_ij = g_i . g_j over the trainable tensors, and for each client whose deltas hold NaN/Inf (or
    overflow) what is wrong with its first such tensor."""
    n = len(updates)
    step = max(1, BLOCK_ELEMENTS // n)
    deltas = [open_deltas(u.path) for u in updates]
    gram = torch.zeros(n, n, dtype=torch.float64)
    nonfinite: dict[int, str] = {}
    for name in names:
        views = [d[name].reshape(-1) for d in deltas]
        tensor_gram = torch.zeros(n, n, dtype=torch.float64)
        for sl, block in _tensor_blocks(views, step):
            # float32 products (BLAS), summed in float64 across blocks: ~1e-7 relative, plenty for the
            # N x N solve, and no float64 copy of the deltas
            tensor_gram += (block @ block.T).double()
            for v in views:
                release_pages(v[sl])
        for i in torch.nonzero(~torch.isfinite(torch.diagonal(tensor_gram))).flatten().tolist():
            finite = bool(torch.isfinite(views[i]).all())  # else finite values whose squares overflow
            problem = "is too large (its squared norm overflows float32)" if finite else "holds NaN or Inf"
            nonfinite.setdefault(i, f"delta {name} {problem}")
        gram += tensor_gram
        for v in views:
            release_pages(v)
    return gram.numpy(), nonfinite


def sum_pass(
    updates: list[ValidUpdate],
    names: list[str],
    base: dict[str, torch.Tensor],
    coeffs: np.ndarray,
    optimizer: ServerOptimizer | None = None,
) -> dict[str, torch.Tensor]:
    """base[name] + sum_j coeffs_j g_j for every trainable tensor, in each parameter's dtype; with a
    server ``optimizer``, the sum is its pseudo-gradient instead (one tensor at a time)."""
    deltas = [open_deltas(u.path) for u in updates]
    c = [float(x) for x in np.asarray(coeffs, dtype=np.float64)]
    out: dict[str, torch.Tensor] = {}
    for name in names:
        ref = base[name]
        new = torch.empty(ref.numel(), dtype=ref.dtype)
        start = ref.reshape(-1) if optimizer is None else torch.zeros(ref.numel(), dtype=ref.dtype)
        _weighted_sum_into(new, start, [d[name].reshape(-1) for d in deltas], c, SUM_BLOCK)
        out[name] = new.view(ref.shape) if optimizer is None else optimizer.apply(name, ref, new.view(ref.shape))
    return out


def screen(
    updates: list[ValidUpdate], gram: np.ndarray, nonfinite: dict[int, str], max_norm: float | None
) -> tuple[list[int], list[tuple[str, str]]]:
    """Indices of the updates that pass the value checks, and (path, reason) for the others: NaN/Inf,
    norm over ``max_norm``, deltas identical to an earlier update's (a copy, whatever its client id)."""
    keep: list[int] = []
    rejected: list[tuple[str, str]] = []
    for i, u in enumerate(updates):
        if i in nonfinite:
            rejected.append((str(u.path), f"{u.path}: {nonfinite[i]}"))
            continue
        norm = float(np.sqrt(max(gram[i, i], 0.0)))
        if max_norm is not None and norm > max_norm:
            rejected.append((str(u.path), f"{u.path}: update norm {norm:.4g} exceeds --max-update-norm {max_norm:g}"))
            continue
        copy = next(
            (j for j in keep if gram[i, i] + gram[j, j] - 2 * gram[i, j] <= DUPLICATE_TOL * max(gram[i, i], 1e-300)),
            None,
        )
        if copy is not None:
            rejected.append((str(u.path), f"{u.path}: the same deltas as {updates[copy].path} (a copy)"))
            continue
        keep.append(i)
    return keep, rejected


def _coefficients(
    gram: np.ndarray, weights: np.ndarray, options: AggregateOptions
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """The clip scales, the (scaled) Gram matrix, beta and the absolute eps of the kept updates."""
    norms = np.sqrt(np.maximum(np.diag(gram), 0.0))
    scales = np.ones(len(norms))
    if options.clip_update_norm is not None:
        clip = options.clip_update_norm
        scales = np.where(norms > clip, clip / np.maximum(norms, 1e-300), 1.0)
    gram = gram * np.outer(scales, scales)
    eps = algebra.scaled_eps(gram, options.eps_ag)
    if options.strategy == "forgevla":
        beta = algebra.adaptive_coefficients(gram, weights, options.alpha_ag, eps)
    else:
        beta = weights.copy()
    return scales, gram, beta, eps


def aggregate(
    checkpoint: GlobalCheckpoint, base_sha256: str, updates: list[ValidUpdate], options: AggregateOptions
) -> tuple[GlobalCheckpoint, dict[str, Any], list[tuple[str, str]]]:
    """The next global checkpoint, the report, and the updates the value checks rejected (left out).

    Raises :class:`NothingValid` when no update is left."""
    if options.strategy not in STRATEGIES:
        raise UsageError(f"unknown strategy {options.strategy!r} (known: {', '.join(STRATEGIES)})")
    if not updates:
        raise UsageError("no valid update to aggregate")
    names = list(checkpoint.trainable)
    params = checkpoint.params
    return_freed_memory()
    full_gram, nonfinite = gram_pass(updates, names)
    keep, rejected = screen(updates, full_gram, nonfinite, options.max_update_norm)
    if not keep:
        raise NothingValid(rejected)
    ups = [updates[i] for i in keep]
    raw_gram = full_gram[np.ix_(keep, keep)]
    weights = algebra.sample_weights(
        [u.num_samples for u in ups], options.participation_prob, options.population_samples
    )
    scales, gram, beta, eps = _coefficients(raw_gram, weights, options)
    opt = ServerOptimizer(server_opt_config(options), checkpoint.server_state)
    if opt.cfg.kind == "sgd":  # a plain step: the learning rate folds into the coefficients
        new_params = {**params, **sum_pass(ups, names, params, beta * scales * opt.cfg.lr)}
    else:
        new_params = {**params, **sum_pass(ups, names, params, beta * scales, opt)}
    protos = np.stack([u.prototypes.double().numpy() for u in ups])
    counts = np.stack([u.counts.numpy() for u in ups])
    bank, refreshed = algebra.refresh_bank(checkpoint.bank.double().numpy(), protos, counts)
    result = checkpoint.next_round(
        base_sha256, params=new_params, bank=torch.from_numpy(bank).float(), server_state=opt.state()
    )
    norms = np.sqrt(np.maximum(np.diag(raw_gram), 0.0))
    report = _report(checkpoint, options, ups, weights, beta, norms, scales, gram, eps)
    report.update(opt.report())
    if opt.cfg.kind == "sgd":
        report["server_step_norm"] = opt.cfg.lr * report["result_norm"]
    report["bank_refreshed"] = refreshed
    return result, report, rejected


def _report(
    checkpoint: GlobalCheckpoint,
    options: AggregateOptions,
    ups: list[ValidUpdate],
    weights: np.ndarray,
    beta: np.ndarray,
    norms: np.ndarray,
    scales: np.ndarray,
    gram: np.ndarray,
    eps: float,
) -> dict[str, Any]:
    """Per client its weight, beta, norm, projections and distance to the FedAvg mean; the round's
    diagnostics (:func:`~forgevla_cli.federated.algebra.round_diagnostics`)."""
    proj_avg = algebra.projection_coefficients(gram, weights, eps)
    proj_res = algebra.projection_coefficients(gram, beta, eps)
    diagnostics = algebra.round_diagnostics(gram, weights, beta)
    distance = diagnostics.pop("distance_to_mean")
    return {
        "round": checkpoint.round + 1,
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
                "distance_to_mean": distance[i],
                "metrics": {k: v for k, v in u.metrics.items() if isinstance(v, int | float | str)},
            }
            for i, u in enumerate(ups)
        ],
        **diagnostics,
    }
