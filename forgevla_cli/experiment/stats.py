"""The experiment's statistics: intervals over seeds, paired differences, claim verdicts.

Torch-free (numpy and scipy's t quantile only), so that a report can be regenerated from a results.json on
any machine. The choices, as the report states them:

- **Every interval over seeds is Student's t with n - 1 degrees of freedom** on the per-seed values: a
  method's success rate (each seed's = the mean over tasks of each task's rollout success, as `forgevla
  evaluate` reports it), action error, margin and task distance; a seed's value already carries its
  rollouts' noise, so one t over the seeds covers the rollouts and the seed-to-seed spread together.
- **A claim** is a set of paired differences on the seeds both methods ran: the t interval of the
  per-seed differences ``a - b``. Each interval is 95% on its own (no correction for the several
  differences a claim needs).
- **One seed**: no interval over seeds, so no verdict but "not resolved"; a success rate then carries the
  Wilson interval of its pooled rollouts, labelled as covering the rollouts only.

The intervals' coverage at few seeds is checked by simulation in ``tests/analysis/test_coverage.py``
(seed effects and binomial rollouts with a known truth); the figures it measures are
``SIMULATED_COVERAGE``, which the report quotes and the test pins. A two-level bootstrap over seeds and
rollouts, used before, covered far too little at three seeds (the same test measures it).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import numpy as np

LEVEL = 0.95
SIMULATED_COVERAGE = {
    "difference": {3: 0.9543, 5: 0.9495},
    "method": {3: 0.953, 5: 0.9535},
    "bootstrap": {3: 0.8425},
}
"""The 95% intervals' coverage of the truth as ``tests/analysis/test_coverage.py`` measures it, per
number of seeds: the t interval's of a paired difference and of one method's success, and the old
two-level bootstrap's of a paired difference (the test fails if these drift)."""

Counts = Sequence[tuple[int, int]]
"""One seed's rollouts: per task (successes, episodes)."""
Interval = tuple[float, float]
RATE = (0.0, 1.0)
RATE_DIFFERENCE = (-1.0, 1.0)
"""The ranges a success rate and a difference of two can take (their intervals are cut to them)."""
Verdict = Literal["holds", "does not hold", "not resolved at 95%"]
ONE_SEED = "one seed: no interval over seeds"
"""Why a difference on one seed has no interval, and its claim no verdict."""


def wilson(successes: int, n: int, level: float = LEVEL) -> Interval:
    """The Wilson score interval of a binomial proportion: the pooled rollouts alone, blind to the
    seeds' spread (a one-seed method's only interval, labelled as such; a cross-check otherwise)."""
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


def t_bounds(values: np.ndarray, level: float = LEVEL) -> tuple[np.ndarray, np.ndarray]:
    """Mean -+ t(n-1) x s / sqrt(n) over the last axis, for many sets of n values at once (the report's
    interval, vectorised so the coverage test runs the same code on thousands of simulated grids)."""
    from scipy.special import stdtrit

    values = np.asarray(values, dtype=np.float64)
    n = values.shape[-1]
    if n < 2:
        raise ValueError("a t interval needs two values or more")
    mean = values.mean(axis=-1)
    half = float(stdtrit(n - 1, 0.5 + level / 2)) * values.std(axis=-1, ddof=1) / math.sqrt(n)
    return mean - half, mean + half


def t_interval(values: Sequence[float], level: float = LEVEL, within: Interval | None = None) -> Interval | None:
    """The t interval of the mean of per-seed values; None below two values (one seed says nothing about
    the seeds' spread). ``within``: the range the mean can take (a rate's [0, 1]), the interval cut to it
    (which can only keep the truth it covered)."""
    if len(values) < 2:
        return None
    lo, hi = (float(x) for x in t_bounds(np.asarray(values, dtype=np.float64), level))
    if within is not None:
        lo, hi = max(lo, within[0]), min(hi, within[1])
    return (lo, hi)


def success_rate(counts: Counts) -> float:
    """The mean over tasks of each task's success rate (as `forgevla evaluate` reports it)."""
    return float(np.mean([k / n for k, n in counts])) if counts else float("nan")


def paired_t(
    a: Sequence[float], b: Sequence[float], level: float = LEVEL, within: Interval | None = None
) -> Interval | None:
    """The t interval of the mean of a[i] - b[i], two methods' figures on the same seeds."""
    if len(a) != len(b):
        raise ValueError("a paired comparison needs both methods on the same seeds")
    return t_interval([x - y for x, y in zip(a, b, strict=True)], level, within)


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
