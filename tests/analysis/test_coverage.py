"""The report's success intervals checked by simulation: synthetic grids with a known truth, each seed a
random effect per method (paired: a part shared by both methods on that seed) plus binomial rollouts,
summarised as the report does (a seed's success = the mean over tasks of each task's rollout success),
and the share of grids whose 95% interval covers the truth, at the seed counts the grids run (3 and 5).
The old two-level bootstrap is measured on the same grids, so the test could fail: it covers too little."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import ndtr

from forgevla_cli.experiment import stats

TASKS, ROLLOUTS = 10, 10
SHARED_SD, OWN_SD = 0.06, 0.09
"""A seed's effect on every task's success of both methods (the seed's data) and of one method alone
(its training draw): together about 11 points per method and 13 per difference, as the grids show."""
BASE_A = np.linspace(0.45, 0.85, TASKS)
BASE_B = BASE_A - 0.08
GRIDS = 4000
SEED = 20_261_221


def expected_clipped(mu: np.ndarray, sd: float) -> np.ndarray:
    """E[clip(X, 0, 1)] for X ~ N(mu, sd^2): the integral over [0, 1] of P(X > x), in closed form."""

    def antiderivative(z: np.ndarray) -> np.ndarray:  # of Phi(z) dz, times sd
        return sd * (z * ndtr(z) + np.exp(-z * z / 2) / np.sqrt(2 * np.pi))

    return 1 - (antiderivative((1 - mu) / sd) - antiderivative((0 - mu) / sd))


SD = float(np.hypot(SHARED_SD, OWN_SD))
TRUE_A = float(expected_clipped(BASE_A, SD).mean())
TRUE_B = float(expected_clipped(BASE_B, SD).mean())


def simulate(seeds: int, grids: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Per grid, seed and task: the successes of methods a and b (grids, seeds, tasks)."""
    shared = rng.normal(0, SHARED_SD, (grids, seeds, 1))
    pa = np.clip(BASE_A + shared + rng.normal(0, OWN_SD, (grids, seeds, 1)), 0, 1)
    pb = np.clip(BASE_B + shared + rng.normal(0, OWN_SD, (grids, seeds, 1)), 0, 1)
    return rng.binomial(ROLLOUTS, pa), rng.binomial(ROLLOUTS, pb)


def covered(lo: np.ndarray, hi: np.ndarray, truth: float) -> float:
    return float(np.mean((lo <= truth) & (truth <= hi)))


def t_coverage(seeds: int) -> dict[str, float]:
    """The report's interval (stats.t_bounds over the per-seed values) on GRIDS simulated grids."""
    ka, kb = simulate(seeds, GRIDS, np.random.default_rng(SEED + seeds))
    sa, sb = (ka / ROLLOUTS).mean(axis=2), (kb / ROLLOUTS).mean(axis=2)  # each seed's success
    return {
        "difference": covered(*stats.t_bounds(sa - sb), TRUE_A - TRUE_B),
        "method": covered(*stats.t_bounds(sa), TRUE_A),
    }


def old_bootstrap_coverage(seeds: int, grids: int = 800, samples: int = 200) -> dict[str, float]:
    """The two-level bootstrap the report used before: per replicate the seeds drawn with replacement (one
    draw for both methods), then each task's rollouts within each drawn seed; the 2.5 / 97.5 percentiles."""
    rng = np.random.default_rng(SEED - seeds)
    ka, kb = simulate(seeds, grids, rng)
    picks = rng.integers(0, seeds, (grids, samples, seeds))
    rows = np.arange(grids)[:, None, None]

    def replicates(k: np.ndarray) -> np.ndarray:  # (grids, samples)
        draws = rng.binomial(ROLLOUTS, k[rows, picks] / ROLLOUTS)  # (grids, samples, seeds, tasks)
        return (draws / ROLLOUTS).mean(axis=3).mean(axis=2)

    ra, rb = replicates(ka), replicates(kb)
    diff = np.quantile(ra - rb, [0.025, 0.975], axis=1)
    one = np.quantile(ra, [0.025, 0.975], axis=1)
    return {"difference": covered(diff[0], diff[1], TRUE_A - TRUE_B), "method": covered(one[0], one[1], TRUE_A)}


@pytest.mark.parametrize("seeds", [3, 5])
def test_t_interval_covers_the_truth(seeds: int) -> None:
    """Within a few points of 95% (the Monte Carlo error over 4000 grids is about 0.35 points), for a
    paired difference and for one method, and exactly the figures the report quotes."""
    got = t_coverage(seeds)
    for kind, share in got.items():
        assert 0.93 <= share <= 0.97, (kind, share)
        assert share == pytest.approx(stats.SIMULATED_COVERAGE[kind][seeds], abs=5e-4), (kind, share)


def test_old_bootstrap_covers_too_little_at_three_seeds() -> None:
    """Three seeds drawn with replacement can never leave their own range, and the spread of a mean of
    three resampled values is (2/3) of the seeds' variance over 3: the percentile interval is too narrow."""
    got = old_bootstrap_coverage(3)
    assert got["difference"] < 0.90 and got["method"] < 0.90, got
    assert got["difference"] == pytest.approx(stats.SIMULATED_COVERAGE["bootstrap"][3], abs=5e-4)


def test_simulation_truth_is_the_mean_of_the_clipped_rates() -> None:
    """The closed form of E[clip(X, 0, 1)] against a large sample (the truth the coverage is taken of)."""
    x = np.clip(np.random.default_rng(1).normal(0.8, SD, 2_000_000), 0, 1)
    assert float(expected_clipped(np.array([0.8]), SD)[0]) == pytest.approx(float(x.mean()), abs=3e-4)
    assert abs(TRUE_A - TRUE_B - 0.08) < 0.01  # clipping near 1 takes a little off
