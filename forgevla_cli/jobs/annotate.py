"""``forgevla annotate``: vision-action episodes (or raw logs) -> vision-language-action triplets, on site.

Each episode is classified from its windows (batched across episodes); episodes at or above the
minimum confidence are written to the triplets dataset with their task and confidence, the others are
listed as rejected. Like ingest, every source is committed atomically and a re-run skips what is done:
the manifest holds the accepted episodes, ``meta/rejected.json`` the rejected ones (written first, so
the manifest stays the commit point).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch

from forgevla_cli.dataset.labels import load_labels
from forgevla_cli.dataset.reader import is_dataset, open_dataset, read_episode_file
from forgevla_cli.dataset.writer import DatasetWriter, StagedEpisode, stage_existing
from forgevla_cli.errors import DatasetError, ForgevlaError, UsageError
from forgevla_cli.fsutil import atomic_write_json, check_output_paths, file_sha256
from forgevla_cli.imaging import DecodeError, decoder_messages, encoded_problem
from forgevla_cli.jobs.annotate_report import REJECTED, REPORT, AnnotateReport, read_rejected
from forgevla_cli.logs.episode import ExtractOptions
from forgevla_cli.models.classifier import Classifier
from forgevla_cli.models.inputs import EpisodeInputs
from forgevla_cli.models.labeling import EpisodeLabeler
from forgevla_cli.prefetch import prefetch

PREFETCH = 32
"""Sources read and decoded ahead of the classifier."""
Prepared = tuple[EpisodeInputs, list[int]]
"""An episode's decoded frames and normalised actions, with its window starts."""
FLUSH_SAMPLES = 4096
"""Episodes are classified and committed in groups of about this many samples (batching, few manifest writes)."""


@dataclass(frozen=True)
class AnnotateOptions:
    min_confidence: float = 0.5
    batch_size: int = 64
    workers: int = 1
    keep_going: bool = False


@dataclass
class Pending:
    """One episode to classify: where its staged data file is and what the manifest row needs."""

    staged: StagedEpisode
    source: str
    sha256: str
    frames: list[bytes]
    actions: npt.NDArray[np.float32]
    where: str
    """How errors name the episode: the input dataset and its episode index, or the log and segment."""


@dataclass
class SourceWork:
    """All episodes of one source (committed together), or the error that keeps it out."""

    source: str
    sha256: str
    episodes: list[Pending] = field(default_factory=list)
    error: str | None = None
    error_code: int = 1


def _dataset_sources(root: Path, staging: Path, done: set[str], camera: str) -> Iterator[SourceWork]:
    """Episodes of an input dataset grouped by source; data files are linked into the staging folder."""
    ds = open_dataset(root)
    if not len(ds):
        raise DatasetError(f"{root}: holds no episodes")
    if camera not in ds.cameras:
        raise DatasetError(f"{root}: has no camera {camera!r}, which the classifier reads (it has {ds.cameras})")
    rows = ds.rows
    groups: dict[str, list[int]] = {}
    for i, row in enumerate(rows):
        groups.setdefault(row["source_sha256"], []).append(i)
    for sha, indices in groups.items():
        work = SourceWork(rows[indices[0]]["source"], sha)
        if sha not in done:
            try:
                for i in indices:
                    ep = ds.episode(i)
                    staged = stage_existing(ds, ep, staging)
                    where = f"{root}: episode {rows[i]['episode_index']}"
                    work.episodes.append(
                        Pending(staged, rows[i]["source"], sha, ep.encoded_images[camera], ep.actions, where)
                    )
            except DatasetError as err:  # this source fails alone (--keep-going goes on with the others)
                for p in work.episodes:
                    p.staged.path.unlink(missing_ok=True)
                work.episodes, work.error = [], str(err)
        yield work


def _log_sources(
    logs: list[Path], options: ExtractOptions, workers: int, done: set[str], staging: Path, camera: str
) -> Iterator[SourceWork]:
    """Raw logs extracted (in ``workers`` processes, in input order) straight into the staging folder."""
    from forgevla_cli.jobs.ingest import Extracted, extract_in_order
    from forgevla_cli.logs.readers import discover

    found = discover(logs)
    if not found:
        raise UsageError(f"no logs found under {', '.join(str(p) for p in logs)}")
    for batch in extract_in_order(found, options, workers, frozenset(done), staging):
        for log, answer in batch:
            if isinstance(answer, str):
                yield SourceWork(str(log.path), answer)
            elif isinstance(answer, tuple):
                yield SourceWork(str(log.path), "", error=answer[0], error_code=answer[1])
            else:
                assert isinstance(answer, Extracted)
                work = SourceWork(str(log.path), answer.result.sha256)
                for staged in answer.staged:
                    if camera not in staged.cameras:
                        work.error = f"{log.path}: has no camera {camera!r}, which the classifier reads"
                        break
                    frames, actions = read_episode_file(staged.path, camera)
                    where = f"{log.path} ({staged.segment or 'episode'})"
                    work.episodes.append(Pending(staged, str(log.path), work.sha256, frames, actions, where))
                yield work


