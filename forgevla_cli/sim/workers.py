"""Worker processes for simulation: started from a fork server, never forked from a process that may
already hold a render context (forking one deadlocks EGL in the child)."""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
from collections.abc import Callable, Generator, Iterable
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from concurrent.futures.process import BrokenProcessPool
from typing import Any, TypeVar

from forgevla_cli.errors import SimulatorError

T = TypeVar("T")

STEP_LIMIT_S = 2.0
"""Seconds per control step at most, for the backstop on a worker process's episode (a tabletop step
with a policy and a frame takes a few ms, a LIBERO step at high render quality ~0.3 s)."""


def episode_limit(horizon: int, runs: int = 1) -> float:
    """The backstop on one episode in a worker process: its start (a LIBERO worker's limit; a robosuite
    pool process started from the fork server and its tabletop scene built took 2.8 s at load 2.4 and
    7.1 s at load 3.5, measured 2026-12-21 on this 2-core machine), every step at :data:`STEP_LIMIT_S`, for each of the
    ``runs`` it may take (the first and its restarts)."""
    from forgevla_cli.sim.libero.client import STARTUP_LIMIT

    return max(runs, 1) * (STARTUP_LIMIT + horizon * STEP_LIMIT_S)


LostHandler = Callable[[int, str], None]
"""Told that job ``index`` (the first whose result had not come) was lost with a worker (``reason``):
returning reruns it and the jobs after it in a new pool; raising (a
:class:`~forgevla_cli.errors.SimulatorError`) stops the run."""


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


def _kill(executor: ProcessPoolExecutor) -> None:
    """SIGKILL to every process of the pool (a hung one never ends by itself), then shut it down."""
    for proc in list(getattr(executor, "_processes", {}).values()):
        if proc.pid is not None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(proc.pid, signal.SIGKILL)
    executor.shutdown(wait=True, cancel_futures=True)


def run_ordered(
    fn: Callable[..., T],
    jobs: Iterable[tuple[Any, ...]],
    workers: int,
    *,
    timeout: float | None = None,
    on_lost: LostHandler | None = None,
) -> Generator[T, None, None]:
    """``fn(*job)`` for every job, in job order: inline for one worker, else in simulation workers.
    A worker process that dies (the pool breaks) or gives no result within ``timeout`` seconds (from
    when its result is awaited: by then its job has started) loses its job: ``on_lost`` decides (the
    default stops the run with a :class:`~forgevla_cli.errors.SimulatorError`). Stopping the iteration
    (Ctrl-C) cancels what has not started."""
    jobs = list(jobs)
    if workers <= 1 or len(jobs) <= 1:
        for job in jobs:
            yield fn(*job)
        return
    done = 0
    while done < len(jobs):
        executor = pool(workers)
        futures = [executor.submit(fn, *job) for job in jobs[done:]]
        lost = None
        graceful = False
        try:
            for fut in futures:
                try:
                    result = fut.result(timeout=timeout)
                except BrokenProcessPool as err:
                    lost = f"a simulation worker process died, running this job or one beside it ({err})"
                    break
                except FutureTimeout:
                    lost = f"no result from its simulation worker process in {timeout:g} s; the workers were killed"
                    break
                yield result
                done += 1
            graceful = lost is None
        except KeyboardInterrupt as err:  # Ctrl-C reached the workers too: they end by themselves, cleaning up
            graceful = type(err) is KeyboardInterrupt  # not SIGTERM, which only this process had
            raise
        finally:
            for fut in futures:
                fut.cancel()
            if graceful:
                executor.shutdown(wait=True)
            else:
                _kill(executor)
        if lost is not None:
            if on_lost is None:
                raise SimulatorError(lost)
            on_lost(done, lost)
