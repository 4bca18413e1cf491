"""Adaptive aggregation and the bank refresh against closed forms."""

from __future__ import annotations

import numpy as np
import pytest

from forgevla_cli.federated.algebra import (
    adaptive_coefficients,
    direct_solution,
    objective,
    projection_coefficients,
    refresh_bank,
    round_diagnostics,
    sample_weights,
    scaled_eps,
)


def _solve(g: np.ndarray, w: np.ndarray, alpha: float, eps: float = 1e-8) -> tuple[np.ndarray, float]:
    gram = g @ g.T
    e = scaled_eps(gram, eps)
    return adaptive_coefficients(gram, w, alpha, e) @ g, e


@pytest.mark.parametrize("case", ["random", "anti-parallel", "with-zero", "duplicate"])
def test_gram_solve_equals_the_direct_solve(case: str) -> None:
    rng = np.random.default_rng(3)
    g = rng.normal(size=(4, 9))
    if case == "anti-parallel":
        g[1] = -0.98 * g[0] + 1e-3 * rng.normal(size=9)
    elif case == "with-zero":
        g[2] = 0.0
    elif case == "duplicate":
        g[3] = g[0]
    w = sample_weights([10, 30, 20, 40])
    for alpha in (0.01, 0.1, 10.0):
        x, e = _solve(g, w, alpha)
        direct = direct_solution(g, w, alpha, e)
        assert np.allclose(x, direct, rtol=1e-6, atol=1e-9)
        # and it is the minimum: the objective only grows away from it
        f = objective(x, g, w, alpha, e)
        for _ in range(5):
            assert objective(x + 1e-3 * rng.normal(size=9), g, w, alpha, e) > f


def test_large_alpha_gives_fedavg() -> None:
    rng = np.random.default_rng(0)
    g = rng.normal(size=(3, 6))
    w = sample_weights([1, 2, 3])
    x, _ = _solve(g, w, 1e9)
    assert np.allclose(x, w @ g, atol=1e-7)
    assert np.allclose(adaptive_coefficients(g @ g.T, w, 1e9, 1e-12), w, atol=1e-8)


def test_one_client_matches_the_scalar_minimiser() -> None:
    # one client, w = 1: the minimiser lies on x = s g; with eps = 0 it is s = 1 (FedAvg and the target agree)
    g = np.array([[3.0, -4.0]])
    x, _ = _solve(g, np.array([1.0]), 0.1, 0.0)
    assert np.allclose(x, g[0])
    # with eps > 0, h . g = q = |g|^2 / (|g|^2 + eps) and (s q - 1)^2 + alpha |g|^2 (s - 1)^2 is least at
    # s = (q + alpha |g|^2) / (q^2 + alpha |g|^2)
    eps = 5.0
    n2 = 25.0
    q = n2 / (n2 + eps)
    alpha = 0.1
    s = (q + alpha * n2) / (q * q + alpha * n2)
    gram = g @ g.T
    assert np.allclose(adaptive_coefficients(gram, np.array([1.0]), alpha, eps) @ g, s * g[0])


def test_conflicting_clients_keep_their_projection() -> None:
    # two nearly opposite updates: FedAvg nearly cancels them, the adaptive result keeps more of each
    g = np.array([[1.0, 0.2], [-1.0, 0.25]])
    w = sample_weights([1, 1])
    gram = g @ g.T
    e = scaled_eps(gram, 1e-8)
    fedavg = projection_coefficients(gram, w, e)
    ours = projection_coefficients(gram, adaptive_coefficients(gram, w, 0.1, e), e)
    assert np.all(np.abs(ours - 1) < np.abs(fedavg - 1))


def test_sampled_participation_weights_are_unbiased() -> None:
    assert np.allclose(sample_weights([1, 3]), [0.25, 0.75])
    # with the population known (8 samples), w_i xi_i / p: n_i / 8 / 0.5
    assert np.allclose(sample_weights([1, 3], 0.5, population_samples=8), [0.25, 0.75])
    assert np.allclose(sample_weights([1, 3], 0.5), [0.25, 0.75])  # total estimated as 4 / 0.5
    # unbiased: over every participation pattern of 4 clients at p = 0.5, the expected weights are n_i / total
    n = np.array([1.0, 2.0, 3.0, 4.0])
    expected = np.zeros(4)
    for pattern in range(1, 16):
        taking_part = [i for i in range(4) if pattern >> i & 1]
        prob = 0.5**4
        expected[taking_part] += prob * sample_weights(n[taking_part], 0.5, population_samples=10)
    assert np.allclose(expected, n / 10)
    with pytest.raises(ValueError):
        sample_weights([1, 0])
    with pytest.raises(ValueError):
        sample_weights([5, 5], 0.5, population_samples=4)


