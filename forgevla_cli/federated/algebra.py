"""The server's math, as pure functions: adaptive aggregation (paper eq. 6) and the task-bank refresh.

Adaptive aggregation minimises, over the aggregate x in R^D,

    sum_i w_i (h_i . x - 1)^2 + alpha ||x - g_bar||^2,   h_i = g_i / (||g_i||^2 + eps),  g_bar = sum_i w_i g_i,

so that x projects onto every client's update g_i with coefficient ~1 (no client's progress is cancelled
by the others) while staying near the FedAvg mean. The gradient vanishes at x = g_bar + sum_i c_i h_i with
(W K + alpha I) c = W (1 - H g_bar), K = H H^T. Everything is a function of the N x N Gram matrix
G_ij = g_i . g_j, and the result is a reweighted FedAvg: x = sum_j beta_j g_j. The aggregator therefore
never forms a D x D system, nor holds N updates in memory: one streaming pass computes G, this solve
gives beta, a second pass forms the weighted sum.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]


def scaled_eps(gram: Array, eps: float) -> float:
    """``eps`` relative to the updates' scale (their mean squared norm), so the solve does not depend on
    the units of the parameters; ``eps`` itself when every update is zero."""
    scale = float(np.mean(np.diag(gram))) if gram.size else 0.0
    return eps * scale if scale > 0 else eps


def adaptive_coefficients(gram: Array, weights: Array, alpha: float, eps: float) -> Array:
    """beta (N) with x = sum_j beta_j g_j the minimiser of eq. 6, from the Gram matrix of the updates.

    ``eps`` is the absolute regulariser of ||g_i||^2 (see :func:`scaled_eps`). For alpha > 0 the system
    is always solvable: W K is similar to the PSD matrix W^1/2 K W^1/2, so W K + alpha I is positive
    definite (zero or parallel updates included).
    """
    gram = np.asarray(gram, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    if alpha <= 0:
        raise ValueError("alpha must be > 0")
    d = np.diag(gram) + eps
    k = gram / np.outer(d, d)
    hg = (gram @ w) / d  # (H g_bar)_i = sum_j w_j G_ij / (G_ii + eps)
    system = w[:, None] * k + alpha * np.eye(len(w))
    c = np.linalg.solve(system, w * (1.0 - hg))
    return np.asarray(w + c / d, dtype=np.float64)


def direct_solution(updates: Array, weights: Array, alpha: float, eps: float) -> Array:
    """The minimiser of eq. 6 by its D x D normal equations (for tests at small D)."""
    g = np.asarray(updates, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    h = g / ((g * g).sum(1) + eps)[:, None]
    g_bar = w @ g
    lhs = h.T @ (w[:, None] * h) + alpha * np.eye(g.shape[1])
    rhs = h.T @ w + alpha * g_bar
    return np.asarray(np.linalg.solve(lhs, rhs), dtype=np.float64)


def objective(x: Array, updates: Array, weights: Array, alpha: float, eps: float) -> float:
    """Eq. 6's objective at x."""
    g = np.asarray(updates, dtype=np.float64)
    h = g / ((g * g).sum(1) + eps)[:, None]
    g_bar = weights @ g
    return float(weights @ (h @ x - 1.0) ** 2 + alpha * np.sum((x - g_bar) ** 2))


def sample_weights(
    num_samples: npt.ArrayLike, participation_prob: float | None = None, population_samples: float | None = None
) -> Array:
    """w_i: each client's share of the samples.

    Under sampled participation (each client takes part with probability p), with the samples of all
    clients known (``population_samples``), the paper's weights w_i xi_i / p with w_i = n_i / total: a
    Horvitz-Thompson estimator, so the expected aggregate over the sampling is exactly the full FedAvg
    mean. Without that total it is estimated from the round itself as sum(n_i) / p, which makes the
    weights n_i / sum(n_i) of the participants (they sum to 1): a ratio estimator, biased when the
    clients' sizes differ (``tests/federated/test_math.py`` computes the bias exactly), though with a
    smaller variance. Give ``population_samples`` for the unbiased one."""
    n = np.asarray(num_samples, dtype=np.float64)
    if n.ndim != 1 or n.size == 0 or np.any(n <= 0):
        raise ValueError("num_samples must be positive")
    if participation_prob is None:
        return np.asarray(n / n.sum(), dtype=np.float64)
    if not 0 < participation_prob <= 1:
        raise ValueError("participation probability must be in (0, 1]")
    total = n.sum() / participation_prob if population_samples is None else float(population_samples)
    if total < n.sum():
        raise ValueError("the population's samples cannot be fewer than those of the participants")
    return np.asarray(n / total / participation_prob, dtype=np.float64)


def projection_coefficients(gram: Array, beta: Array, eps: float) -> Array:
    """(x . g_i) / ||g_i||^2 for x = sum_j beta_j g_j (the paper's Figure 4 quantity), per client."""
    return np.asarray((gram @ beta) / (np.diag(gram) + eps), dtype=np.float64)


def round_diagnostics(gram: Array, weights: Array, beta: Array) -> dict[str, Any]:
    """What a round did, from the Gram matrix alone: the norms of the FedAvg mean sum_i w_i g_i and of the
    result sum_i beta_i g_i and their ratio (how much larger a step the aggregation took than FedAvg), the
    mean pairwise cosine of the updates (how much the clients agree) and each update's distance to the
    FedAvg mean ||g_i - sum_j w_j g_j|| = sqrt(G_ii - 2 (G w)_i + w G w)."""
    g = np.asarray(gram, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    b = np.asarray(beta, dtype=np.float64)
    wgw = max(float(w @ g @ w), 0.0)
    fedavg, result = np.sqrt(wgw), np.sqrt(max(float(b @ g @ b), 0.0))
    norms = np.sqrt(np.maximum(np.diag(g), 0.0))
    pairs = [
        g[i, j] / (norms[i] * norms[j])
        for i in range(len(norms))
        for j in range(i + 1, len(norms))
        if norms[i] > 0 and norms[j] > 0
    ]
    return {
        "fedavg_norm": float(fedavg),
        "result_norm": float(result),
        "norm_ratio": float(result / fedavg) if fedavg > 0 else None,
        "mean_pairwise_cosine": float(np.mean(pairs)) if pairs else None,
        "distance_to_mean": [float(x) for x in np.sqrt(np.maximum(np.diag(g) - 2 * (g @ w) + wgw, 0.0))],
    }


def refresh_bank(bank: Array, prototypes: Array, counts: Array) -> tuple[Array, list[int]]:
    """Algorithm 1, line 8: u_m = normalise(sum_i rho_im r_im), rho_im proportional to client i's count of
    task m. ``prototypes`` N x M x d, ``counts`` N x M. Rows no client uploaded (or whose mean is zero) keep
    their entry. Returns the new bank and the refreshed rows."""
    bank = np.asarray(bank, dtype=np.float64)
    protos = np.asarray(prototypes, dtype=np.float64)
    cnt = np.asarray(counts, dtype=np.float64)
    total = cnt.sum(0)  # M
    out = bank.copy()
    refreshed = []
    for m in np.flatnonzero(total > 0):
        rho = cnt[:, m] / total[m]
        mixed = rho @ protos[:, m, :]
        norm = float(np.linalg.norm(mixed))
        if norm > 0:
            out[m] = mixed / norm
            refreshed.append(int(m))
    return out, refreshed
