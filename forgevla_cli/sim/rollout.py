"""Roll out a policy in a suite's environment, rendering only the frames that are used."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from forgevla_cli.errors import SimulatorError
from forgevla_cli.sim.render import render_rgb
from forgevla_cli.sim.suites import Suite, Task

ARM_JOINTS = 7
STATE_NAMES = (
    [f"joint{i}" for i in range(1, ARM_JOINTS + 1)]
    + ["finger_left", "finger_right"]
    + ["eef_x", "eef_y", "eef_z", "eef_qx", "eef_qy", "eef_qz", "eef_qw"]
)
"""The proprioceptive state: what ``/joint_states:position`` + ``/eef_pose`` give after ingest."""

FloatArray = npt.NDArray[np.float32]


@dataclass
class Observation:
    """What a policy sees at a step: a frame (when rendered), proprioception, optionally object state."""

    step: int
    images: dict[str, npt.NDArray[np.uint8]]
    state: FloatArray
    object_state: FloatArray | None = None


class Policy(Protocol):
    """A controller for rollouts: it returns a chunk of actions per frame it is given."""

    needs_object_state: bool
    needs_images: bool

    def reset(self, task: Task, rng: np.random.Generator) -> None: ...

    def act(self, obs: Observation) -> npt.NDArray[np.float32]:
        """A (k x action_dim) chunk, k >= 1; the next frame is rendered once the chunk is used up."""
        ...


@dataclass
class StepLog:
    """One control step as a robot would log it."""

    t_ns: int
    action: FloatArray
    joint_pos: FloatArray
    joint_vel: FloatArray
    eef_pos: FloatArray
    eef_quat: FloatArray  # x, y, z, w
    object_state: FloatArray | None
    frame: npt.NDArray[np.uint8] | None = None  # the suite's camera
    more_frames: dict[str, npt.NDArray[np.uint8]] = field(default_factory=dict)  # other cameras, by name
    state: FloatArray | None = None  # a suite's own state vector (LIBERO: LeRobot's 8-D), logged on /eef_state


@dataclass
class EpisodeResult:
    task: int
    seed: int
    success: bool
    length: int
    wall_s: float
    steps: list[StepLog] = field(default_factory=list)
    error: str | None = None
    frames: list[npt.NDArray[np.uint8]] = field(default_factory=list)  # for videos
    sim_states: list[npt.NDArray[np.float64]] = field(default_factory=list)  # LIBERO's ``states`` per step


class ActionError(SimulatorError):
    """A policy's actions that must not reach the simulator: not numbers, not ``k x action_dim``, or
    holding NaN or infinity (MuJoCo would warn, reset its state and go on)."""


def raise_interrupt(err: BaseException) -> None:
    """Raise the Ctrl-C (or SIGTERM) that ``err`` stands for, if any: one that lands in numba-compiled
    code (robosuite's controllers) comes out as a SystemError caused by the KeyboardInterrupt, which
    must stop the run as an interruption, never count as a simulator failure."""
    seen: set[int] = set()
    cause: BaseException | None = err
    while cause is not None and id(cause) not in seen:
        if isinstance(cause, KeyboardInterrupt):
            raise cause
        seen.add(id(cause))
        cause = cause.__cause__ or cause.__context__


def checked_chunk(chunk: Any, action_dim: int, step: int) -> FloatArray:
    """The policy's chunk as ``k x action_dim`` float32, or :class:`ActionError` naming the step whose
    action is not finite (a finite value out of [-1, 1] is clipped by the caller, as before)."""
    try:
        with np.errstate(over="ignore", invalid="ignore"):  # a float64 beyond float32 is infinity, refused below
            a = np.asarray(chunk, dtype=np.float32)
    except (TypeError, ValueError) as err:
        raise ActionError(f"step {step}: the policy's actions are not numbers ({err})") from None
    if a.size == 0 or a.ndim > 2 or a.size % action_dim or (a.ndim == 2 and a.shape[1] != action_dim):
        raise ActionError(f"step {step}: the policy returned actions of shape {a.shape}, not k x {action_dim}")
    a = a.reshape(-1, action_dim)
    bad = np.flatnonzero(~np.isfinite(a).all(axis=1))
    if bad.size:
        row = int(bad[0])
        values = ", ".join(f"{x:.4g}" for x in a[row])
        raise ActionError(
            f"step {step + row}: the policy's action holds NaN or infinity ([{values}]); stopped before the simulator"
        )
    return a


def proprio(env: Any) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Arm + finger joint positions and velocities, end-effector position and quaternion (x, y, z, w)."""
    robot = env.robots[0]
    qpos = env.sim.data.qpos
    qvel = env.sim.data.qvel
    arm = robot._ref_joint_pos_indexes
    arm_vel = robot._ref_joint_vel_indexes
    grip = robot._ref_gripper_joint_pos_indexes["right"]
    grip_vel = robot._ref_gripper_joint_vel_indexes["right"]
    pos = np.concatenate([qpos[arm], qpos[grip]]).astype(np.float32)
    vel = np.concatenate([qvel[arm_vel], qvel[grip_vel]]).astype(np.float32)
    site = robot.eef_site_id["right"]
    eef = np.array(env.sim.data.site_xpos[site], dtype=np.float32)
    mat = np.array(env.sim.data.site_xmat[site]).reshape(3, 3)
    quat = _mat_to_quat_xyzw(mat).astype(np.float32)
    return pos, vel, eef, quat


def _mat_to_quat_xyzw(m: np.ndarray) -> np.ndarray:
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, m.ravel())
    return np.array([q[1], q[2], q[3], q[0]])


