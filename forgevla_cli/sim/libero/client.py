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

from forgevla_cli.errors import SimulatorError, UsageError
from forgevla_cli.sim.libero.tasks import HORIZON
from forgevla_cli.sim.remote import Worker, WorkerCrashed, WorkerHung

__all__ = [
    "HORIZON",
    "LiberoEnv",
    "libero_python",
    "record_expert_episode",
    "run_expert_episode",
    "run_policy_episode",
    "run_policy_episodes",
]

WORKER = Path(__file__).with_name("worker.py")
REPO = Path(__file__).resolve().parents[3]
CAMERAS = ("agentview", "robot0_eye_in_hand")
"""The cameras LIBERO's demos hold (``agentview_rgb``, ``eye_in_hand_rgb``)."""
STARTUP_LIMIT = 60.0
"""Seconds from launching a worker to its first task built (its ready message, then ``make``: importing
robosuite 1.4 and LIBERO, building the simulation and its render context). Measured 2026-12-21 on this
2-core machine shared with other jobs (``LiberoEnv().worker.start()`` then ``make(7)``, timed): at load
2.4 ready in 0.1 s, the first make 14.6 s from a cold file cache and 4.4 s warm; at load 3.5 ready in
0.2-0.3 s, the first make 7.3-9.0 s. A minute is four times the slowest start seen; past it the worker
is killed and the run stops (a worker that cannot start would not start the next time either)."""
CALL_TIMEOUT = 30.0
"""Seconds for any later request: a reset (10 settle steps, the first frame) took 6.8 s at most in the
same measurement (0.35 s warm), a task switch's make 2.2 s, a step about 0.1 s."""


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
    joint_pos: npt.NDArray[np.float32] = field(default_factory=lambda: np.zeros(9, np.float32))
    joint_vel: npt.NDArray[np.float32] = field(default_factory=lambda: np.zeros(9, np.float32))
    eef_pos: npt.NDArray[np.float32] = field(default_factory=lambda: np.zeros(3, np.float32))
    eef_quat: npt.NDArray[np.float32] = field(default_factory=lambda: np.zeros(4, np.float32))
    sim_state: npt.NDArray[np.float64] | None = None

    @property
    def proprio(self) -> npt.NDArray[np.float32]:
        """The 16-D state forgevla's logs give after ingest (joints + fingers, eef position, quaternion
        x y z w): what a checkpoint trained on ``forgevla simulate --suite libero-goal`` logs sees."""
        return np.concatenate([self.joint_pos, self.eef_pos, self.eef_quat]).astype(np.float32)

    def policy_state(self, dim: int) -> npt.NDArray[np.float32]:
        """The state a checkpoint of ``dim``-D states reads (:data:`STATE_LAYOUTS`)."""
        if dim == len(LEROBOT_STATE):
            return self.state
        if dim == len(PROPRIO_STATE):
            return self.proprio
        raise UsageError(f"no LIBERO state layout of {dim} values ({state_layouts_text()})")


LEROBOT_STATE = ("eef_x", "eef_y", "eef_z", "eef_ax", "eef_ay", "eef_az", "gripper_left", "gripper_right")
"""LeRobot's LIBERO ``observation.state``: eef position, eef axis-angle, the two finger joints' qpos."""
PROPRIO_STATE = (
    *(f"joint{i}" for i in range(1, 8)),
    "finger_left",
    "finger_right",
    "eef_x",
    "eef_y",
    "eef_z",
    "eef_qx",
    "eef_qy",
    "eef_qz",
    "eef_qw",
)
"""More proprioception: the arm and finger joints, eef position and quaternion (forgevla's ROS logs)."""
STATE_LAYOUTS = {"lerobot": LEROBOT_STATE, "proprio": PROPRIO_STATE}
"""The states a LIBERO checkpoint may read, by name; a checkpoint records only its state's width, which
tells them apart (8 or 16)."""


def state_layouts_text() -> str:
    return ", ".join(f"{name}: {len(names)}-D" for name, names in STATE_LAYOUTS.items())


_SHAPES = {"state": (8,), "joint_pos": (9,), "joint_vel": (9,), "eef_pos": (3,), "eef_quat": (4,)}


