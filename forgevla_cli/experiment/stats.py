"""The experiment's statistics: intervals over seeds and rollouts, paired differences, claim verdicts.

Torch-free (numpy and scipy's t quantile only), so that a report can be regenerated from a results.json on
any machine. The choices, as the report states them:

- **Success rate**: a two-level bootstrap. A replicate draws the seeds with replacement, then, for each
  drawn seed, every task's rollouts with replacement (``k`` successes of ``n`` rollouts resampled is a
  Binomial(n, k / n) draw), and takes the mean over seeds of the mean over tasks (the success rate
  `forgevla evaluate` reports). The 95% interval is the 2.5 / 97.5 percentiles of ``BOOTSTRAP_SAMPLES``
  replicates drawn from a fixed generator seed, so a report is reproducible to the digit.
- **Seed-level figures** (action error, margin, task distance): Student's t interval over the per-seed
  values (with 3 seeds a percentile bootstrap could never leave [min, max] and would cover too little).
- **A claim** is a set of paired differences on the seeds both methods ran: success differences through
  the bootstrap above with the same seeds drawn for both methods, seed-level ones through a t interval
  on the per-seed differences. Each interval is 95% on its own (no correction for the several
  differences a claim needs).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import numpy as np

LEVEL = 0.95
BOOTSTRAP_SAMPLES = 4000
BOOTSTRAP_SEED = 20_240_615
"""The bootstrap's generator seed: every interval of a report is drawn from it afresh (order-free)."""

Counts = Sequence[tuple[int, int]]
"""One seed's rollouts: per task (successes, episodes)."""
Interval = tuple[float, float]
Verdict = Literal["holds", "does not hold", "not resolved at 95%"]


def wilson(successes: int, n: int, level: float = LEVEL) -> Interval:
    """The Wilson score interval of a binomial proportion (pooled rollouts: a cross-check that ignores
    the seeds' spread, kept in results.json beside the bootstrap)."""
    if n <= 0:
        return (0.0, 1.0)
    z = _normal_quantile(0.5 + level / 2)
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return (max(0.0, centre - half), min(1.0, centre + half))


def _normal_quantile(q: float) -> float:
    from scipy.special import ndtri

    return float(ndtri(q))


def t_interval(values: Sequence[float], level: float = LEVEL) -> Interval | None:
    """Mean +- t(n-1) x s / sqrt(n); None below two values (one seed says nothing about the seeds' spread)."""
    from scipy.special import stdtrit

    n = len(values)
    if n < 2:
        return None
    mean = float(np.mean(values))
    half = float(stdtrit(n - 1, 0.5 + level / 2)) * float(np.std(values, ddof=1)) / math.sqrt(n)
    return (mean - half, mean + half)


def success_rate(counts: Counts) -> float:
    """The mean over tasks of each task's success rate (as `forgevla evaluate` reports it)."""
    return float(np.mean([k / n for k, n in counts])) if counts else float("nan")


def _arrays(seeds: Sequence[Counts]) -> tuple[np.ndarray, np.ndarray]:
    n = np.array([[e for _, e in c] for c in seeds], dtype=np.int64)
    k = np.array([[s for s, _ in c] for c in seeds], dtype=np.int64)
    return n, np.divide(k, n, out=np.zeros(k.shape), where=n > 0)


def _replicates(seeds: Sequence[Counts], picks: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Per replicate: the mean over the picked seeds of the resampled mean task success."""
    n, p = _arrays(seeds)
    draws = rng.binomial(n[picks], p[picks])  # (B, seeds, tasks)
    return (draws / np.maximum(n[picks], 1)).mean(axis=2).mean(axis=1)


def _picks(k: int, rng: np.random.Generator, samples: int) -> np.ndarray:
    return rng.integers(0, k, size=(samples, k))


def _percentiles(replicates: np.ndarray, level: float) -> Interval:
    lo, hi = np.quantile(replicates, [(1 - level) / 2, (1 + level) / 2])
    return (float(lo), float(hi))


def _check_shapes(*groups: Sequence[Counts]) -> None:
    shapes = {tuple(e for _, e in c) for g in groups for c in g}
    if len(shapes) > 1 or not all(groups):
        raise ValueError("every seed needs the same tasks with the same rollout counts")


def bootstrap_success(
    seeds: Sequence[Counts], samples: int = BOOTSTRAP_SAMPLES, level: float = LEVEL, rng_seed: int = BOOTSTRAP_SEED
) -> Interval:
    """The two-level bootstrap interval of the mean success over seeds (see the module's docstring)."""
    _check_shapes(seeds)
    rng = np.random.default_rng(rng_seed)
    return _percentiles(_replicates(seeds, _picks(len(seeds), rng, samples), rng), level)


def bootstrap_paired(
    a: Sequence[Counts],
    b: Sequence[Counts],
    samples: int = BOOTSTRAP_SAMPLES,
    level: float = LEVEL,
    rng_seed: int = BOOTSTRAP_SEED,
) -> Interval:
    """The interval of mean success(a) - success(b), ``a[i]`` and ``b[i]`` from the same seed: each
    replicate draws one set of seeds for both (the pairing), then each method's rollouts on its own."""
    if len(a) != len(b):
        raise ValueError("a paired comparison needs both methods on the same seeds")
    _check_shapes(a, b)
    rng = np.random.default_rng(rng_seed)
    picks = _picks(len(a), rng, samples)
    return _percentiles(_replicates(a, picks, rng) - _replicates(b, picks, rng), level)


def paired_t(a: Sequence[float], b: Sequence[float], level: float = LEVEL) -> Interval | None:
    """The t interval of the mean of a[i] - b[i] (a seed-level figure of two methods on the same seeds)."""
    if len(a) != len(b):
        raise ValueError("a paired comparison needs both methods on the same seeds")
    return t_interval([x - y for x, y in zip(a, b, strict=True)], level)


def side(interval: Interval | None, strict: bool) -> bool | None:
    """Where a difference's interval lies against 0 for the claim "difference > 0" (``strict``) or ">= 0":
    True when entirely on the claim's side (for ">=", from 0 up counts), False when entirely below 0, None
    when it touches or straddles 0 or is missing (a zero-width interval at 0, as all-failed rollouts on
    both sides give, says "a tie within what was measured", not that "a > b" is false)."""
    if interval is None:
        return None
    lo, hi = interval
    if (lo > 0) if strict else (lo >= 0):
        return True
    if hi < 0:
        return False
    return None


def verdict(sides: Sequence[bool | None]) -> Verdict:
    """A claim over several differences: "holds" when every one is on its side, "does not hold" when
    any one is entirely on the wrong side, "not resolved at 95%" otherwise (and for a claim with none)."""
    if any(s is False for s in sides):
        return "does not hold"
    if sides and all(s is True for s in sides):
        return "holds"
    return "not resolved at 95%"