def run_episode(
    env: Any,
    suite: Suite,
    task: Task,
    seed: int,
    policy: Policy,
    *,
    record_every: int | None = None,
    keep_frames: bool = False,
    start_ns: int = 0,
    object_state: bool = False,
    stop_on_success: bool = True,
) -> EpisodeResult:
    """One seeded episode. Renders a frame only when the policy needs one (it uses images and its chunk
    is used up) or when recording (every ``record_every`` control steps); records :class:`StepLog`
    entries when recording."""
    from forgevla_cli.sim.backend import route_mujoco_warnings

    warnings = route_mujoco_warnings()
    started = time.perf_counter()
    rng = np.random.default_rng(seed)
    env.rng = np.random.default_rng(seed)
    env.set_task(task.goal)
    env.reset()
    warnings.take()  # those of an earlier episode or the reset were printed; the steps' are checked
    policy.reset(task, rng)
    queue: list[FloatArray] = []
    steps: list[StepLog] = []
    frames: list[npt.NDArray[np.uint8]] = []
    size = suite.image_size
    period = 1_000_000_000 // suite.control_hz
    success = False
    length = 0
    for step in range(task.horizon):
        frame = None
        need_policy = not queue
        need_policy_frame = need_policy and policy.needs_images
        need_record_frame = record_every is not None and step % record_every == 0
        if need_policy_frame or need_record_frame:
            frame = render_rgb(env.sim, suite.camera, size, size)
            if keep_frames:
                frames.append(frame)
        pos, vel, eef, quat = proprio(env)
        objects = (
            env.object_positions().astype(np.float32).ravel() if (object_state or policy.needs_object_state) else None
        )
        if need_policy:
            obs = Observation(
                step, {suite.camera: frame} if frame is not None else {}, np.concatenate([pos, eef, quat]), objects
            )
            with np.errstate(over="ignore", invalid="ignore"):  # an overflow is refused by name just below
                chunk = policy.act(obs)
            queue = list(checked_chunk(chunk, suite.action_dim, step))
        action = np.clip(queue.pop(0), -1.0, 1.0)
        if record_every is not None:
            steps.append(
                StepLog(
                    start_ns + step * period,
                    action,
                    pos,
                    vel,
                    eef,
                    quat,
                    objects if object_state else None,
                    frame if need_record_frame else None,
                )
            )
        env.step(action)
        seen = warnings.take()
        if seen:
            raise SimulatorError(f"step {step}: MuJoCo: {seen[0]} (the simulation is not trusted past it)")
        length = step + 1
        if env._check_success():
            success = True
            if stop_on_success:
                break
    return EpisodeResult(task.index, seed, success, length, time.perf_counter() - started, steps, None, frames)
