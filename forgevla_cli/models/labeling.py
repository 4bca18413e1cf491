"""Episode labels from the classifier, batched across episodes: what ``forgevla annotate`` runs on site."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from forgevla_cli.errors import DatasetError
from forgevla_cli.models.classifier import Classifier, combine_windows, frame_offsets, window_log_probs, window_starts
from forgevla_cli.models.inputs import EpisodeInputs, episode_inputs, window_frame_indices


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

    def prepare(
        self, frames: list[bytes], actions: npt.NDArray[np.float32], strict: bool = False
    ) -> tuple[EpisodeInputs, list[int]]:
        """Decode the frames the windows show (any thread may do this: OpenCV releases the GIL; with
        ``strict``, one thread at a time: see :func:`~forgevla_cli.models.inputs.episode_inputs`)."""
        clf = self.clf
        starts = window_starts(len(actions), clf.window, clf.stride)
        needed = window_frame_indices(starts, self.offsets, clf.reference)
        norm = (clf.action_mean, clf.action_std)
        inputs = episode_inputs(frames, actions, clf.image_size, *norm, needed=needed, strict=strict)
        return inputs, starts

    def label(self, episodes: Sequence[tuple[EpisodeInputs, list[int]]]) -> list[tuple[int, float]]:
        """Prepared episodes -> (label, confidence) each."""
        clf = self.clf
        rows = window_log_probs(
            clf.model,
            [ep for ep, _ in episodes],
            [starts for _, starts in episodes],
            clf.window,
            self.offsets,
            clf.reference,
            self.batch_size,
        )
        self.windows += sum(len(r) for r in rows)
        out = []
        for r in rows:
            label, conf, _ = combine_windows(r)
            out.append((label, conf))
        return out
