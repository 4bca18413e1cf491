"""forgevla's side of a LIBERO suite: the worker process in the LIBERO venv (``make setup-libero``,
or ``FORGEVLA_LIBERO_VENV``), episodes by LeRobot's protocol through it."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from forgevla_cli.errors import UsageError
from forgevla_cli.sim.remote import Worker, WorkerCrashed

WORKER = Path(__file__).with_name("worker.py")
REPO = Path(__file__).resolve().parents[3]
HORIZON = 300
"""LIBERO-Goal's step limit in LeRobot's evaluation (after the 10 settle steps)."""
CALL_TIMEOUT = 60.0
START_TIMEOUT = 180.0


def libero_python() -> Path:
    """The LIBERO venv's python: ``$FORGEVLA_LIBERO_VENV`` or ``.venv-libero`` beside the checkout."""
    venv = Path(os.environ.get("FORGEVLA_LIBERO_VENV") or REPO / ".venv-libero")
    python = venv / "bin" / "python"
    if not python.exists():
        raise UsageError(
            f"{venv}: no LIBERO venv; the LIBERO suites run in their own (robosuite 1.4): `make setup-libero`, "
            "or set FORGEVLA_LIBERO_VENV to one"
        )
    return python


def worker_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON")}
    env.update({"MUJOCO_GL": "egl", "PYOPENGL_PLATFORM": "egl", "OMP_NUM_THREADS": "1", "PYTHONNOUSERSITE": "1"})
    return env


@dataclass
class Frame:
    """What the worker returns at a step: camera frames (upright), the 8-D state, success."""

    t: int
    success: bool
    images: dict[str, npt.NDArray[np.uint8]]
    state: npt.NDArray[np.float32]
    action: npt.NDArray[np.float32] | None = None


def _frame(header: dict[str, Any], arrays: dict[str, npt.NDArray[Any]]) -> Frame:
    images = {k: v for k, v in arrays.items() if v.dtype == np.uint8 and v.ndim == 3}
    state = arrays.get("state")
    if state is None or state.shape != (8,):
        raise WorkerCrashed(f"libero worker: a step without its 8-D state ({sorted(arrays)})")
    return Frame(int(header["t"]), bool(header["success"]), images, state, arrays.get("action"))


class LiberoEnv:
    """One worker; ``make`` switches the task (each make builds a new simulation, ~6 s)."""

    def __init__(self, camera_size: int = 128, timeout: float = CALL_TIMEOUT) -> None:
        self.camera_size = camera_size
        self.worker = Worker(
            [str(libero_python()), str(WORKER)],
            env=worker_env(),
            name="libero worker",
            start_timeout=START_TIMEOUT,
            timeout=timeout,
        )
        self.task: int | None = None
        self.info: dict[str, Any] = {}

    def make(self, task: int) -> dict[str, Any]:
        if task != self.task or not self.worker.alive():
            self.task = None
            self.info = self.worker.call("make", task=task, camera_size=self.camera_size)[0]
            self.task = task
        return self.info

    def reset(self, task: int, init_state: int, expert: bool = False) -> Frame:
        self.make(task)
        return _frame(*self.worker.call("reset", init_state=init_state, expert=expert))

    def step(self, action: npt.NDArray[np.float32], render: bool = True) -> Frame:
        a = np.asarray(action, dtype=np.float32).reshape(7)
        return _frame(*self.worker.call("step", {"action": a}, render=render))

    def expert_step(self, render: bool = True) -> Frame:
        return _frame(*self.worker.call("expert_step", render=render))

    def close(self) -> None:
        self.worker.close()
        self.task = None

    def __enter__(self) -> LiberoEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass
class LiberoEpisode:
    task: int
    init_state: int
    success: bool
    length: int
    wall_s: float
    error: str | None = None
    frames: list[npt.NDArray[np.uint8]] = field(default_factory=list)


def run_expert_episode(env: LiberoEnv, task: int, init_state: int, keep_frames: bool = False) -> LiberoEpisode:
    """One episode of the task's scripted expert by LeRobot's protocol (init state k, 10 settle steps, at
    most 300 steps, success = ``check_success``); a worker crash is the episode's error, and the next
    episode starts a new worker."""
    started = time.perf_counter()
    frames: list[npt.NDArray[np.uint8]] = []
    try:
        frame = env.reset(task, init_state, expert=True)
        length = 0
        while not frame.success and length < HORIZON:
            if keep_frames and "agentview" in frame.images:
                frames.append(frame.images["agentview"])
            frame = env.expert_step(render=keep_frames)
            length += 1
    except WorkerCrashed as err:
        env.task = None
        return LiberoEpisode(task, init_state, False, 0, time.perf_counter() - started, str(err))
    return LiberoEpisode(task, init_state, frame.success, length, time.perf_counter() - started, None, frames)
