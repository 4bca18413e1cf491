import numpy as np

from forgevla_cli.logs import align


def test_latest_at_or_before_never_uses_the_future() -> None:
    stream = np.array([0, 10, 20, 30], dtype=np.int64)
    ref = np.array([-1, 0, 5, 10, 19, 29, 31, 100], dtype=np.int64)
    idx = align.latest_at_or_before(stream, ref, max_age_ns=15)
    assert idx.tolist() == [align.MISSING, 0, 0, 1, 1, 2, 3, align.STALE]
    used = stream[np.maximum(idx, 0)]
    assert np.all(used[idx >= 0] <= ref[idx >= 0])


def test_max_age_is_inclusive() -> None:
    stream = np.array([0], dtype=np.int64)
    idx = align.latest_at_or_before(stream, np.array([10, 11], dtype=np.int64), max_age_ns=10)
    assert idx.tolist() == [0, align.STALE]


def test_first_unordered() -> None:
    assert align.first_unordered(np.array([1, 2, 3], dtype=np.int64)) is None
    assert align.first_unordered(np.array([1, 2, 2, 3], dtype=np.int64)) == 2
    assert align.first_unordered(np.array([1, 3, 2], dtype=np.int64)) == 2


def test_split_on_gaps() -> None:
    s = np.array([0, 1, 2, 10, 11, 30], dtype=np.int64)
    assert align.split_on_gaps(s, 5) == [(0, 3), (3, 5), (5, 6)]
    assert align.split_on_gaps(s, None) == [(0, 6)]
    assert align.split_on_gaps(np.zeros(0, dtype=np.int64), 5) == []


def test_rate_grid() -> None:
    grid = align.rate_grid(100, 100 + 1_000_000_000, 4.0)
    assert grid.tolist() == [100 + k * 250_000_000 for k in range(5)]


def test_latest_at_or_before_matches_brute_force() -> None:
    rng = np.random.default_rng(0)
    for _ in range(50):
        stream = np.unique(rng.integers(0, 1000, size=rng.integers(1, 40))).astype(np.int64)
        reference = np.sort(rng.integers(-50, 1100, size=30)).astype(np.int64)
        max_age = int(rng.integers(0, 200))
        got = align.latest_at_or_before(stream, reference, max_age)
        for r, g in zip(reference.tolist(), got.tolist(), strict=True):
            before = [i for i, s in enumerate(stream.tolist()) if s <= r]
            if not before:
                assert g == align.MISSING
            elif r - stream[before[-1]] > max_age:
                assert g == align.STALE
            else:
                assert g == before[-1]