def _rejection(p: Pending, instruction: str, label: int, conf: float, min_confidence: float) -> dict[str, Any]:
    return {
        "source": p.source,
        "source_sha256": p.sha256,
        "segment": p.staged.segment,
        "length": p.staged.length,
        "predicted": instruction,
        "predicted_index": label,
        "confidence": round(conf, 6),
        "reason": f"confidence {conf:.3f} < {min_confidence}",
        "source_complete": False,
    }


class _Annotator:
    """Classifies queued sources in groups and commits each: the triplets' manifest, the rejected list."""

    def __init__(
        self,
        writer: DatasetWriter,
        classifier: Classifier,
        options: AnnotateOptions,
        report: AnnotateReport,
        on_source: Callable[[SourceWork, int], None] | None,
    ) -> None:
        self.w = writer
        self.clf = classifier
        self.options = options
        self.report = report
        self.on_source = on_source
        self.labeler = EpisodeLabeler(classifier, options.batch_size)
        self.rejected = read_rejected(writer.root)
        # a source is done when the manifest has it, or when every episode of it was rejected
        self.done = set(writer.sources) | {r["source_sha256"] for r in self.rejected if r.get("source_complete")}
        self.pool = ThreadPoolExecutor(max(1, torch.get_num_threads()), thread_name_prefix="annotate-decode")

    def _prepare(self, p: Pending, strict: bool) -> Prepared | str:
        """One episode's decoded inputs, or the one-line error of the frame that does not decode."""
        try:
            return self.labeler.prepare(p.frames, p.actions, strict=strict)
        except DecodeError as err:
            return f"{p.where}: {err}"

    def _prepare_all(self, good: list[SourceWork]) -> dict[int, Prepared]:
        """Decoded inputs by ``id`` of each pending episode; a source with a frame that does not decode cleanly
        gets that frame's error instead.

        Frames decode on every core with the decoders' warnings captured for the whole batch; only when one
        warned is the batch decoded again, one frame at a time, to tell which frame it was."""
        flat = [p for s in good for p in s.episodes]
        with decoder_messages() as warned:
            ready = list(self.pool.map(lambda p: self._prepare(p, False), flat))
        if warned:
            ready = [self._prepare(p, True) for p in flat]
        by_id = {id(p): r for p, r in zip(flat, ready, strict=True)}
        for s in good:
            s.error = next((r for p in s.episodes if isinstance(r := by_id[id(p)], str)), None)
        return {k: r for k, r in by_id.items() if not isinstance(r, str)}

    def _classify(self, good: list[SourceWork]) -> tuple[list[SourceWork], dict[int, tuple[int, float]]]:
        """The sources whose frames all decoded, and (label, confidence) by ``id`` of each of their episodes."""
        t0 = time.perf_counter()
        # decode on every core, then classify on every core: overlapping the two on a small machine
        # only makes the model's threads wait for each other
        ready = self._prepare_all(good)
        good = [s for s in good if s.error is None]
        flat = [p for s in good for p in s.episodes]
        results = self.labeler.label([ready[id(p)] for p in flat])
        self.report.classify_s += time.perf_counter() - t0
        return good, {id(p): r for p, r in zip(flat, results, strict=True)}

    def _split(self, good: list[SourceWork], results: dict[int, tuple[int, float]]) -> tuple[list, list]:
        """The commit batch (accepted episodes per source) and the new rejected entries."""
        batch = []
        new_rejected: list[dict[str, Any]] = []
        for s in good:
            keep: list[StagedEpisode] = []
            first = len(new_rejected)
            for p in s.episodes:
                label, conf = results[id(p)]
                instruction = self.clf.instructions[label]
                if conf >= self.options.min_confidence:
                    keep.append(replace(p.staged, task=instruction, task_confidence=float(conf)))
                else:
                    p.staged.path.unlink(missing_ok=True)
                    new_rejected.append(_rejection(p, instruction, label, conf, self.options.min_confidence))
            if not keep:
                for r in new_rejected[first:]:
                    r["source_complete"] = True
            batch.append((s.source, s.sha256, keep))
            self.report.episodes_new += len(s.episodes)
        return batch, new_rejected

    def _episode_problem(self, p: Pending) -> str | None:
        """Why an episode cannot be annotated before decoding it: shorter than a window, or a frame that is not
        a whole image (every frame is checked, not only those the windows show: all are written)."""
        try:
            self.labeler.check(len(p.actions), p.where)
        except DatasetError as err:
            return str(err)
        for k, frame in enumerate(p.frames):
            problem = encoded_problem(frame)
            if problem:
                return f"{p.where}: frame {k}: {problem}"
        return None

    def _check_sources(self, queue: list[SourceWork]) -> list[SourceWork]:
        """The queued sources with episodes and no problem found before decoding; the others get their error."""
        good = [s for s in queue if s.error is None and s.episodes]
        for s in good:
            s.error = next((e for p in s.episodes if (e := self._episode_problem(p))), None)
        return [s for s in good if s.error is None]

    def flush(self, queue: list[SourceWork]) -> bool:
        """Classify and commit the queued sources; False when a failure stops the job."""
        good, results = self._classify(self._check_sources(queue))
        batch, new_rejected = self._split(good, results)
        redone = {s.sha256 for s in good}
        if new_rejected or any(r["source_sha256"] in redone for r in self.rejected):
            # written before the manifest: a crash in between re-runs the source and replaces its entries
            self.rejected[:] = [r for r in self.rejected if r["source_sha256"] not in redone] + new_rejected
            atomic_write_json(self.w.root / REJECTED, self.rejected)
        committed = self.w.commit_many(batch) if batch else []
        for (source, _, _), res in zip(batch, committed, strict=True):
            if isinstance(res, ForgevlaError):
                bad = next(s for s in good if s.source == source)
                bad.error, bad.error_code = str(res), res.exit_code
        stop = False
        for s in queue:
            if s.error is not None:
                for p in s.episodes:
                    p.staged.path.unlink(missing_ok=True)
                self.report.errors.append(s.error)
                self.report.count("failed")
                stop = stop or not self.options.keep_going
            elif s.sha256 in self.done and not s.episodes:
                self.report.count("skipped")
            else:
                self.report.count("ok")
                self.done.add(s.sha256)
            if self.on_source:
                self.on_source(s, len(s.episodes))
        return not stop

    def run(self, sources: Iterator[SourceWork]) -> None:
        """Reading and linking run in a thread, ahead of the main thread's decoding and forward passes."""
        queue: list[SourceWork] = []
        queued = 0
        with self.pool:
            for work in prefetch(sources, PREFETCH):
                queue.append(work)
                queued += sum(len(p.actions) for p in work.episodes)
                if work.error is not None or queued >= FLUSH_SAMPLES:
                    queued = 0
                    go_on = self.flush(queue)
                    queue.clear()
                    if not go_on:
                        return
            self.flush(queue)


