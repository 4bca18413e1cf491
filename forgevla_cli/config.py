"""Settings from ``forgevla.toml`` in the working folder, as typed dataclasses (flags override them)."""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from forgevla_cli.errors import ConfigError

CONFIG_NAME = "forgevla.toml"


@dataclass(frozen=True)
class IngestSettings:
    """The ``[ingest]`` table: how a site's logs map onto cameras, actions and states."""

    cameras: tuple[str, ...] = ()
    actions: tuple[str, ...] = ()
    states: tuple[str, ...] = ()
    no_state: bool = False
    rate: float | None = None
    max_age: float = 0.2
    time: str = "header"
    split_gap: float | None = None
    image_size: str | None = None
    rotate_180: bool = False
    hdf5_fps: float = 20.0


@dataclass(frozen=True)
class Config:
    """Everything a ``forgevla.toml`` may hold; unknown keys are an error so typos do not pass silently."""

    path: Path | None = None
    ingest: IngestSettings = field(default_factory=IngestSettings)


def _as_tuple(value: Any, key: str, path: Path) -> tuple[str, ...]:
    if isinstance(value, str):
        return (value,)
    if isinstance(value, list) and all(isinstance(v, str) for v in value):
        return tuple(value)
    raise ConfigError(f"{path}: [ingest] {key} must be a string or a list of strings")


def _ingest_from_table(table: dict[str, Any], path: Path) -> IngestSettings:
    known = {f.name: f for f in fields(IngestSettings)}
    aliases = {"camera": "cameras", "action": "actions", "state": "states"}
    values: dict[str, Any] = {}
    for raw_key, value in table.items():
        key = aliases.get(raw_key, raw_key).replace("-", "_")
        if key not in known:
            raise ConfigError(f"{path}: unknown key {raw_key!r} in [ingest]")
        if key in ("cameras", "actions", "states"):
            values[key] = _as_tuple(value, raw_key, path)
        elif key in ("rate", "max_age", "split_gap", "hdf5_fps"):
            if not isinstance(value, int | float) or isinstance(value, bool) or value <= 0:
                raise ConfigError(f"{path}: [ingest] {raw_key} must be a positive number")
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
            values[key] = str(value)
    return IngestSettings(**values)


def load_config(folder: Path | None = None) -> Config:
    """Read ``forgevla.toml`` from ``folder`` (default: the working folder); defaults when absent."""
    path = (folder or Path.cwd()) / CONFIG_NAME
    if not path.is_file():
        return Config()
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as err:
        raise ConfigError(f"{path}: cannot read: {err}") from err
    ingest_table = data.get("ingest", {})
    if not isinstance(ingest_table, dict):
        raise ConfigError(f"{path}: [ingest] must be a table")
    return Config(path=path, ingest=_ingest_from_table(ingest_table, path))
