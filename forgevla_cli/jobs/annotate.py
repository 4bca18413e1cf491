"""``forgevla annotate``: vision-action episodes (or raw logs) -> vision-language-action triplets, on site.

Each episode is classified from its windows (batched across episodes); episodes at or above the
minimum confidence are written to the triplets dataset with their task and confidence, the others are
listed as rejected. Like ingest, every source is committed atomically and a re-run skips what is done:
the manifest holds the accepted episodes, ``meta/rejected.json`` the rejected ones (written first, so
the manifest stays the commit point).
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import shutil
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import numpy.typing as npt
import pyarrow.parquet as pq
import torch

from forgevla_cli.dataset import format as fmt
from forgevla_cli.dataset.labels import label_of, load_labels
from forgevla_cli.dataset.reader import fixed_vectors, is_dataset, open_dataset
from forgevla_cli.dataset.writer import DatasetWriter, StagedEpisode
from forgevla_cli.errors import DatasetError, ForgevlaError, UsageError
from forgevla_cli.fsutil import atomic_write_json, hash_files
from forgevla_cli.jobs.ingest import check_output_paths
from forgevla_cli.logs.episode import ExtractOptions
from forgevla_cli.models.classifier import Classifier, combine_windows, frame_offsets, window_starts
from forgevla_cli.models.inputs import EpisodeInputs, episode_inputs, window_batch, window_frame_indices

REJECTED = "meta/rejected.json"
REPORT = "annotate-report.json"
HIST_BINS = 10
PREFETCH = 32
"""Sources read and decoded ahead of the classifier."""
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


@dataclass
class SourceWork:
    """All episodes of one source (committed together), or the error that keeps it out."""

    source: str
    sha256: str
    episodes: list[Pending] = field(default_factory=list)
    error: str | None = None
    error_code: int = 1


class EpisodeLabeler:
    """Classifies episodes in batches of windows (windows of several episodes share a forward pass)."""

    def __init__(self, classifier: Classifier, batch_size: int) -> None:
        self.clf = classifier
        self.batch_size = batch_size
        self.offsets = frame_offsets(classifier.window, classifier.frames)
        self.windows = 0

    def check(self, length: int, source: str) -> None:
        if length < self.clf.window:
            raise DatasetError(
                f"{source}: episode has {length} samples, shorter than the classifier's window ({self.clf.window})"
            )

    def prepare(self, frames: list[bytes], actions: npt.NDArray[np.float32]) -> tuple[EpisodeInputs, list[int]]:
        """Decode the frames the windows show (any thread may do this: OpenCV releases the GIL)."""
        clf = self.clf
        starts = window_starts(len(actions), clf.window, clf.stride)
        needed = window_frame_indices(starts, self.offsets, clf.reference)
        inputs = episode_inputs(frames, actions, clf.image_size, clf.action_mean, clf.action_std, needed=needed)
        return inputs, starts

    def label(self, episodes: Sequence[tuple[EpisodeInputs, list[int]]]) -> list[tuple[int, float]]:
        """Prepared episodes -> (label, confidence) each; windows of several episodes share a batch."""
        clf = self.clf
        inputs = [ep for ep, _ in episodes]
        pairs = [(e, s) for e, (_, starts) in enumerate(episodes) for s in starts]
        logp = []
        with torch.inference_mode():
            for i in range(0, len(pairs), self.batch_size):
                images, acts = window_batch(
                    inputs, pairs[i : i + self.batch_size], clf.window, self.offsets, clf.reference
                )
                logits, _ = clf.model(images, acts)
                logp.append(torch.log_softmax(logits, -1).double().numpy())
        self.windows += len(pairs)
        rows = np.concatenate(logp) if logp else np.zeros((0, len(clf.instructions)))
        counts = np.bincount([e for e, _ in pairs], minlength=len(episodes))
        bounds = np.concatenate([[0], np.cumsum(counts)])
        out = []
        for e in range(len(episodes)):
            label, conf, _ = combine_windows(rows[bounds[e] : bounds[e + 1]])
            out.append((label, conf))
        return out


T = TypeVar("T")


def prefetch(items: Iterator[T], depth: int) -> Iterator[T]:
    """Run ``items`` in a thread, up to ``depth`` ahead; its errors are raised here, in order.

    Leaving the loop early stops the thread after its current item.
    """
    slots: queue.Queue[tuple[str, Any]] = queue.Queue(depth)
    stop = threading.Event()

    def run() -> None:
        try:
            for item in items:
                while not stop.is_set():
                    try:
                        slots.put(("item", item), timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
            slots.put(("end", None))
        except BaseException as err:  # handed to the consumer
            slots.put(("error", err))

    thread = threading.Thread(target=run, name="annotate-prefetch", daemon=True)
    thread.start()
    try:
        while True:
            kind, value = slots.get()
            if kind == "end":
                return
            if kind == "error":
                raise value
            yield value
    finally:
        stop.set()
        while thread.is_alive():
            with contextlib.suppress(queue.Empty):
                slots.get(timeout=0.1)
        thread.join()


def link_or_copy(src: Path, folder: Path) -> Path:
    """A new name in ``folder`` for ``src``'s bytes: a hard link where the file system allows (data files
    are only ever replaced, never modified in place, so sharing the inode is safe), else a copy."""
    fd, tmp = tempfile.mkstemp(prefix="episode-", suffix=".parquet", dir=folder)
    os.close(fd)
    target = Path(tmp)
    try:
        target.unlink()
        os.link(src, target)
    except OSError:
        shutil.copyfile(src, target)
    return target


def _dataset_sources(root: Path, staging: Path, done: set[str], camera: str) -> Iterator[SourceWork]:
    """Episodes of an input dataset grouped by source; data files are copied into the staging folder."""
    ds = open_dataset(root)
    if not len(ds):
        raise DatasetError(f"{root}: holds no episodes")
    if camera not in ds.cameras:
        raise DatasetError(f"{root}: has no camera {camera!r}, which the classifier reads (it has {ds.cameras})")
    all_rows = ds.rows
    groups: dict[str, list[int]] = {}
    for i, row in enumerate(all_rows):
        groups.setdefault(row["source_sha256"], []).append(i)
    info = ds.info
    for sha, indices in groups.items():
        rows = [all_rows[i] for i in indices]
        work = SourceWork(rows[0]["source"], sha)
        if sha in done:
            yield work
            continue
        for i, row in zip(indices, rows, strict=True):
            ep = ds.episode(i)
            staging.mkdir(parents=True, exist_ok=True)
            tmp = link_or_copy(ds.root / row["data_file"], staging)
            staged = StagedEpisode(
                path=Path(tmp),
                length=int(row["length"]),
                segment=row["segment"],
                start_ns=int(row["start_ns"]),
                end_ns=int(row["end_ns"]),
                task=None,
                cameras=info["cameras"],
                action_dim=int(info["action_dim"]),
                state_dim=info["state_dim"],
                fps=float(info.get("fps") or 0.0),
            )
            work.episodes.append(Pending(staged, row["source"], sha, ep.encoded_images[camera], ep.actions))
        yield work


def _read_staged(staged: StagedEpisode, camera: str) -> tuple[list[bytes], npt.NDArray[np.float32]]:
    table = pq.read_table(staged.path, columns=[fmt.IMAGE_PREFIX + camera, fmt.ACTION])
    return table.column(fmt.IMAGE_PREFIX + camera).to_pylist(), fixed_vectors(table, fmt.ACTION)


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
                    frames, actions = _read_staged(staged, camera)
                    work.episodes.append(Pending(staged, str(log.path), work.sha256, frames, actions))
                yield work


@dataclass
class AnnotateReport:
    out: str
    classifier: str
    instructions: list[str]
    min_confidence: float
    sources: dict[str, int] = field(default_factory=dict)  # ok / skipped / failed
    errors: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    episodes_new: int = 0
    windows: int = 0
    wall_s: float = 0.0
    classify_s: float = 0.0

    def summary(self, root: Path, labels: dict[str, str] | None) -> dict[str, Any]:
        """The whole triplets folder (earlier runs included), not only this run."""
        ds = open_dataset(root) if is_dataset(root) else None
        rejected = _read_rejected(root)
        accepted = ds.rows if ds is not None else []
        m = len(self.instructions)
        counts = Counter(int(r["task_index"]) for r in accepted)
        confidences = [float(r["task_confidence"]) for r in accepted] + [float(r["confidence"]) for r in rejected]
        hist, edges = np.histogram(confidences, bins=HIST_BINS, range=(0.0, 1.0))
        result: dict[str, Any] = {
            "out": self.out,
            "classifier": self.classifier,
            "min_confidence": self.min_confidence,
            "episodes": len(accepted) + len(rejected),
            "accepted": len(accepted),
            "rejected": len(rejected),
            "per_instruction": {self.instructions[i]: counts.get(i, 0) for i in range(m)},
            "confidence_histogram": {"edges": [round(float(e), 3) for e in edges], "counts": hist.tolist()},
            "rejected_episodes": rejected,
            "sources": dict(self.sources),
            "errors": list(self.errors),
            "notes": list(self.notes),
            "this_run": {
                "episodes": self.episodes_new,
                "windows": self.windows,
                "wall_s": round(self.wall_s, 3),
                "classify_s": round(self.classify_s, 3),
                "episodes_per_s": round(self.episodes_new / self.wall_s, 2) if self.wall_s > 0 else None,
            },
        }
        if labels is not None:
            truth: list[int] = []
            pred: list[int] = []
            pred_ok: list[bool] = []
            unknown = 0
            for source, predicted, ok in [(r["source"], int(r["task_index"]), True) for r in accepted] + [
                (r["source"], int(r["predicted_index"]), False) for r in rejected
            ]:
                label = label_of(source, labels)
                if label is None or label not in self.instructions:
                    unknown += 1
                    continue
                truth.append(self.instructions.index(label))
                pred.append(predicted)
                pred_ok.append(ok)
            mat = np.zeros((m, m), dtype=np.int64)
            for t, p in zip(truth, pred, strict=True):
                mat[t, p] += 1
            hits = [t == p for t, p in zip(truth, pred, strict=True)]
            kept = [h for h, ok in zip(hits, pred_ok, strict=True) if ok]
            result["accuracy"] = float(np.mean(hits)) if hits else None
            result["accuracy_accepted"] = float(np.mean(kept)) if kept else None
            result["labelled_episodes"] = len(truth)
            result["unlabelled_episodes"] = unknown
            result["confusion"] = mat.tolist()
        return result


def _read_rejected(root: Path) -> list[dict[str, Any]]:
    path = root / REJECTED
    if not path.is_file():
        return []
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise DatasetError(f"{path}: cannot read: {err}") from err
    return list(data)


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
    clf_sha = hash_files([classifier_path], with_names=False)
    report = AnnotateReport(str(out), str(classifier_path), classifier.instructions, options.min_confidence)
    datasets = [p for p in inputs if is_dataset(p)]
    logs = [p for p in inputs if not is_dataset(p)]
    fingerprint: dict[str, Any] = {
        "annotate": {"classifier_sha256": clf_sha, "min_confidence": options.min_confidence},
        "ingest": ingest_options.fingerprint() if logs else None,
    }
    fps = None
    for root in datasets:
        ds = open_dataset(root)
        fingerprint["source_ingest"] = ds.info.get("ingest")
        fps = ds.fps or fps
        if int(ds.info["action_dim"]) != classifier.action_dim:
            raise DatasetError(
                f"{root}: actions have {ds.info['action_dim']} dimensions, the classifier's {classifier.action_dim}"
            )
    labeler = EpisodeLabeler(classifier, options.batch_size)
    camera = classifier.camera
    pool = ThreadPoolExecutor(max(1, torch.get_num_threads()), thread_name_prefix="annotate-decode")
    with (
        pool,
        DatasetWriter(out, fingerprint, fps=fps or ingest_options.rate, instructions=classifier.instructions) as w,
    ):
        rejected = _read_rejected(out)
        # a source is done when the manifest has it, or when every episode of it was rejected
        done = set(w.sources) | {r["source_sha256"] for r in rejected if r.get("source_complete")}

        def sources() -> Iterator[SourceWork]:
            for root in datasets:
                yield from _dataset_sources(root, w.staging, done, camera)
            if logs:
                yield from _log_sources(logs, ingest_options, options.workers, done, w.staging, camera)

        queue: list[SourceWork] = []

        def flush() -> bool:
            """Classify and commit the queued sources; False when a failure stops the job."""
            good = [s for s in queue if s.error is None and s.episodes]
            for s in good:
                for p in s.episodes:
                    try:
                        labeler.check(len(p.actions), f"{p.source} ({p.staged.segment or 'episode'})")
                    except DatasetError as err:
                        s.error, s.error_code = str(err), err.exit_code
                        break
            good = [s for s in good if s.error is None]
            flat = [p for s in good for p in s.episodes]
            t0 = time.perf_counter()
            # decode on every core, then classify on every core: overlapping the two on a small machine
            # only makes the model's threads wait for each other
            ready = list(pool.map(lambda p: labeler.prepare(p.frames, p.actions), flat))
            results = labeler.label(ready)
            report.classify_s += time.perf_counter() - t0
            by_id = {id(p): r for p, r in zip(flat, results, strict=True)}
            batch = []
            new_rejected: list[dict[str, Any]] = []
            for s in good:
                keep: list[StagedEpisode] = []
                first = len(new_rejected)
                for p in s.episodes:
                    label, conf = by_id[id(p)]
                    if conf >= options.min_confidence:
                        keep.append(_with_task(p.staged, classifier.instructions[label], conf))
                    else:
                        p.staged.path.unlink(missing_ok=True)
                        new_rejected.append(
                            {
                                "source": p.source,
                                "source_sha256": p.sha256,
                                "segment": p.staged.segment,
                                "length": p.staged.length,
                                "predicted": classifier.instructions[label],
                                "predicted_index": label,
                                "confidence": round(conf, 6),
                                "reason": f"confidence {conf:.3f} < {options.min_confidence}",
                                "source_complete": False,
                            }
                        )
                if not keep:
                    for r in new_rejected[first:]:
                        r["source_complete"] = True
                batch.append((s.source, s.sha256, keep))
                report.episodes_new += len(s.episodes)
            redone = {s.sha256 for s in good}
            if new_rejected or any(r["source_sha256"] in redone for r in rejected):
                # written before the manifest: a crash in between re-runs the source and replaces its entries
                rejected[:] = [r for r in rejected if r["source_sha256"] not in redone] + new_rejected
                atomic_write_json(out / REJECTED, rejected)
            results_commit = w.commit_many(batch) if batch else []
            stop = False
            for (source, _, _), res in zip(batch, results_commit, strict=True):
                if isinstance(res, ForgevlaError):
                    bad = next(s for s in good if s.source == source)
                    bad.error, bad.error_code = str(res), res.exit_code
            for s in queue:
                if s.error is not None:
                    for p in s.episodes:
                        p.staged.path.unlink(missing_ok=True)
                    report.errors.append(s.error)
                    report.sources["failed"] = report.sources.get("failed", 0) + 1
                    stop = stop or not options.keep_going
                elif s.sha256 in done and not s.episodes:
                    report.sources["skipped"] = report.sources.get("skipped", 0) + 1
                else:
                    report.sources["ok"] = report.sources.get("ok", 0) + 1
                    done.add(s.sha256)
                if on_source:
                    on_source(s, len(s.episodes))
            queue.clear()
            return not stop

        queued = 0
        # reading and linking run in a thread, ahead of the main thread's decoding and forward passes
        for work in prefetch(sources(), PREFETCH):
            queue.append(work)
            queued += sum(len(p.actions) for p in work.episodes)
            if work.error is not None or queued >= FLUSH_SAMPLES:
                queued = 0
                if not flush():
                    break
        else:
            flush()
    report.windows = labeler.windows
    report.wall_s = time.perf_counter() - started
    if classifier.fps and fps and abs(fps - classifier.fps) > 0.1 * classifier.fps:
        report.notes.append(
            f"episodes run at {fps:g} Hz, the classifier was trained at {classifier.fps:g} Hz (windows are in samples)"
        )
    summary = report.summary(out, labels)
    atomic_write_json(out / REPORT, summary)
    return report, summary


def _with_task(staged: StagedEpisode, task: str, confidence: float) -> StagedEpisode:
    from dataclasses import replace

    return replace(staged, task=task, task_confidence=float(confidence))