def _frame(header: dict[str, Any], arrays: dict[str, npt.NDArray[Any]]) -> Frame:
    warned = header.get("mujoco_warnings")
    if warned:
        raise SimulatorError(f"libero worker: step {header.get('t')}: MuJoCo: {str(warned[0])[:300]}")
    images = {k: v for k, v in arrays.items() if v.dtype == np.uint8 and v.ndim == 3}
    for key, shape in _SHAPES.items():
        value = arrays.get(key)
        if value is None or value.shape != shape or not np.isfinite(value).all():
            raise WorkerCrashed(f"libero worker: a step without a finite {key} of shape {shape} ({sorted(arrays)})")
    sim_state = arrays.get("sim_state")
    if sim_state is not None and (sim_state.ndim != 1 or not np.isfinite(sim_state).all()):
        raise WorkerCrashed("libero worker: a sim_state that is not a finite vector")
    action = arrays.get("action")
    if action is not None and (action.shape != (7,) or not np.isfinite(action).all()):
        raise WorkerCrashed("libero worker: an expert action that is not 7 finite numbers")
    return Frame(
        int(header["t"]),
        bool(header["success"]),
        images,
        arrays["state"],
        action,
        arrays["joint_pos"],
        arrays["joint_vel"],
        arrays["eef_pos"],
        arrays["eef_quat"],
        sim_state,
    )


class LiberoEnv:
    """One worker holding one environment per slot; ``make`` switches a slot's task (each make builds a
    new simulation, ~3-6 s). ``fast_render`` (shadows, reflections and multisampling off) holds for the
    worker's life: it patches robosuite's render contexts in that process. ``hard_reset``: every reset
    rebuilds the simulation (LeRobot's benchmark protocol; ~3 s a reset); soft resets reuse it."""

    def __init__(
        self,
        camera_size: int = 128,
        timeout: float | None = None,
        cameras: tuple[str, ...] = CAMERAS,
        fast_render: bool = True,
        startup: float | None = None,
        hard_reset: bool = False,
    ) -> None:
        self.camera_size = camera_size
        self.cameras = cameras
        self.fast_render = fast_render
        self.hard_reset = hard_reset
        self.startup = STARTUP_LIMIT if startup is None else startup
        self.worker = Worker(
            [str(libero_python()), str(WORKER)],
            env=worker_env(),
            name="libero worker",
            start_timeout=self.startup,
            timeout=CALL_TIMEOUT if timeout is None else timeout,
        )
        self.tasks: dict[int, int] = {}  # slot -> the task built in it
        self.info: dict[str, Any] = {}

    @property
    def task(self) -> int | None:
        """Slot 0's task (None: none built, or to be built afresh)."""
        return self.tasks.get(0)

    @task.setter
    def task(self, value: int | None) -> None:
        if value is None:
            self.tasks.clear()  # a worker gone takes every slot with it
        else:
            self.tasks[0] = value

    def make(self, task: int, slot: int = 0) -> dict[str, Any]:
        """Build ``task``'s simulation in ``slot`` (starting the worker first if none runs: both within
        ``startup``)."""
        if not self.worker.alive():
            self.tasks.clear()
        if self.tasks.get(slot) != task:
            self.tasks.pop(slot, None)
            timeout = None
            starting = not self.worker.alive()
            if starting:
                began = time.monotonic()
                self.worker.start()
                timeout = max(self.startup - (time.monotonic() - began), 1.0)
            try:
                self.info = self.worker.call(
                    "make",
                    task=task,
                    camera_size=self.camera_size,
                    cameras=list(self.cameras),
                    fast=self.fast_render,
                    hard_reset=self.hard_reset,
                    slot=slot,
                    timeout=timeout,
                )[0]
            except WorkerCrashed as err:
                if not starting or not err.restartable:
                    raise
                # a worker that dies or hangs building its first task would do it again: never restarted
                if isinstance(err, WorkerHung):
                    raise WorkerCrashed(f"libero worker: not started within {self.startup:g} s ({err})") from None
                raise WorkerCrashed(f"libero worker: did not start ({err})") from None
            self.tasks[slot] = task
        return self.info

    def reset(
        self,
        task: int,
        init_state: int | None,
        expert: bool = False,
        seed: int | None = None,
        record: bool = False,
        noise: float = 0.0,
        slot: int = 0,
    ) -> Frame:
        """Init state k of the task's file (the evaluation's), or with ``init_state=None`` a placement
        drawn with ``seed`` (demonstrations); ``record`` adds the MuJoCo state to every step."""
        self.make(task, slot)
        extra: dict[str, Any] = {} if seed is None else {"seed": seed}
        return _frame(
            *self.worker.call(
                "reset", init_state=init_state, expert=expert, record=record, noise=noise, slot=slot, **extra
            )
        )

    def step(self, action: npt.NDArray[np.float32], render: bool = True, slot: int = 0) -> Frame:
        a = np.asarray(action, dtype=np.float32).reshape(7)
        return _frame(*self.worker.call("step", {"action": a}, render=render, slot=slot))

    def step_many(self, actions: dict[int, npt.NDArray[np.float32]], render: dict[int, bool]) -> dict[int, Frame]:
        """One step in each slot of ``actions``, one request (the worker steps them in turn)."""
        slots = list(actions)
        stacked = np.stack([np.asarray(actions[k], dtype=np.float32).reshape(7) for k in slots])
        header, arrays = self.worker.call(
            "step_many", {"actions": stacked}, slots=slots, render=[bool(render[k]) for k in slots]
        )
        steps = header.get("steps")
        if not isinstance(steps, list) or len(steps) != len(slots):
            raise WorkerCrashed("libero worker: step_many: not one reply per slot")
        out: dict[int, Frame] = {}
        for k, reply in zip(slots, steps, strict=True):
            prefix = f"{k}/"
            mine = {name[len(prefix) :]: a for name, a in arrays.items() if name.startswith(prefix)}
            out[k] = _frame(reply, mine)
        return out

    def expert_step(self, render: bool = True) -> Frame:
        return _frame(*self.worker.call("expert_step", render=render))

    def close(self) -> None:
        self.worker.close()
        self.tasks.clear()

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
    frames: list[npt.NDArray[np.uint8]] = field(default_factory=list)
    final_state: npt.NDArray[np.float32] | None = None  # the 8-D state at its end (sameness checks)


