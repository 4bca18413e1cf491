"""``forgevla ingest``: every log under the inputs -> one episodes dataset, in parallel, resumable."""

from __future__ import annotations

import gc
import multiprocessing
import time
import traceback
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from forgevla_cli.dataset.reader import Dataset
from forgevla_cli.dataset.verify import episode_sha256
from forgevla_cli.dataset.writer import DatasetWriter, StagedEpisode, stage_episode, stage_existing
from forgevla_cli.errors import EXIT_FAILURE, ForgevlaError, UsageError, os_error_line
from forgevla_cli.fsutil import check_output_paths, hash_files
from forgevla_cli.logs.episode import ExtractOptions, ExtractResult
from forgevla_cli.logs.extract import extract
from forgevla_cli.logs.readers import LogFile, discover

GROUP_COMMIT_S = 0.5
"""Small logs finished within this many seconds are committed with one manifest write."""


@dataclass
class FileOutcome:
    """What happened to one input log."""

    path: str
    status: str  # "ok", "skipped" (already ingested) or "failed"
    episodes: int = 0
    samples: int = 0
    dropped: dict[str, int] = field(default_factory=dict)
    error: str | None = None
    error_code: int = 0
    warnings: list[str] = field(default_factory=list)


@dataclass
class IngestReport:
    """The summary printed at the end of ``forgevla ingest`` (and its ``--json``)."""

    out: str
    files: list[FileOutcome] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def failed(self) -> list[FileOutcome]:
        return [f for f in self.files if f.status == "failed"]

    def to_dict(self) -> dict[str, Any]:
        dropped: Counter[str] = Counter()
        for f in self.files:
            dropped.update(f.dropped)
        return {
            "out": self.out,
            "files_ok": sum(f.status == "ok" for f in self.files),
            "files_skipped": sum(f.status == "skipped" for f in self.files),
            "files_failed": len(self.failed),
            "episodes": sum(f.episodes for f in self.files),
            "samples": sum(f.samples for f in self.files),
            "samples_dropped": sum(dropped.values()),
            "dropped_by_reason": dict(sorted(dropped.items())),
            "notes": self.notes,
            "files": [f.__dict__ for f in self.files],
        }


def source_sha256(log: LogFile) -> str:
    """Checksum of a log's bytes (all files of a ROS2 bag folder, in name order)."""
    return hash_files(list(log.files))


_KNOWN: frozenset[str] = frozenset()


def _init_worker(known: frozenset[str]) -> None:
    global _KNOWN
    _KNOWN = known


@dataclass
class Extracted:
    """A worker's answer: episodes staged on disk (not sent through the pipe) and what to report."""

    result: ExtractResult
    staged: list[StagedEpisode]


Answer = Extracted | str | tuple[str, int]
"""A worker's answer: staged episodes, the checksum of a source already ingested, or (error, exit code)."""


def _work(log: LogFile, options: ExtractOptions, staging: Path, keep_going: bool = False) -> Answer:
    """Run in a worker: staged episodes, ``sha`` when already ingested, or ``(error, exit code)``."""
    try:
        sha = source_sha256(log)
        if sha in _KNOWN:
            return sha
        result = extract(log, options, keep_going)
        result.sha256 = sha
        staged = [stage_episode(staging, ep, f"{log.path}: episode {ep.segment or '0'}") for ep in result.episodes]
        result.episodes = []
        return Extracted(result, staged)
    except ForgevlaError as err:
        return (str(err), err.exit_code)
    except OSError as err:  # one naming its file (a full disk under the output) says which
        return (os_error_line(err) if err.filename else f"{log.path}: {err.strerror or err}", EXIT_FAILURE)
    except Exception as err:
        detail = traceback.format_exc(limit=-3).strip().splitlines()[-3:]
        return (f"{log.path}: internal error: {type(err).__name__}: {err} ({' | '.join(detail)})", EXIT_FAILURE)


