"""``forgevla evaluate``: roll out a checkpoint's policy (or the scripted experts) and score it.

Only the policy's own outcomes are scored: a simulator, worker or action failure stops the evaluation
with a :class:`~forgevla_cli.errors.SimulatorError` and no report (a lost episode counted as a failure
would publish a wrong success rate). A worker that died or hung after its start is restarted and its
episode rerun from its seed, at most :data:`RESTARTS` times in a run, each restart in the report."""

from __future__ import annotations

import contextlib
import time
import traceback
from collections.abc import Callable, Generator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from forgevla_cli.errors import SimulatorError, UsageError
from forgevla_cli.sim.metrics import pass_at_k

EVAL_SEED_BASE = 1_000_000_000  # evaluation seeds never coincide with `simulate` seeds
SEED_STRIDE = 1_000_003
EXPERT = "expert"
RESTARTS = 2
"""Worker restarts allowed in one evaluation (a worker killed or hung mid-episode; one that cannot start
or breaks the protocol is never restarted). More means the machine or the simulator is not sound: the
run stops rather than score what is left."""


MAX_ENVS_PER_WORKER = 16


@dataclass(frozen=True)
class EvalOptions:
    """What to roll out. LIBERO suites only: ``init_states`` (episode j of each task starts from
    ``init_states[j]``; None: init states 0, 1, ... as LeRobot's evaluation, its headline 0-9 at 10
    episodes per task); ``hard_reset`` (a fresh simulation per episode, LeRobot's protocol; False:
    soft resets, faster, an episode may inherit solver state from the one before); ``envs_per_worker``
    (environments each worker steps side by side, one batched policy call; outcomes do not depend on
    it); ``camera_size`` (frames rendered at this size; None: the checkpoint's input size).
    ``max_steps``: an episode's step limit below the task's horizon (None: the horizon)."""

    suite: str
    tasks: tuple[int, ...]
    episodes_per_task: int
    seed: int = 0
    ks: tuple[int, ...] = (1, 3, 5)
    video_dir: Path | None = None
    render_quality: str = "fast"
    restarts: int = RESTARTS
    init_states: tuple[int, ...] | None = None
    hard_reset: bool = True
    envs_per_worker: int = 4
    camera_size: int | None = None
    max_steps: int | None = None


@dataclass
class RolloutOutcome:
    task: int
    episode: int
    seed: int
    success: bool
    length: int
    wall_s: float
    video: str | None = None
    restarts: list[str] = field(default_factory=list)  # why its worker was restarted and it was rerun
    final_state: tuple[float, ...] | None = None  # LIBERO: the 8-D state at its end (outcomes compared exactly)


def episode_label(options: EvalOptions, task: int, j: int) -> str:
    """How errors and restarts name an episode: task, episode and its seed (LIBERO: its init state)."""
    from forgevla_cli.sim.suites import get_suite

    if get_suite(options.suite).backend == "libero":
        return f"task {task} episode {j} (init state {init_state_of(options, j)})"
    return f"task {task} episode {j} (seed {episode_seed(options, task, j)})"


def init_state_of(options: EvalOptions, j: int) -> int:
    """The LIBERO init state episode j of a task starts from: ``init_states[j]``, else j (mod the task's
    50, as LeRobot's evaluation wraps)."""
    from forgevla_cli.sim.libero.tasks import INIT_STATES

    return options.init_states[j] if options.init_states is not None else j % INIT_STATES


def check_options(options: EvalOptions) -> None:
    """Refuse options that do not fit the suite or each other (one line each)."""
    from forgevla_cli.sim.libero.tasks import INIT_STATES
    from forgevla_cli.sim.suites import get_suite

    libero = get_suite(options.suite).backend == "libero"
    if options.restarts < 0:
        raise UsageError(f"restarts {options.restarts}: at least 0")
    if options.init_states is not None:
        if not libero:
            raise UsageError(f"init states are LIBERO's; suite {options.suite} seeds its episodes (--seed)")
        states = options.init_states
        if not states or any(isinstance(k, bool) or not isinstance(k, int) or not 0 <= k < INIT_STATES for k in states):
            raise UsageError(f"init states {list(states)!r}: each in 0-{INIT_STATES - 1}")
        if len(set(states)) != len(states):
            raise UsageError(f"init states {list(states)!r}: one is named twice")
        if len(states) != options.episodes_per_task:
            raise UsageError(
                f"{len(states)} init states for {options.episodes_per_task} episodes per task: one episode per "
                "init state (leave the episode count out, or give as many)"
            )
    if not 1 <= options.envs_per_worker <= MAX_ENVS_PER_WORKER:
        raise UsageError(f"envs per worker {options.envs_per_worker}: 1-{MAX_ENVS_PER_WORKER}")
    if options.camera_size is not None and not 16 <= options.camera_size <= 480:
        raise UsageError(f"camera size {options.camera_size}: 16-480 pixels")
    if options.max_steps is not None and options.max_steps < 1:
        raise UsageError(f"max steps {options.max_steps}: at least 1")


