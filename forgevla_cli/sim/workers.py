"""Worker processes for simulation: started from a fork server, never forked from a process that may
already hold a render context (forking one deadlocks EGL in the child)."""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor
from typing import Any, TypeVar

T = TypeVar("T")


def preload() -> None:
    """Imported once in the fork server, so each worker starts with robosuite loaded (quietly)."""
    from forgevla_cli.sim.backend import import_robosuite

    import_robosuite()
    import forgevla_cli.sim.goal_env
    import forgevla_cli.sim.reach_env  # noqa: F401


def pool(workers: int, **kwargs: Any) -> ProcessPoolExecutor:
    """A process pool whose workers come from a clean fork server with robosuite preloaded."""
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(["forgevla_cli.sim.workers_preload"])
    return ProcessPoolExecutor(workers, mp_context=ctx, **kwargs)


def run_ordered(fn: Callable[..., T], jobs: Iterable[tuple[Any, ...]], workers: int) -> Iterator[T]:
    """``fn(*job)`` for every job, in job order: inline for one worker, else in simulation workers.
    Stopping the iteration (Ctrl-C) cancels what has not started."""
    jobs = list(jobs)
    if workers <= 1 or len(jobs) <= 1:
        for job in jobs:
            yield fn(*job)
        return
    with pool(workers) as executor:
        futures = [executor.submit(fn, *job) for job in jobs]
        try:
            for fut in futures:
                yield fut.result()
        finally:
            for fut in futures:
                fut.cancel()
