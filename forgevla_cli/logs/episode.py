"""The records passed from log extraction to the dataset writer."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from forgevla_cli.config import parse_image_size
from forgevla_cli.dataset.episode import Episode
from forgevla_cli.errors import ConfigError, UsageError
from forgevla_cli.logs.mapping import StreamMapping, check_camera_names
from forgevla_cli.logs.readers import LogFile
from forgevla_cli.validate import NON_NEGATIVE, POSITIVE, Bound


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


BOUNDS: dict[str, Bound] = {"rate": POSITIVE, "max_age": NON_NEGATIVE, "split_gap": POSITIVE, "hdf5_fps": POSITIVE}
"""The ranges of the numeric options: ``ingest``'s flags and the ``[ingest]`` table check these."""


@dataclass
class ExtractResult:
    """What one log gave: its episodes, the samples dropped (by reason), the mapping used and the
    warnings (unmapped topics that cannot be decoded; counts that differ, under ``keep_going``)."""

    log: LogFile
    episodes: list[Episode]
    mapping: StreamMapping
    dropped: Counter[str] = field(default_factory=Counter)
    sha256: str = ""
    warnings: list[str] = field(default_factory=list)

    @property
    def samples(self) -> int:
        return sum(len(e) for e in self.episodes)


def _as_tuple(value: Any, key: str, path: Path | None) -> tuple[str, ...]:
    if isinstance(value, str):
        return (value,)
    if isinstance(value, list) and all(isinstance(v, str) for v in value):
        return tuple(value)
    raise ConfigError(f"{path}: [ingest] {key} must be a string or a list of strings")


def extract_options_from(table: dict[str, Any], path: Path | None) -> ExtractOptions:
    """The ``[ingest]`` table of ``path`` (a forgevla.toml) as options; unknown keys are an error."""
    known = {f.name for f in fields(ExtractOptions)}
    aliases = {"camera": "cameras", "action": "actions", "state": "states"}
    values: dict[str, Any] = {}
    for raw_key, value in table.items():
        key = aliases.get(raw_key, raw_key).replace("-", "_")
        if key not in known:
            raise ConfigError(f"{path}: unknown key {raw_key!r} in [ingest]")
        if key in ("cameras", "actions", "states"):
            values[key] = _as_tuple(value, raw_key, path)
            if key == "cameras":
                check_camera_names(values[key], f"{path}: [ingest] {raw_key}", ConfigError)
        elif key in BOUNDS:
            if not BOUNDS[key].holds(value):
                raise ConfigError(f"{path}: [ingest] {raw_key} must be {BOUNDS[key].describe()}, not {value!r}")
            values[key] = float(value)
        elif key in ("no_state", "rotate_180"):
            if not isinstance(value, bool):
                raise ConfigError(f"{path}: [ingest] {raw_key} must be true or false")
            values[key] = value
        elif key == "time":
            if value not in ("header", "log"):
                raise ConfigError(f"{path}: [ingest] time must be 'header' or 'log'")
            values[key] = value
        elif key == "image_size":
            try:
                values[key] = parse_image_size(value)
            except UsageError as err:
                raise ConfigError(f"{path}: [ingest] {err}") from err
    return ExtractOptions(**values)
