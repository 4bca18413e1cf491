"""The report of ``forgevla annotate``: counts, confidences, rejected episodes and (given the true labels)
accuracy and confusion, over the whole triplets folder, earlier runs included."""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from forgevla_cli.dataset.labels import label_of
from forgevla_cli.dataset.reader import is_dataset, open_dataset
from forgevla_cli.errors import DatasetError
from forgevla_cli.models.classifier import confusion_matrix

REJECTED = "meta/rejected.json"
REPORT = "annotate-report.json"
HIST_BINS = 10


def read_rejected(root: Path) -> list[dict[str, Any]]:
    """The rejected episodes recorded in a triplets folder (none when the file is absent)."""
    path = root / REJECTED
    if not path.is_file():
        return []
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise DatasetError(f"{path}: cannot read: {err}") from err
    return list(data)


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

    def count(self, outcome: str) -> None:
        self.sources[outcome] = self.sources.get(outcome, 0) + 1

    def summary(self, root: Path, labels: dict[str, str] | None) -> dict[str, Any]:
        """The whole triplets folder (earlier runs included), not only this run."""
        ds = open_dataset(root) if is_dataset(root) else None
        rejected = read_rejected(root)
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
            result.update(self._accuracy(accepted, rejected, labels))
        return result

    def _accuracy(
        self, accepted: list[dict[str, Any]], rejected: list[dict[str, Any]], labels: dict[str, str]
    ) -> dict[str, Any]:
        """Accuracy over every labelled episode and over the accepted ones, and the confusion matrix."""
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
        hits = [t == p for t, p in zip(truth, pred, strict=True)]
        kept = [h for h, ok in zip(hits, pred_ok, strict=True) if ok]
        return {
            "accuracy": float(np.mean(hits)) if hits else None,
            "accuracy_accepted": float(np.mean(kept)) if kept else None,
            "labelled_episodes": len(truth),
            "unlabelled_episodes": unknown,
            "confusion": confusion_matrix(truth, pred, len(self.instructions)),
        }