def _check_datasets(datasets: list[Path], classifier: Classifier) -> tuple[float | None, Any]:
    """The input datasets' frame rate and ingest options; their actions must fit the classifier."""
    fps = None
    source_ingest = None
    for root in datasets:
        ds = open_dataset(root)
        source_ingest = ds.info.get("ingest")
        fps = ds.fps or fps
        if int(ds.info["action_dim"]) != classifier.action_dim:
            raise DatasetError(
                f"{root}: actions have {ds.info['action_dim']} dimensions, the classifier's {classifier.action_dim}"
            )
    return fps, source_ingest


def annotate(
    inputs: Sequence[Path],
    out: Path,
    classifier: Classifier,
    classifier_path: Path,
    ingest_options: ExtractOptions,
    options: AnnotateOptions,
    labels_path: Path | None = None,
    on_source: Callable[[SourceWork, int], None] | None = None,
) -> tuple[AnnotateReport, dict[str, Any]]:
    """Annotate every episode under ``inputs`` into the triplets dataset ``out``; returns the report."""
    started = time.perf_counter()
    check_output_paths(inputs, out)
    labels = load_labels(labels_path) if labels_path is not None else None
    missing = [p for p in inputs if not p.exists()]
    if missing:
        raise UsageError(f"{missing[0]}: no such file or folder")
    report = AnnotateReport(str(out), str(classifier_path), classifier.instructions, options.min_confidence)
    datasets = [p for p in inputs if is_dataset(p)]
    logs = [p for p in inputs if not is_dataset(p)]
    fingerprint: dict[str, Any] = {
        "annotate": {"classifier_sha256": file_sha256(classifier_path), "min_confidence": options.min_confidence},
        "ingest": ingest_options.fingerprint() if logs else None,
    }
    fps, source_ingest = _check_datasets(datasets, classifier)
    if datasets:
        fingerprint["source_ingest"] = source_ingest
    camera = classifier.camera
    with DatasetWriter(out, fingerprint, fps=fps or ingest_options.rate, instructions=classifier.instructions) as w:
        job = _Annotator(w, classifier, options, report, on_source)

        def sources() -> Iterator[SourceWork]:
            for root in datasets:
                yield from _dataset_sources(root, w.staging, job.done, camera)
            if logs:
                yield from _log_sources(logs, ingest_options, options.workers, job.done, w.staging, camera)

        job.run(sources())
    report.windows = job.labeler.windows
    report.wall_s = time.perf_counter() - started
    if classifier.fps and fps and abs(fps - classifier.fps) > 0.1 * classifier.fps:
        report.notes.append(
            f"episodes run at {fps:g} Hz, the classifier was trained at {classifier.fps:g} Hz (windows are in samples)"
        )
    summary = report.summary(out, labels)
    if out.is_dir():  # not when nothing was written: a run that made no dataset leaves no folder
        atomic_write_json(out / REPORT, summary)
    return report, summary