def _budget_note(budget: int) -> str:
    return "no worker restart allowed" if budget <= 0 else f"worker restarts used up: {budget} allowed in a run"


def episode_seed(options: EvalOptions, task: int, j: int) -> int:
    return EVAL_SEED_BASE + options.seed * SEED_STRIDE + task * 10_000 + j


def check_policy_source(source: str, suite_name: str) -> None:
    """Fail before any rollout when the checkpoint cannot drive this suite."""
    from forgevla_cli.federated.checkpoint import load_checkpoint
    from forgevla_cli.models.policy import policy_cameras
    from forgevla_cli.sim.suites import get_suite

    suite = get_suite(suite_name)
    if suite.backend == "libero":
        from forgevla_cli.sim.libero.client import CAMERAS, libero_python

        libero_python()
        if source == EXPERT:
            return
        from forgevla_cli.sim.libero.client import STATE_LAYOUTS

        path = Path(source)
        cfg = load_checkpoint(path).config
        wants = (int(cfg.get("action_dim", -1)), int(cfg.get("state_dim", -1)))
        cams = policy_cameras(cfg)
        dims = sorted({len(v) for v in STATE_LAYOUTS.values()})
        if wants[0] != suite.action_dim or wants[1] not in dims or not set(cams) <= set(CAMERAS):
            raise UsageError(
                f"{path}: the checkpoint ({wants[0]}-D actions, {wants[1]}-D state, cameras {', '.join(cams)}) was "
                f"not trained on {suite.name}'s logs ({suite.action_dim}-D, a "
                f"{' or '.join(f'{d}-D' for d in dims)} state, cameras of {', '.join(CAMERAS)})"
            )
        return
    if source == EXPERT:
        from forgevla_cli.sim.experts import expert_for

        expert_for(suite.name)
        return
    path = Path(source)
    ckpt = load_checkpoint(path)
    dim = int(ckpt.config.get("action_dim", -1))
    if dim != suite.action_dim:
        raise UsageError(
            f"{path}: the checkpoint's action space ({dim}-D) is not suite {suite.name}'s ({suite.action_dim}-D)"
        )
    cams = policy_cameras(ckpt.config)
    if len(cams) > 1:  # one camera is the suite's under any name; several are looked up by name
        raise UsageError(f"{path}: the checkpoint sees cameras {', '.join(cams)}; suite {suite.name} renders one")


_CACHE: dict[str, Any] = {}
"""A worker's policy and simulator, reused across its episodes; each keyed by what it was built for, so
that one process evaluating several checkpoints or suites in turn never reuses the wrong one."""


def _file_key(source: str) -> tuple[str, int, int]:
    st = Path(source).stat()
    return (str(Path(source).resolve()), st.st_size, st.st_mtime_ns)


def _policy(source: str, suite_name: str) -> Any:
    if source == EXPERT:
        from forgevla_cli.sim.experts import expert_for

        return expert_for(suite_name, noise=0.0)
    key = _file_key(source)
    if _CACHE.get("policy_key") != key:
        import torch

        from forgevla_cli.federated.checkpoint import load_checkpoint
        from forgevla_cli.models.policy import CheckpointPolicy

        torch.set_num_threads(1)
        _CACHE["policy"] = CheckpointPolicy(load_checkpoint(Path(source)))
        _CACHE["policy_key"] = key
    return _CACHE["policy"]


