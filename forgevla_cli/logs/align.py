"""Time alignment as pure functions over int64 nanosecond arrays.

Each stream is sampled at the reference times as the latest message at or before that time and no
older than ``max_age``: never a message from the future.
"""

from __future__ import annotations

import itertools

import numpy as np
import numpy.typing as npt

MISSING = -1
"""Index for a reference time before the stream's first message."""
STALE = -2
"""Index for a reference time whose latest message is older than ``max_age``."""

Int64Array = npt.NDArray[np.int64]


def first_unordered(stamps: Int64Array) -> int | None:
    """Index of the first stamp that is not strictly after the one before it, else None."""
    if stamps.size < 2:
        return None
    bad = np.flatnonzero(np.diff(stamps) <= 0)
    return int(bad[0]) + 1 if bad.size else None


def latest_at_or_before(stream: Int64Array, reference: Int64Array, max_age_ns: int) -> Int64Array:
    """For each reference time, the index of the stream's latest message at or before it.

    ``stream`` must be strictly increasing. Returns :data:`MISSING` where no message precedes the
    reference time and :data:`STALE` where the latest one is older than ``max_age_ns``.
    """
    idx = np.searchsorted(stream, reference, side="right").astype(np.int64) - 1
    out = idx.copy()
    have = idx >= 0
    age = np.where(have, reference - stream[np.maximum(idx, 0)], 0)
    out[have & (age > max_age_ns)] = STALE
    out[~have] = MISSING
    return out


def split_on_gaps(stamps: Int64Array, gap_ns: int | None) -> list[tuple[int, int]]:
    """Half-open index ranges of ``stamps`` separated where consecutive stamps differ by more than ``gap_ns``."""
    if stamps.size == 0:
        return []
    if gap_ns is None:
        return [(0, int(stamps.size))]
    cuts = np.flatnonzero(np.diff(stamps) > gap_ns) + 1
    bounds = [0, *cuts.tolist(), int(stamps.size)]
    return list(itertools.pairwise(bounds))


def rate_grid(start_ns: int, end_ns: int, rate_hz: float) -> Int64Array:
    """Reference times ``start + k / rate`` up to and including ``end``."""
    if end_ns < start_ns:
        return np.zeros(0, dtype=np.int64)
    period = 1e9 / rate_hz
    count = int(np.floor((end_ns - start_ns) / period)) + 1
    return np.int64(start_ns) + np.round(np.arange(count) * period).astype(np.int64)
