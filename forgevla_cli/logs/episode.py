"""The records passed from log extraction to the dataset writer."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from forgevla_cli.logs.mapping import StreamMapping
from forgevla_cli.logs.readers import LogFile


@dataclass(frozen=True)
class ExtractOptions:
    """How logs become episodes; mirrors the ``ingest`` flags and ``[ingest]`` table."""

    cameras: tuple[str, ...] = ()
    actions: tuple[str, ...] = ()
    states: tuple[str, ...] = ()
    no_state: bool = False
    rate: float | None = None
    max_age: float = 0.2
    time: str = "header"
    split_gap: float | None = None
    image_size: tuple[int, int] | None = None
    rotate_180: bool = False
    hdf5_fps: float = 20.0

    def fingerprint(self) -> dict[str, Any]:
        """The options that change what an episode holds (stored in the dataset, checked on resume)."""
        return {
            "cameras": list(self.cameras),
            "actions": list(self.actions),
            "states": list(self.states),
            "no_state": self.no_state,
            "rate": self.rate,
            "max_age": self.max_age,
            "time": self.time,
            "split_gap": self.split_gap,
            "image_size": list(self.image_size) if self.image_size else None,
            "rotate_180": self.rotate_180,
            "hdf5_fps": self.hdf5_fps,
        }


@dataclass
class Episode:
    """One episode before it is written: per-camera encoded frames, actions, states, stamps."""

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


@dataclass
class ExtractResult:
    """What one log gave: its episodes, the samples dropped (by reason) and the mapping used."""

    log: LogFile
    episodes: list[Episode]
    mapping: StreamMapping
    dropped: Counter[str] = field(default_factory=Counter)
    sha256: str = ""

    @property
    def samples(self) -> int:
        return sum(len(e) for e in self.episodes)
