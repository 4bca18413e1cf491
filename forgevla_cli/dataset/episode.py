"""An episode before it is written (numpy only: the command-line options import it)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt


@dataclass
class Episode:
    """One episode before it is written: per-camera encoded frames, actions, states, stamps (what a log's
    extraction gives, and what an episode of another dataset is staged as)."""

    images: dict[str, list[bytes]]
    codecs: dict[str, str]
    image_shapes: dict[str, tuple[int, int]]
    actions: npt.NDArray[np.float32]
    states: npt.NDArray[np.float32] | None
    timestamps: npt.NDArray[np.int64]
    segment: str
    task: str | None = None

    def __len__(self) -> int:
        return int(self.timestamps.size)
