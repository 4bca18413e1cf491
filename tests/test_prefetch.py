"""The read-ahead thread of annotate: order, errors and early exit."""

from __future__ import annotations

import threading
from collections.abc import Iterator

import pytest

from forgevla_cli.prefetch import THREAD_NAME, prefetch


def test_prefetch_keeps_order_and_raises_errors_in_place() -> None:
    assert list(prefetch(iter(range(100)), 4)) == list(range(100))

    def failing() -> Iterator[int]:
        yield 1
        raise ValueError("bad log")

    seen = []
    with pytest.raises(ValueError, match="bad log"):
        for x in prefetch(failing(), 2):
            seen.append(x)
    assert seen == [1]


def test_leaving_early_stops_the_thread() -> None:
    produced = []

    def endless() -> Iterator[int]:
        k = 0
        while True:
            produced.append(k)
            yield k
            k += 1

    for x in prefetch(endless(), 3):
        if x == 5:
            break
    assert not any(t.name == THREAD_NAME for t in threading.enumerate())
    assert len(produced) <= 5 + 1 + 3 + 1  # what was consumed, the queue and the item in hand