def _rollout(source: str, options: EvalOptions, task_index: int, j: int) -> RolloutOutcome:
    """One evaluation episode (in a worker); a simulator crash or a non-finite action stops the
    evaluation (in-process, the simulator is deterministic: a rerun would fail the same way)."""
    from forgevla_cli.sim.rollout import ActionError, raise_interrupt, run_episode
    from forgevla_cli.sim.suites import get_suite

    suite = get_suite(options.suite)
    task = suite.task(task_index)
    if suite.backend == "libero":
        return _libero_group(source, options, task_index, (j,))[0]
    seed = episode_seed(options, task_index, j)
    video = options.video_dir is not None and j == 0
    try:
        env_key = (suite.name, options.render_quality)
        if _CACHE.get("env_key") != env_key:
            _CACHE["env"] = suite.make_env(fast_render=options.render_quality != "high")
            _CACHE["env_key"] = env_key
        result = run_episode(
            _CACHE["env"],
            suite,
            task,
            seed,
            _policy(source, suite.name),
            record_every=1 if video else None,
            keep_frames=video,
        )
        outcome = RolloutOutcome(task_index, j, seed, result.success, result.length, result.wall_s)
        if video and options.video_dir is not None:
            outcome.video = str(
                write_video(options.video_dir / f"task_{task_index:02d}.mp4", result.frames, suite.control_hz)
            )
        return outcome
    except ActionError as err:
        raise SimulatorError(f"{source}: {episode_label(options, task_index, j)}: {err}") from None
    except SimulatorError as err:
        _CACHE.pop("env_key", None)  # rebuild the simulator for the next evaluation in this process
        raise SimulatorError(f"{suite.name}: {episode_label(options, task_index, j)}: {err}") from None
    except UsageError:
        raise
    except Exception as err:
        _CACHE.pop("env_key", None)
        raise_interrupt(err)
        line = traceback.format_exc(limit=-1).strip().splitlines()[-1]
        raise SimulatorError(
            f"{suite.name}: {episode_label(options, task_index, j)}: the simulator failed: "
            f"{type(err).__name__}: {err} ({line})"
        ) from err


def _libero_env(options: EvalOptions, cameras: tuple[str, ...], size: int) -> Any:
    """This process's LIBERO worker, made afresh when what it renders or how it resets changes."""
    from forgevla_cli.sim.libero.client import LiberoEnv

    fast = options.render_quality != "high"
    key = (cameras, fast, options.hard_reset, size)
    held = _CACHE.get("libero")
    if held is None or _CACHE.get("libero_key") != key:
        if held is not None:
            _CACHE.pop("libero").close()
        _CACHE["libero"] = LiberoEnv(camera_size=size, cameras=cameras, fast_render=fast, hard_reset=options.hard_reset)
        _CACHE["libero_key"] = key
    return _CACHE["libero"]


def _libero_group(source: str, options: EvalOptions, task_index: int, js: tuple[int, ...]) -> list[RolloutOutcome]:
    """Episodes ``js`` of a task by LeRobot's protocol, side by side in one worker (one environment each):
    episode j starts from its init state (:func:`init_state_of`), its "seed". A checkpoint's environments
    render only its cameras, at its input size, only when it looks. A worker that died or hung mid-episode
    is restarted and the episodes rerun from their init states (within the run's budget); any other
    failure stops the run."""
    from forgevla_cli.sim.libero.client import CAMERAS, HORIZON, run_expert_episode, run_policy_episodes
    from forgevla_cli.sim.remote import WorkerCrashed
    from forgevla_cli.sim.rollout import ActionError
    from forgevla_cli.sim.suites import get_suite

    cameras: tuple[str, ...]
    if source == EXPERT:  # both cameras (for a video, as LIBERO's demos hold them); no frame otherwise
        cameras, size = CAMERAS, options.camera_size or 128
    else:
        policy = _policy(source, options.suite)
        cameras = tuple(c for c in CAMERAS if c in policy.cameras)
        size = options.camera_size or int(policy.size[0])
    env = _libero_env(options, cameras, size)
    task = get_suite(options.suite).task(task_index)
    limit = min(task.horizon, options.max_steps or HORIZON)
    video = frozenset(i for i, j in enumerate(js) if j == 0 and options.video_dir is not None)
    where = episode_label(options, task_index, js[0])
    restarts: list[str] = []
    while True:
        try:
            if source == EXPERT:
                eps = [
                    run_expert_episode(env, task_index, init_state_of(options, j), keep_frames=bool(video)) for j in js
                ]
            else:
                todo = [(task, init_state_of(options, j)) for j in js]
                eps = run_policy_episodes(env, todo, _policy(source, options.suite), keep_frames=video, max_steps=limit)
            break
        except ActionError as err:
            raise SimulatorError(f"{source}: {where}: {err}") from None
        except WorkerCrashed as err:
            used = _CACHE.get("restarts_used", 0)
            if not err.restartable:
                raise SimulatorError(f"{where}: {err}") from None
            if used >= options.restarts:
                raise SimulatorError(f"{where}: {err} ({_budget_note(options.restarts)})") from None
            _CACHE["restarts_used"] = used + 1
            restarts.append(str(err))  # the worker is gone: the rerun starts a new one
        except SimulatorError as err:
            raise SimulatorError(f"{where}: {err}") from None
    outcomes = []
    for n, (j, ep) in enumerate(zip(js, eps, strict=True)):
        outcome = RolloutOutcome(
            task_index, j, ep.init_state, ep.success, ep.length, ep.wall_s, restarts=restarts if n == 0 else []
        )
        if ep.final_state is not None:
            outcome.final_state = tuple(float(x) for x in ep.final_state)
        if n in video and options.video_dir is not None and ep.frames:
            outcome.video = str(write_video(options.video_dir / f"task_{task_index:02d}.mp4", ep.frames, 20))
        outcomes.append(outcome)
    return outcomes