def run_expert_episode(env: LiberoEnv, task: int, init_state: int, keep_frames: bool = False) -> LiberoEpisode:
    """One episode of the task's scripted expert by LeRobot's protocol (init state k, 10 settle steps, at
    most 300 steps, success = ``check_success``). A worker failure raises (never an episode's outcome);
    the next call starts a new worker."""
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
    except WorkerCrashed:
        env.task = None
        raise
    return LiberoEpisode(task, init_state, frame.success, length, time.perf_counter() - started, frames)


def record_expert_episode(
    env: LiberoEnv,
    task: int,
    seed: int,
    *,
    record_every: int = 1,
    start_ns: int = 0,
    sim_state: bool = False,
    noise: float = 0.0,
    control_hz: int = 20,
) -> Any:
    """One demonstration: the task's expert from a placement drawn with ``seed`` (not an evaluation init
    state), every step logged as :class:`~forgevla_cli.sim.rollout.StepLog` (the frames of every
    ``record_every``-th step, both cameras) until success or the horizon."""
    from forgevla_cli.sim.rollout import EpisodeResult, StepLog

    started = time.perf_counter()
    period = 1_000_000_000 // control_hz
    frame = env.reset(task, None, expert=True, seed=seed, record=sim_state, noise=noise)
    steps: list[StepLog] = []
    states: list[npt.NDArray[np.float64]] = []
    step = 0
    while not frame.success and step < HORIZON:
        shown = step % record_every == 0
        before = frame
        # the frame the next step needs is rendered by this one
        frame = env.expert_step(render=(step + 1) % record_every == 0)
        if frame.action is None:
            raise WorkerCrashed("libero worker: an expert step without its action")
        images = before.images if shown else {}
        steps.append(
            StepLog(
                start_ns + step * period,
                frame.action,
                before.joint_pos,
                before.joint_vel,
                before.eef_pos,
                before.eef_quat,
                None,
                images.get(CAMERAS[0]),
                {k: v for k, v in images.items() if k != CAMERAS[0]},
                before.state,
            )
        )
        if sim_state and before.sim_state is not None:
            states.append(before.sim_state)
        step += 1
    return EpisodeResult(task, seed, frame.success, step, time.perf_counter() - started, steps, None, [], states)


def policy_state_dim(policy: Any) -> int:
    """The width of the state a policy reads: its checkpoint's, or the 16-D proprioception of forgevla's
    logs for a policy without one."""
    config = getattr(policy, "config", None)
    return int(config["state_dim"]) if isinstance(config, dict) else len(PROPRIO_STATE)


