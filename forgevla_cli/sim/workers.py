"""Worker processes for simulation: started from a fork server, never forked from a process that may
already hold a render context (forking one deadlocks EGL in the child)."""

from __future__ import annotations

import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from typing import Any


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