def _rollout_group(source: str, options: EvalOptions, task_index: int, js: tuple[int, ...]) -> list[RolloutOutcome]:
    """One job of a worker: episodes ``js`` of a task (LIBERO: side by side; else one after the other)."""
    from forgevla_cli.sim.suites import get_suite

    if get_suite(options.suite).backend == "libero":
        return _libero_group(source, options, task_index, js)
    return [_rollout(source, options, task_index, j) for j in js]


def episode_groups(source: str, options: EvalOptions) -> list[tuple[int, tuple[int, ...]]]:
    """(task, episodes) per job: a checkpoint's LIBERO episodes ``envs_per_worker`` at a time, each task's
    own (an environment holds one task's scene); anything else one episode a job."""
    from forgevla_cli.sim.suites import get_suite

    size = options.envs_per_worker if get_suite(options.suite).backend == "libero" and source != EXPERT else 1
    n = options.episodes_per_task
    return [(t, tuple(range(lo, min(lo + size, n)))) for t in options.tasks for lo in range(0, n, size)]


def write_video(path: Path, frames: list[np.ndarray], fps: int) -> Path:
    """An MP4 of RGB frames (OpenCV's own encoder, no external tools)."""
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    if not frames:
        raise UsageError("no frames to write")
    h, w = frames[0].shape[:2]
    tmp = path.with_name(f".{path.name}.tmp.mp4")
    writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter.fourcc(*"mp4v"), float(fps), (w, h))
    if not writer.isOpened():
        raise UsageError(f"{path}: this OpenCV build cannot write MP4")
    for frame in frames:
        writer.write(np.ascontiguousarray(frame[..., ::-1]))
    writer.release()
    tmp.replace(path)
    return path


def episode_timeout(options: EvalOptions) -> float:
    """The backstop on one job in a worker process (its episodes side by side are stepped in turn), over
    the run's longest horizon and restarts."""
    from forgevla_cli.sim.suites import get_suite
    from forgevla_cli.sim.workers import episode_limit

    suite = get_suite(options.suite)
    side_by_side = options.envs_per_worker if suite.backend == "libero" else 1
    horizon = max(suite.task(t).horizon for t in options.tasks)
    return episode_limit(horizon * max(side_by_side, 1), 1 + max(options.restarts, 0))