def ingest(
    inputs: Sequence[Path],
    out: Path,
    options: ExtractOptions,
    workers: int = 1,
    keep_going: bool = False,
    on_file: Callable[[FileOutcome], None] | None = None,
    on_start: Callable[[int], None] | None = None,
    drop_tasks: bool = False,
) -> IngestReport:
    """Ingest every log under ``inputs``, and every episode of the datasets among them (forgevla's, of
    either format, or LeRobot v3.0 ones another tool wrote), into the dataset at ``out``.

    A dataset's episodes come first, as stored (frames not re-encoded), grouped by their source, with
    their tasks unless ``drop_tasks`` (a labelled dataset standing in for an unannotated archive).

    Files are extracted in ``workers`` processes and committed in input order, so the dataset does not
    depend on the worker count. Without ``keep_going`` the first failing file stops the job (what was
    committed before it stays, and a re-run resumes).
    """
    from forgevla_cli.dataset.reader import is_dataset, open_dataset

    check_output_paths(inputs, out)
    datasets = [open_dataset(p) for p in inputs if is_dataset(p)]
    logs = discover([p for p in inputs if not is_dataset(p)])
    if on_start:
        on_start(len(logs) + sum(len(_by_source(ds)) for ds in datasets))
    report = IngestReport(out=str(out))
    if not logs and not any(len(ds) for ds in datasets):
        raise UsageError(f"no logs or episodes found under {', '.join(str(p) for p in inputs)}")
    with DatasetWriter(out, options.fingerprint(), fps=options.rate) as writer:
        for outcome in _ingest_datasets(datasets, writer, drop_tasks, keep_going):
            report.files.append(outcome)
            if on_file:
                on_file(outcome)
            if outcome.status == "failed" and not keep_going:
                return report
        known = writer.sources

        def commit(batch: list[tuple[LogFile, Answer]]) -> list[FileOutcome]:
            """Commit a batch of answers (in input order) with one manifest write."""
            if not keep_going:
                first_bad = next((i for i, (_, a) in enumerate(batch) if isinstance(a, tuple)), None)
                if first_bad is not None:
                    batch = batch[: first_bad + 1]
            ready = [(log, a) for log, a in batch if isinstance(a, Extracted)]
            results = writer.commit_many([(str(log.path), a.result.sha256, a.staged) for log, a in ready])
            by_log = {id(log): r for (log, _), r in zip(ready, results, strict=True)}
            outcomes = []
            for log, answer in batch:
                path = str(log.path)
                if isinstance(answer, str):
                    outcomes.append(FileOutcome(path, "skipped"))
                elif isinstance(answer, tuple):
                    outcomes.append(FileOutcome(path, "failed", error=answer[0], error_code=answer[1]))
                elif isinstance(err := by_log[id(log)], ForgevlaError):
                    outcomes.append(FileOutcome(path, "failed", error=str(err), error_code=err.exit_code))
                else:
                    result = answer.result
                    for note in result.mapping.notes:
                        if note not in report.notes:
                            report.notes.append(note)
                    samples = sum(s.length for s in answer.staged)
                    outcomes.append(
                        FileOutcome(
                            path, "ok", len(answer.staged), samples, dict(result.dropped), warnings=result.warnings
                        )
                    )
            return outcomes

        for batch in extract_in_order(logs, options, workers, known, writer.staging, keep_going):
            stop = False
            for outcome in commit(batch):
                report.files.append(outcome)
                if on_file:
                    on_file(outcome)
                stop = stop or (outcome.status == "failed" and not keep_going)
            if stop:
                break
    return report


def _by_source(ds: Dataset) -> dict[str, list[int]]:
    groups: dict[str, list[int]] = {}
    for i, row in enumerate(ds.rows):
        groups.setdefault(row["source_sha256"], []).append(i)
    return groups


@dataclass
class _DatasetSource:
    """One source of an input dataset, read, verified and staged (or skipped, or failed: ``outcome``)."""

    name: str
    source: str
    sha256: str
    staged: list[StagedEpisode] = field(default_factory=list)
    outcome: FileOutcome | None = None


def _stage_source(
    ds: Dataset, indices: list[int], writer: DatasetWriter, drop_tasks: bool, seen: set[str]
) -> _DatasetSource:
    """A source's episodes read (each verified by the reader) and staged. Another writer's episode is
    known by its content (:func:`episode_sha256`), so a grown dataset adds only its new episodes and a
    change to its metadata alone adds none."""
    row = ds.rows[indices[0]]
    source, sha = row["source"], row["source_sha256"]
    name = f"{ds.root}: {source}" if source != str(ds.root) else f"{ds.root}: episode {row['episode_index']}"
    work = _DatasetSource(name, source, sha)
    if ds.layout != "lerobot" and (writer.has_source(sha) or sha in seen):
        work.outcome = FileOutcome(name, "skipped")
        return work
    try:
        for i in indices:
            ep = ds.episode(i)
            if ds.layout == "lerobot":
                work.sha256 = episode_sha256(ep.index, ep.timestamps, ep.actions, ep.states, ep.encoded_images)
                if writer.has_source(work.sha256) or work.sha256 in seen:
                    work.outcome = FileOutcome(name, "skipped")
                    return work
            work.staged.append(stage_existing(ds, ep, writer.staging, None if drop_tasks else ep.task))
    except ForgevlaError as err:
        _unstage([work])
        work.outcome = FileOutcome(name, "failed", error=str(err), error_code=err.exit_code)
    seen.add(work.sha256)
    return work


