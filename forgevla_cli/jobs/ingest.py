"""``forgevla ingest``: every log under the inputs -> one episodes dataset, in parallel, resumable."""

from __future__ import annotations

import hashlib
import multiprocessing
import traceback
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from forgevla_cli.dataset.writer import DatasetWriter
from forgevla_cli.errors import EXIT_FAILURE, ForgevlaError, UsageError
from forgevla_cli.logs.episode import ExtractOptions, ExtractResult
from forgevla_cli.logs.extract import extract
from forgevla_cli.logs.readers import LogFile, discover

HASH_BLOCK = 1 << 20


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
    digest = hashlib.sha256()
    for path in log.files:
        digest.update(path.name.encode() + b"\0")
        with path.open("rb") as f:
            while block := f.read(HASH_BLOCK):
                digest.update(block)
    return digest.hexdigest()


_KNOWN: frozenset[str] = frozenset()


def _init_worker(known: frozenset[str]) -> None:
    global _KNOWN
    _KNOWN = known


def _work(log: LogFile, options: ExtractOptions) -> ExtractResult | str | tuple[str, int]:
    """Run in a worker: the extraction result, ``sha`` when already ingested, or ``(error, exit code)``."""
    try:
        sha = source_sha256(log)
        if sha in _KNOWN:
            return sha
        result = extract(log, options)
        result.sha256 = sha
        return result
    except ForgevlaError as err:
        return (str(err), err.exit_code)
    except OSError as err:
        return (f"{log.path}: {err.strerror or err}", EXIT_FAILURE)
    except Exception as err:
        detail = traceback.format_exc(limit=-3).strip().splitlines()[-3:]
        return (f"{log.path}: internal error: {type(err).__name__}: {err} ({' | '.join(detail)})", EXIT_FAILURE)


def _check_paths(inputs: Sequence[Path], out: Path) -> None:
    target = out.resolve()
    for path in inputs:
        src = path.resolve()
        if src == target or target in src.parents:
            raise UsageError(f"{out}: the output folder is (or holds) the input {path}")


def ingest(
    inputs: Sequence[Path],
    out: Path,
    options: ExtractOptions,
    workers: int = 1,
    keep_going: bool = False,
    on_file: Callable[[FileOutcome], None] | None = None,
    on_start: Callable[[int], None] | None = None,
) -> IngestReport:
    """Ingest every log under ``inputs`` into the dataset at ``out``.

    Files are extracted in ``workers`` processes and committed in input order, so the dataset does not
    depend on the worker count. Without ``keep_going`` the first failing file stops the job (what was
    committed before it stays, and a re-run resumes).
    """
    _check_paths(inputs, out)
    logs = discover(inputs)
    if on_start:
        on_start(len(logs))
    report = IngestReport(out=str(out))
    if not logs:
        raise UsageError(f"no logs found under {', '.join(str(p) for p in inputs)}")
    with DatasetWriter(out, options.fingerprint(), fps=options.rate) as writer:
        known = writer.sources

        def commit(log: LogFile, result: ExtractResult | str | tuple[str, int]) -> FileOutcome:
            if isinstance(result, str):
                return FileOutcome(str(log.path), "skipped")
            if isinstance(result, tuple):
                return FileOutcome(str(log.path), "failed", error=result[0], error_code=result[1])
            try:
                writer.add_source(str(log.path), result.sha256, result.episodes)
            except ForgevlaError as err:
                return FileOutcome(str(log.path), "failed", error=str(err), error_code=err.exit_code)
            for note in result.mapping.notes:
                if note not in report.notes:
                    report.notes.append(note)
            return FileOutcome(str(log.path), "ok", len(result.episodes), result.samples, dict(result.dropped))

        for outcome in _run(logs, options, workers, known, commit):
            report.files.append(outcome)
            if on_file:
                on_file(outcome)
            if outcome.status == "failed" and not keep_going:
                break
    return report


def _run(
    logs: list[LogFile],
    options: ExtractOptions,
    workers: int,
    known: frozenset[str],
    commit: Callable[[LogFile, Any], FileOutcome],
) -> Iterable[FileOutcome]:
    """Extract logs (inline for one worker, else in a process pool) and commit them in input order."""
    if workers <= 1 or len(logs) == 1:
        _init_worker(known)
        for log in logs:
            yield commit(log, _work(log, options))
        return
    ctx = multiprocessing.get_context("fork")
    window = 2 * workers
    with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker, initargs=(known,)) as pool:
        pending: list[tuple[LogFile, Future[Any]]] = []
        queue = iter(logs)
        try:
            for log in queue:
                pending.append((log, pool.submit(_work, log, options)))
                if len(pending) >= window:
                    break
            while pending:
                log, fut = pending.pop(0)
                yield commit(log, fut.result())
                nxt = next(queue, None)
                if nxt is not None:
                    pending.append((nxt, pool.submit(_work, nxt, options)))
        finally:
            for _, fut in pending:
                fut.cancel()