def test_bank_refresh_keeps_untouched_rows_and_renormalises() -> None:
    rng = np.random.default_rng(1)
    bank = rng.normal(size=(4, 5))
    bank /= np.linalg.norm(bank, axis=1, keepdims=True)
    protos = rng.normal(size=(2, 4, 5))
    counts = np.array([[3, 0, 1, 0], [1, 0, 0, 0]])
    new, refreshed = refresh_bank(bank, protos, counts)
    assert refreshed == [0, 2]
    assert np.array_equal(new[1], bank[1]) and np.array_equal(new[3], bank[3])
    want0 = 0.75 * protos[0, 0] + 0.25 * protos[1, 0]
    assert np.allclose(new[0], want0 / np.linalg.norm(want0))
    assert np.allclose(new[2], protos[0, 2] / np.linalg.norm(protos[0, 2]))
    assert np.allclose(np.linalg.norm(new, axis=1), 1.0)


def test_round_diagnostics_match_the_vectors() -> None:
    rng = np.random.default_rng(5)
    g = rng.normal(size=(4, 7))
    g[3] = -g[0]  # one client pulls against another
    w = sample_weights([10, 20, 30, 40])
    beta = adaptive_coefficients(g @ g.T, w, 0.1, scaled_eps(g @ g.T, 1e-8))
    d = round_diagnostics(g @ g.T, w, beta)
    mean, result = w @ g, beta @ g
    assert np.isclose(d["fedavg_norm"], np.linalg.norm(mean))
    assert np.isclose(d["result_norm"], np.linalg.norm(result))
    assert np.isclose(d["norm_ratio"], np.linalg.norm(result) / np.linalg.norm(mean))
    unit = g / np.linalg.norm(g, axis=1, keepdims=True)
    cos = unit @ unit.T
    assert np.isclose(d["mean_pairwise_cosine"], cos[np.triu_indices(4, 1)].mean())
    assert np.allclose(d["distance_to_mean"], np.linalg.norm(g - mean, axis=1))
    # one client: no pair to compare; identical updates: cosine 1, distance 0
    one = round_diagnostics(g[:1] @ g[:1].T, np.array([1.0]), np.array([1.0]))
    assert one["mean_pairwise_cosine"] is None and np.isclose(one["norm_ratio"], 1.0)
    same = np.stack([g[0], g[0]])
    twin = round_diagnostics(same @ same.T, np.array([0.5, 0.5]), np.array([0.5, 0.5]))
    assert np.isclose(twin["mean_pairwise_cosine"], 1.0) and np.allclose(twin["distance_to_mean"], 0.0, atol=1e-7)
    # a zero update has no direction: left out of the cosine, its distance is the mean's norm
    zero = np.stack([g[0], np.zeros(7)])
    z = round_diagnostics(zero @ zero.T, np.array([0.5, 0.5]), np.array([0.5, 0.5]))
    assert z["mean_pairwise_cosine"] is None and np.isclose(z["distance_to_mean"][1], np.linalg.norm(g[0] / 2))


def _expected_aggregate(g: np.ndarray, n: np.ndarray, k: int, population: float | None) -> np.ndarray:
    """E[sum_i w_i g_i] over every way of drawing k of the N clients uniformly (Flower's sampling)."""
    from itertools import combinations
    from math import comb

    total = np.zeros(g.shape[1])
    for chosen in combinations(range(len(n)), k):
        idx = list(chosen)
        total += sample_weights(n[idx], k / len(n), population) @ g[idx]
    return total / comb(len(n), k)


@pytest.mark.parametrize("k", [1, 2, 3])
def test_participation_weights_are_unbiased_only_with_the_population(k: int) -> None:
    rng = np.random.default_rng(7)
    g = rng.normal(size=(4, 5))
    n = np.array([10.0, 20.0, 30.0, 140.0])
    fedavg = sample_weights(n) @ g
    # the population's samples known: Horvitz-Thompson, exactly unbiased over every pattern
    assert np.allclose(_expected_aggregate(g, n, k, float(n.sum())), fedavg, atol=1e-12)
    # estimated from the round: the ratio estimator, biased when the clients' sizes differ
    bias = np.linalg.norm(_expected_aggregate(g, n, k, None) - fedavg)
    assert bias > 0.05 * np.linalg.norm(fedavg)
    # ... and unbiased when they are all alike
    equal = np.full(4, 25.0)
    assert np.allclose(_expected_aggregate(g, equal, k, None), sample_weights(equal) @ g, atol=1e-12)


def test_participation_weights_under_independent_sampling() -> None:
    # each client in with probability p independently (the paper's xi_i): unbiased with the population known
    from itertools import product

    rng = np.random.default_rng(8)
    g = rng.normal(size=(3, 4))
    n = np.array([5.0, 15.0, 80.0])
    p = 0.3
    expected = np.zeros(4)
    for pattern in product([0, 1], repeat=3):
        idx = [i for i in range(3) if pattern[i]]
        prob = np.prod([p if x else 1 - p for x in pattern])
        if idx:
            expected += prob * (sample_weights(n[idx], p, float(n.sum())) @ g[idx])
    assert np.allclose(expected, sample_weights(n) @ g, atol=1e-12)