def run_policy_episode(
    env: LiberoEnv, task: Any, init_state: int, policy: Any, keep_frames: bool = False, max_steps: int = HORIZON
) -> LiberoEpisode:
    """A policy's episode by LeRobot's protocol, one environment, any :class:`~forgevla_cli.sim.rollout.Policy`:
    frames rendered only when its chunk is used up (or for a video), the state of its checkpoint's layout.
    A non-finite action stops the episode before it is sent (:class:`~forgevla_cli.sim.rollout.ActionError`);
    a worker failure raises."""
    from forgevla_cli.sim.rollout import Observation, checked_chunk

    started = time.perf_counter()
    frames: list[npt.NDArray[np.uint8]] = []
    dim = policy_state_dim(policy)
    try:
        policy.reset(task, np.random.default_rng(init_state))
        frame = env.reset(task.index, init_state)
        queue: list[npt.NDArray[np.float32]] = []
        length = 0
        while not frame.success and length < max_steps:
            if keep_frames and CAMERAS[0] in frame.images:
                frames.append(frame.images[CAMERAS[0]])
            if not queue:
                if not frame.images:
                    raise WorkerCrashed("libero worker: no frame where the policy needed one")
                with np.errstate(over="ignore", invalid="ignore"):  # an overflow is refused by name below
                    chunk = policy.act(Observation(length, frame.images, frame.policy_state(dim)))
                queue = list(checked_chunk(chunk, 7, length))
            action = queue.pop(0)
            frame = env.step(action, render=keep_frames or not queue)
            length += 1
    except WorkerCrashed:
        env.task = None
        raise
    return LiberoEpisode(
        task.index, init_state, frame.success, length, time.perf_counter() - started, frames, frame.state
    )


def run_policy_episodes(
    env: LiberoEnv,
    episodes: list[tuple[Any, int]],
    policy: Any,
    keep_frames: frozenset[int] = frozenset(),
    max_steps: int = HORIZON,
) -> list[LiberoEpisode]:
    """Several episodes ((task, init state) each) of a checkpoint's policy at once, one environment each
    (slots 0..n-1 of ``env``'s worker), by LeRobot's protocol: each environment needing a chunk at a step
    gets it from one batched model call (:func:`forgevla_cli.sim.batch.act_many`), then one request
    steps every environment still running, rendering only those whose chunk is used up (the policy's
    cameras at its size, as ``env`` was made) and those whose episode is kept for a video
    (``keep_frames``: positions in ``episodes``). An episode ends at success or ``max_steps``; its outcome
    does not depend on the episodes beside it (hard resets, a fixed model batch)."""
    from forgevla_cli.sim.batch import Row, act_many
    from forgevla_cli.sim.rollout import checked_chunk

    started = time.perf_counter()
    dim = policy_state_dim(policy)
    n = len(episodes)
    frames: dict[int, list[npt.NDArray[np.uint8]]] = {i: [] for i in keep_frames if 0 <= i < n}
    try:
        current = {i: env.reset(task.index, k, slot=i) for i, (task, k) in enumerate(episodes)}
        queue: dict[int, list[npt.NDArray[np.float32]]] = {i: [] for i in range(n)}
        previous: dict[int, npt.NDArray[np.float32] | None] = dict.fromkeys(range(n))
        length = dict.fromkeys(range(n), 0)
        ended: dict[int, float] = {}
        running = [i for i in range(n) if not current[i].success and max_steps > 0]
        ended.update({i: time.perf_counter() for i in range(n) if i not in running})
        while running:
            need = [i for i in running if not queue[i]]
            if need:
                rows = []
                for i in need:
                    if not current[i].images:
                        raise WorkerCrashed("libero worker: no frame where the policy needed one")
                    state = current[i].policy_state(dim)
                    rows.append(Row(episodes[i][0].instruction, current[i].images, state, previous[i]))
                    previous[i] = state
                with np.errstate(over="ignore", invalid="ignore"):  # an overflow is refused by name below
                    chunks = act_many(policy, rows)
                for i, chunk in zip(need, chunks, strict=True):
                    queue[i] = list(checked_chunk(chunk, 7, length[i]))
            for i in running:
                if i in frames and CAMERAS[0] in current[i].images:
                    frames[i].append(current[i].images[CAMERAS[0]])
            actions = {i: queue[i].pop(0) for i in running}
            render = {i: i in frames or not queue[i] for i in running}
            current.update(env.step_many(actions, render))
            still = []
            for i in running:
                length[i] += 1
                if current[i].success or length[i] >= max_steps:
                    ended[i] = time.perf_counter()
                else:
                    still.append(i)
            running = still
    except WorkerCrashed:
        env.task = None
        raise
    return [
        LiberoEpisode(
            task.index,
            k,
            current[i].success,
            length[i],
            ended[i] - started,
            frames.get(i, []),
            current[i].state,
        )
        for i, (task, k) in enumerate(episodes)
    ]
