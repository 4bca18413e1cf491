"""``forgevla simulate``: expert rollouts written as real robot logs (or a ready annotated dataset)."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from forgevla_cli.errors import ForgevlaError, UsageError
from forgevla_cli.fsutil import atomic_write_json
from forgevla_cli.logs.episode import ExtractOptions

BASE_NS = 1_767_225_600_000_000_000  # 2026-01-01: episode k starts k * 100 s later
EPISODE_SPACING_NS = 100 * 1_000_000_000
SEED_STRIDE = 1_000_003


@dataclass(frozen=True)
class SimulateOptions:
    suite: str
    tasks: tuple[int, ...]
    episodes: int
    out: Path
    fmt: str = "ros2-mcap"
    seed: int = 0
    noise: float = 0.05
    annotated: bool = False
    object_state: bool = False
    render_quality: str = "fast"
    state: str | None = None  # the state layout of an annotated dataset (None: the suite's default)


@dataclass
class EpisodeOutcome:
    index: int
    task: int
    instruction: str
    seed: int
    log: str
    status: str  # "ok", "skipped" or "failed"
    success: bool = False
    length: int = 0
    error: str | None = None


@dataclass
class SimulateReport:
    out: str
    suite: str
    episodes: list[EpisodeOutcome] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        done = [e for e in self.episodes if e.status == "ok"]
        return {
            "out": self.out,
            "suite": self.suite,
            "episodes_written": len(done),
            "episodes_skipped": sum(e.status == "skipped" for e in self.episodes),
            "episodes_failed": sum(e.status == "failed" for e in self.episodes),
            "expert_success_rate": (sum(e.success for e in done) / len(done)) if done else None,
            "steps": sum(e.length for e in done),
            "episodes": [e.__dict__ for e in self.episodes],
        }


def sim_ingest_options(suite_name: str, state: str | None = None) -> ExtractOptions:
    """How forgevla's simulated logs map onto episodes: every control step a sample, the state of the
    layout ``state`` (None: the suite's default; LIBERO's is LeRobot's 8-D state)."""
    from forgevla_cli.sim.record import TOPICS, camera_topic
    from forgevla_cli.sim.suites import get_suite

    suite = get_suite(suite_name)
    extra = tuple(f"{TOPICS['camera'].format(camera=c)}:{c}" for c in suite.extra_cameras)
    return ExtractOptions(
        cameras=(f"{camera_topic(suite)}:{suite.camera}", *extra),
        actions=(TOPICS["action"],),
        states=suite.state_topics(state),
        rate=float(suite.control_hz),
    )


def plan(options: SimulateOptions) -> list[tuple[int, int, int]]:
    """(episode index, task index, seed) for every episode: tasks in turn, seeds from ``--seed``."""
    return [(k, options.tasks[k % len(options.tasks)], options.seed * SEED_STRIDE + k) for k in range(options.episodes)]


_ENV: Any = None


def _env(suite_name: str, high_quality: bool = False) -> Any:
    """This process's simulator (built on first use, kept for the following episodes)."""
    global _ENV
    if _ENV is None or getattr(_ENV, "fast_render", True) == high_quality:
        from forgevla_cli.sim.suites import get_suite

        _ENV = get_suite(suite_name).make_env(fast_render=not high_quality)
    return _ENV


_LIBERO: Any = None


def _drop_libero() -> None:
    """Close this process's LIBERO worker, if any; the next episode starts a new one."""
    global _LIBERO
    if _LIBERO is not None:
        _LIBERO.close()
        _LIBERO = None


def _libero_demo(options: SimulateOptions, index: int, task_index: int, seed: int, every: int, fmt: str) -> Any:
    """A LIBERO expert episode from a placement drawn with ``seed``, through this process's worker (both
    cameras, for logs, LIBERO's files and datasets alike)."""
    from forgevla_cli.sim.libero.client import CAMERAS, LiberoEnv, record_expert_episode

    global _LIBERO
    cameras = CAMERAS
    fast = options.render_quality != "high"
    if _LIBERO is None or _LIBERO.cameras != cameras or _LIBERO.fast_render != fast:
        if _LIBERO is not None:
            _LIBERO.close()
        _LIBERO = LiberoEnv(cameras=cameras, fast_render=fast)
    return record_expert_episode(
        _LIBERO,
        task_index,
        seed,
        record_every=every,
        start_ns=BASE_NS + index * EPISODE_SPACING_NS,
        sim_state=fmt == "hdf5",
        noise=options.noise,
    )


def _episode(options: SimulateOptions, index: int, task_index: int, seed: int, staging: Path | None) -> Any:
    """Roll out and write one episode (runs in a worker). Returns (outcome, staged episodes or None)."""
    from forgevla_cli.sim.experts import expert_for
    from forgevla_cli.sim.record import log_name, write_episode
    from forgevla_cli.sim.rollout import run_episode
    from forgevla_cli.sim.suites import get_suite

    suite = get_suite(options.suite)
    task = suite.task(task_index)
    fmt = "ros2-mcap" if options.annotated else options.fmt
    name = log_name(index, fmt)
    outcome = EpisodeOutcome(index, task.index, task.instruction, seed, name, "ok")
    try:
        every = 1 if fmt == "hdf5" else suite.control_hz // suite.camera_hz
        if suite.backend == "libero":
            result = _libero_demo(options, index, task_index, seed, every, fmt)
        else:
            result = run_episode(
                _env(options.suite, options.render_quality == "high"),
                suite,
                task,
                seed,
                expert_for(suite.name, options.noise),
                record_every=every,
                start_ns=BASE_NS + index * EPISODE_SPACING_NS,
                object_state=options.object_state,
            )
        outcome.success, outcome.length = result.success, result.length
        if suite.backend == "libero" and fmt == "hdf5":
            from forgevla_cli.sim.libero.demos import part_path, write_part

            meta = {"index": index, "task": task.index, "seed": seed, "expert_success": result.success}
            write_part(part_path(options.out, index), result, meta)
            outcome.log = f"{task.name}_demo.hdf5"
            return outcome, None
        if not options.annotated:
            write_episode(options.out / name, fmt, suite, result)
            return outcome, None
        assert staging is not None
        from forgevla_cli.dataset.writer import stage_episode
        from forgevla_cli.logs.extract import extract
        from forgevla_cli.logs.readers import LogFile

        tmp = staging / f"log-{index}"
        shutil.rmtree(tmp, ignore_errors=True)
        write_episode(tmp, fmt, suite, result)
        try:
            extracted = extract(LogFile(tmp, "ros2-mcap"), sim_ingest_options(options.suite, options.state))
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        staged = []
        for ep in extracted.episodes:
            ep.task = task.instruction
            staged.append(stage_episode(staging, ep))
        return outcome, staged
    except ForgevlaError as err:
        from forgevla_cli.sim.remote import WorkerCrashed

        if isinstance(err, WorkerCrashed) and not err.restartable:
            # a LIBERO worker that cannot start or breaks the protocol would fail every episode the same way;
            # it is not kept for a later run in this process (which may name another venv)
            _drop_libero()
            raise WorkerCrashed(f"episode {index} (task {task_index}, seed {seed}): {err}") from None
        outcome.status, outcome.error = "failed", str(err)
    except Exception as err:  # a simulator crash fails this episode, not the run
        from forgevla_cli.sim.rollout import raise_interrupt

        global _ENV
        _ENV = None
        _drop_libero()
        raise_interrupt(err)  # Ctrl-C inside the simulator's compiled code: the run stops, not the episode
        outcome.status = "failed"
        outcome.error = f"{type(err).__name__}: {err} ({traceback.format_exc(limit=-1).strip().splitlines()[-1]})"
    return outcome, None


def _source_key(options: SimulateOptions, index: int, task: int, seed: int) -> str:
    text = f"{options.suite}:{index}:{task}:{seed}:{options.noise}:{options.object_state}"
    return hashlib.sha256(text.encode()).hexdigest()


def simulate(
    options: SimulateOptions, workers: int = 1, on_episode: Callable[[EpisodeOutcome], None] | None = None
) -> SimulateReport:
    """Roll out ``options.episodes`` expert episodes; finished episodes survive Ctrl-C, a re-run resumes."""
    from forgevla_cli.sim.record import FORMATS
    from forgevla_cli.sim.suites import get_suite

    suite = get_suite(options.suite)
    if suite.backend == "libero":
        from forgevla_cli.sim.libero.client import libero_python

        libero_python()  # the one-line refusal without the LIBERO venv
        if options.noise > 1.0:
            raise UsageError(f"--noise {options.noise:g}: at most 1 on {suite.name} (actions are in [-1, 1])")
        if options.object_state:
            raise UsageError(f"{suite.name}: --obs image+object-state is for the tabletop suites")
    if options.fmt not in FORMATS:
        raise UsageError(f"unknown format {options.fmt!r} (choose from {', '.join(FORMATS)})")
    for t in options.tasks:
        suite.task(t)
    if options.episodes < 1:
        raise UsageError("--episodes must be at least 1")
    try:
        options.out.mkdir(parents=True, exist_ok=True)
        probe = options.out / f".write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as err:
        raise UsageError(f"{options.out}: cannot write here: {err.strerror or err}") from err
    report = SimulateReport(str(options.out), suite.name)
    episodes = plan(options)
    if options.annotated:
        from forgevla_cli.dataset.writer import DatasetWriter

        fingerprint = {
            "simulate": {"suite": suite.name, "noise": options.noise},
            **sim_ingest_options(suite.name, options.state).fingerprint(),
        }
        with DatasetWriter(options.out, fingerprint) as writer:
            todo = [(k, t, s) for k, t, s in episodes if not writer.has_source(_source_key(options, k, t, s))]
            skipped = {k for k, _, _ in episodes} - {k for k, _, _ in todo}
            for k, t, s in episodes:
                if k in skipped:
                    report.episodes.append(EpisodeOutcome(k, t, suite.task(t).instruction, s, "", "skipped"))
            for outcome, staged in _run(options, todo, workers, writer.staging):
                if staged is not None:
                    key = _source_key(options, outcome.index, outcome.task, outcome.seed)
                    writer.commit(f"sim:{suite.name}:{outcome.log}", key, staged)
                report.episodes.append(outcome)
                if on_episode:
                    on_episode(outcome)
        return report
    from forgevla_cli.sim.record import log_name

    if suite.backend == "libero" and options.fmt == "hdf5":
        return _simulate_libero_files(options, report, episodes, workers, on_episode)
    labels_path = options.out / "labels.json"
    labels = _read_labels(labels_path)

    def written(k: int, t: int) -> str | None:
        name = log_name(k, options.fmt)
        return name if (options.out / name).exists() and name in labels else None

    todo = _pending(report, episodes, written)
    try:
        for outcome, _ in _run(options, todo, workers, None):
            report.episodes.append(outcome)
            if outcome.status == "ok":
                labels[outcome.log] = {
                    "log": outcome.log,
                    "task": outcome.task,
                    "instruction": outcome.instruction,
                    "seed": outcome.seed,
                    "expert_success": outcome.success,
                    "length": outcome.length,
                }
            if on_episode:
                on_episode(outcome)
    finally:
        # the labels stay beside the logs, never inside them; written even when interrupted
        atomic_write_json(
            labels_path, {"suite": suite.name, "format": options.fmt, "episodes": [labels[k] for k in sorted(labels)]}
        )
    return report


def _pending(
    report: SimulateReport, episodes: list[tuple[int, int, int]], written: Callable[[int, int], str | None]
) -> list[tuple[int, int, int]]:
    """The episodes still to run; those already written (``written`` names them) go into the report as
    skipped."""
    from forgevla_cli.sim.suites import get_suite

    suite = get_suite(report.suite)
    todo = []
    for k, t, s in episodes:
        name = written(k, t)
        if name is None:
            todo.append((k, t, s))
        else:
            report.episodes.append(EpisodeOutcome(k, t, suite.task(t).instruction, s, name, "skipped"))
    return todo


def _simulate_libero_files(
    options: SimulateOptions,
    report: SimulateReport,
    episodes: list[tuple[int, int, int]],
    workers: int,
    on_episode: Callable[[EpisodeOutcome], None] | None,
) -> SimulateReport:
    """LIBERO's own layout: ``<task>_demo.hdf5`` per task, demo_N the task's N-th episode of the plan;
    finished episodes wait in ``.parts/`` and are folded into the task files at the end (also when
    interrupted); labels.json lists every demo (LIBERO's files name their task themselves)."""
    from forgevla_cli.sim.libero.demos import assemble, demo_names, file_attrs, part_path, read_part_meta, task_file
    from forgevla_cli.sim.suites import get_suite

    suite = get_suite(options.suite)
    labels_path = options.out / "labels.json"
    labels = _read_labels(labels_path)  # keyed by "<file>/demo_N"
    ordinal: dict[int, int] = {}
    counts: dict[int, int] = {}
    for k, t, _ in episodes:
        ordinal[k] = counts.get(t, 0)
        counts[t] = ordinal[k] + 1

    def key(k: int, t: int) -> str:
        return f"{suite.task(t).name}_demo.hdf5/demo_{ordinal[k]}"

    held = {t: demo_names(task_file(options.out, suite.task(t).name)) for t in options.tasks}

    def written(k: int, t: int) -> str | None:
        name = key(k, t)
        assembled = name in labels and name.split("/")[1] in held[t]
        return name if assembled or part_path(options.out, k).exists() else None

    todo = _pending(report, episodes, written)
    try:
        for outcome, _ in _run(options, todo, workers, None):
            report.episodes.append(outcome)
            if on_episode:
                on_episode(outcome)
    finally:
        by_task: dict[int, list[tuple[str, Path]]] = {}
        for k, t, _ in episodes:
            part = part_path(options.out, k)
            if part.exists():
                meta = read_part_meta(part)
                name = key(k, t)
                labels[name] = {
                    "log": name,
                    "file": name.split("/")[0],
                    "demo": name.split("/")[1],
                    "task": t,
                    "instruction": suite.task(t).instruction,
                    "seed": int(meta["seed"]),
                    "expert_success": bool(meta["expert_success"]),
                    "length": int(meta["num_samples"]),
                }
                by_task.setdefault(t, []).append((name.split("/")[1], part))
        for t, parts in sorted(by_task.items()):
            task = suite.task(t)
            assemble(task_file(options.out, task.name), parts, file_attrs(task.name, task.instruction))
        with contextlib.suppress(OSError):
            (options.out / ".parts").rmdir()  # only when empty
        atomic_write_json(
            labels_path, {"suite": suite.name, "format": "libero-hdf5", "episodes": [labels[k] for k in sorted(labels)]}
        )
    return report


def _read_labels(path: Path) -> dict[str, dict[str, Any]]:
    if not path.exists():
        return {}
    try:
        data = json.loads(path.read_text())
        return {e["log"]: e for e in data["episodes"]}
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise UsageError(f"{path}: cannot read labels: {err}") from err


def _run(
    options: SimulateOptions, todo: list[tuple[int, int, int]], workers: int, staging: Path | None
) -> Iterator[tuple[EpisodeOutcome, Any]]:
    """Episodes in order, inline or in worker processes (each builds its environment once). A LIBERO
    worker builds a new simulation for each task (~6 s): its episodes go task by task."""
    from forgevla_cli.sim.suites import get_suite
    from forgevla_cli.sim.workers import episode_limit, run_ordered

    suite = get_suite(options.suite)
    if suite.backend == "libero":
        todo = sorted(todo, key=lambda e: (e[1], e[0]))
    # a worker process that dies or hangs stops the run (finished episodes are kept; a re-run resumes)
    limit = episode_limit(max(t.horizon for t in suite.tasks))
    return run_ordered(_episode, [(options, k, t, s, staging) for k, t, s in todo], workers, timeout=limit)