def summarize(
    options: EvalOptions,
    outcomes: list[RolloutOutcome],
    instructions: dict[int, str],
    wall_s: float,
    policy: str,
    restarts: list[dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """The eval report: per task and overall success rate and Pass@K, episode lengths, wall time, and
    the worker restarts it took (each with its episode and why)."""
    n = options.episodes_per_task
    ks = [k for k in options.ks if k <= n]
    per_task: list[dict[str, Any]] = []
    for t in options.tasks:
        mine = [o for o in outcomes if o.task == t]
        c = sum(o.success for o in mine)
        lengths = [o.length for o in mine]
        per_task.append(
            {
                "task": t,
                "instruction": instructions[t],
                "episodes": len(mine),
                "successes": c,
                "success_rate": c / len(mine) if mine else 0.0,
                "pass_at_k": {str(k): pass_at_k(len(mine), c, k) for k in ks if k <= len(mine)},
                "mean_length": float(np.mean(lengths)) if lengths else 0.0,
                "lengths": lengths,
                **({"video": next(o.video for o in mine if o.video)} if any(o.video for o in mine) else {}),
            }
        )
    steps = sum(o.length for o in outcomes)
    from forgevla_cli.sim.suites import get_suite

    protocol: dict[str, Any] = {}
    if get_suite(options.suite).backend == "libero":  # what makes the figure comparable with another
        protocol = {"init_states": [init_state_of(options, j) for j in range(n)], "hard_reset": options.hard_reset}
    return {
        "policy": policy,
        "suite": options.suite,
        "seed": options.seed,
        "episodes_per_task": n,
        **protocol,
        "success_rate": float(np.mean([p["success_rate"] for p in per_task])) if per_task else 0.0,
        "pass_at_k": {str(k): float(np.mean([p["pass_at_k"][str(k)] for p in per_task])) for k in ks},
        "episodes": len(outcomes),
        "restarts": list(restarts or []),
        "restart_budget": options.restarts,
        "steps": steps,
        "wall_s": round(wall_s, 3),
        "steps_per_s": round(steps / wall_s, 2) if wall_s else None,
        "per_task": per_task,
    }


def evaluate(
    source: str,
    options: EvalOptions,
    workers: int = 1,
    on_episode: Callable[[RolloutOutcome], None] | None = None,
    on_restart: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Roll out ``source`` (a checkpoint path or ``expert``) on the chosen tasks and summarise; a
    :class:`~forgevla_cli.errors.SimulatorError` when an episode is lost beyond the restart budget."""
    from forgevla_cli.sim.suites import get_suite
    from forgevla_cli.sim.workers import run_ordered

    suite = get_suite(options.suite)
    instructions = {t: suite.task(t).instruction for t in options.tasks}
    check_options(options)
    check_policy_source(source, suite.name)
    started = time.perf_counter()
    jobs = [(source, options, t, js) for t, js in episode_groups(source, options)]
    outcomes = []
    restarts: list[dict[str, Any]] = []

    def restarted(task: int, episode: int, reason: str) -> None:
        if len(restarts) >= options.restarts:
            where = episode_label(options, task, episode)
            raise SimulatorError(f"{where}: {reason} ({_budget_note(options.restarts)})")
        restarts.append({"task": task, "episode": episode, "reason": reason})
        if on_restart:
            on_restart(f"{episode_label(options, task, episode)}: {reason}; restarted, the episode runs again")

    def lost(index: int, reason: str) -> None:  # a worker process of the pool died or hung
        restarted(jobs[index][2], jobs[index][3][0], reason)

    _CACHE["restarts_used"] = 0
    runs: Generator[list[RolloutOutcome], None, None] = run_ordered(
        _rollout_group, jobs, workers, timeout=episode_timeout(options), on_lost=lost
    )
    try:
        with contextlib.closing(runs):
            for group in runs:
                for outcome in group:
                    for reason in outcome.restarts:
                        restarted(outcome.task, outcome.episode, reason)
                    outcomes.append(outcome)
                    if on_episode:
                        on_episode(outcome)
    finally:
        lib = _CACHE.pop("libero", None)
        if lib is not None:
            lib.close()
    return summarize(options, outcomes, instructions, time.perf_counter() - started, source, restarts)


def evaluate_offline(checkpoint: Path, triplets: Path) -> dict[str, Any]:
    """Action error (MSE and L1 per dimension) of a checkpoint's policy on held-out triplets."""
    from forgevla_cli.dataset import open_dataset
    from forgevla_cli.federated.checkpoint import load_checkpoint
    from forgevla_cli.models.inputs import decode_frame
    from forgevla_cli.models.policy import CheckpointPolicy

    policy = CheckpointPolicy(load_checkpoint(checkpoint))
    ds = open_dataset(triplets)
    missing = [c for c in policy.cameras if c not in ds.cameras]
    if missing:
        raise UsageError(f"{triplets}: has no camera {missing[0]!r}, which the policy sees")
    sq: list[np.ndarray] = []
    ab: list[np.ndarray] = []
    skipped = 0
    for ep in ds.episodes():
        if ep.task is None or ep.task not in policy.instructions or ep.states is None:
            skipped += 1
            continue
        policy.instruction = ep.task
        frames = [ep.encoded_images[c] for c in policy.cameras]
        for t in range(len(ep)):
            images = np.stack([decode_frame(f[t], policy.size) for f in frames])
            chunk = policy.predict(images, ep.states[t], ep.states[max(t - policy.execute, 0)])
            target = ep.actions[t : t + len(chunk)]
            err = chunk[: len(target)] - target
            sq.append(err**2)
            ab.append(np.abs(err))
    if not sq:
        raise UsageError(f"{triplets}: no episode with a task the checkpoint knows (and states)")
    mse = np.concatenate(sq).mean(axis=0)
    l1 = np.concatenate(ab).mean(axis=0)
    return {
        "checkpoint": str(checkpoint),
        "triplets": str(triplets),
        "predictions": int(sum(len(s) for s in sq)),
        "episodes_skipped": skipped,
        "mse": float(mse.mean()),
        "l1": float(l1.mean()),
        "mse_per_dim": mse.tolist(),
        "l1_per_dim": l1.tolist(),
    }