def _unstage(works: list[_DatasetSource]) -> None:
    for work in works:
        for staged in work.staged:
            staged.path.unlink(missing_ok=True)
        work.staged = []


def _ingest_datasets(
    datasets: list[Dataset], writer: DatasetWriter, drop_tasks: bool, keep_going: bool
) -> Iterator[FileOutcome]:
    """The input datasets' episodes into ``writer``, one commit per source (skipped when already there).

    Every episode is read, verified and staged before the first commit: a bad one (without ``keep_going``)
    is refused with the output exactly as it was, not after the sources before it went in."""
    works: list[_DatasetSource] = []
    seen: set[str] = set()
    for ds in datasets:
        for indices in _by_source(ds).values():
            work = _stage_source(ds, indices, writer, drop_tasks, seen)
            works.append(work)
            if work.outcome is not None and work.outcome.status == "failed" and not keep_going:
                _unstage(works)
                yield from (w.outcome for w in works if w.outcome is not None)
                return
    first = next((w.staged[0] for w in works if w.staged), None)
    for work in works:  # what the archive would refuse (other cameras, dimensions, rate), before any commit
        try:
            writer.check(work.source, work.staged, first)
        except ForgevlaError as err:
            _unstage([work])
            work.outcome = FileOutcome(work.name, "failed", error=str(err), error_code=err.exit_code)
            if not keep_going:
                _unstage(works)
                yield from (w.outcome for w in works if w.outcome is not None)
                return
    for work in works:
        if work.outcome is not None:
            yield work.outcome
            continue
        try:
            writer.commit(work.source, work.sha256, work.staged)
        except ForgevlaError as err:
            yield FileOutcome(work.name, "failed", error=str(err), error_code=err.exit_code)
            if not keep_going:
                _unstage(works)
                return
            continue
        yield FileOutcome(work.name, "ok", len(work.staged), sum(s.length for s in work.staged))


def extract_in_order(
    logs: list[LogFile],
    options: ExtractOptions,
    workers: int,
    known: frozenset[str],
    staging: Path,
    keep_going: bool = False,
) -> Iterator[list[tuple[LogFile, Answer]]]:
    """Extract logs (inline for one worker, else in a process pool) and yield them in input order,
    in batches of those already finished, so that the parent commits them with one manifest write.
    ``keep_going`` turns a log's message counts that differ from what it declares into warnings."""
    if workers <= 1 or len(logs) == 1:
        _init_worker(known)
        batch: list[tuple[LogFile, Answer]] = []
        started = time.monotonic()
        for log in logs:
            answer = _work(log, options, staging, keep_going)
            batch.append((log, answer))
            if isinstance(answer, tuple) or time.monotonic() - started >= GROUP_COMMIT_S:
                yield batch
                batch, started = [], time.monotonic()
        if batch:
            yield batch
        return
    ctx = multiprocessing.get_context("fork")
    window = 2 * workers
    gc.freeze()  # keep the children's garbage collector off the parent's pages (fewer copy-on-write faults)
    with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker, initargs=(known,)) as pool:
        queue = iter(logs)
        pending: list[tuple[LogFile, Future[Answer]]] = []

        def refill() -> None:
            while len(pending) < window and (log := next(queue, None)) is not None:
                pending.append((log, pool.submit(_work, log, options, staging, keep_going)))

        try:
            refill()
            while pending:
                batch = [(pending[0][0], pending[0][1].result())]
                del pending[0]
                while pending and pending[0][1].done():
                    batch.append((pending[0][0], pending[0][1].result()))
                    del pending[0]
                refill()
                yield batch
        finally:
            for _, fut in pending:
                fut.cancel()
            gc.unfreeze()
