"""``forgevla train-classifier``'s seed set: annotated datasets, or logs with a labels file (ingested into a
temp folder first), as labelled episodes in memory."""

from __future__ import annotations

import tempfile
from collections.abc import Sequence
from pathlib import Path

from forgevla_cli.dataset.labels import load_labels
from forgevla_cli.dataset.reader import is_dataset, open_dataset
from forgevla_cli.errors import DatasetError, UsageError
from forgevla_cli.jobs.ingest import ingest
from forgevla_cli.logs.episode import ExtractOptions
from forgevla_cli.training.seed_set import SeedSet, seed_set_from


def load_seed(
    paths: Sequence[Path],
    instructions: list[str] | None,
    labels_path: Path | None,
    ingest_options: ExtractOptions,
    camera: str | None = None,
    workers: int = 1,
) -> SeedSet:
    """Datasets as they are; logs ingested with ``ingest_options`` and labelled from ``labels_path``."""
    labels = load_labels(labels_path) if labels_path is not None else None
    logs = [p for p in paths if not is_dataset(p)]
    if logs and labels is None:
        raise UsageError(f"{logs[0]}: is not a dataset; seed logs need --labels FILE (their instructions)")
    datasets = [open_dataset(p) for p in paths if is_dataset(p)]
    with tempfile.TemporaryDirectory(prefix="forgevla-seed-") as tmp:
        if logs:
            report = ingest(logs, Path(tmp) / "episodes", ingest_options, workers=workers)
            if report.failed:
                raise DatasetError(report.failed[0].error or report.failed[0].path)
            datasets.append(open_dataset(Path(tmp) / "episodes"))
        return seed_set_from(datasets, instructions, labels, camera)  # reads every episode into memory
