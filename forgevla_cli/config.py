"""Settings from ``forgevla.toml`` in the working folder, loaded into the library's typed options.

Flags override the file; unknown keys in a known table are an error so that typos do not pass silently.
Tables of later commands are left to those commands.
"""

from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from forgevla_cli.errors import ConfigError, UsageError
from forgevla_cli.logs.episode import ExtractOptions

CONFIG_NAME = "forgevla.toml"


@dataclass(frozen=True)
class Config:
    """What a ``forgevla.toml`` holds (so far: the ``[ingest]`` table)."""

    path: Path | None = None
    ingest: ExtractOptions = field(default_factory=ExtractOptions)


def parse_image_size(text: str | int | None, label: str = "image_size") -> tuple[int, int] | None:
    """``128`` -> (128, 128); ``160x120`` -> (width 160, height 120)."""
    if text is None:
        return None
    m = re.fullmatch(r"\s*(\d+)\s*(?:[xX]\s*(\d+))?\s*", str(text))
    if not m or int(m.group(1)) <= 0 or (m.group(2) and int(m.group(2)) <= 0):
        raise UsageError(f"bad {label} {text!r}: expected N or WIDTHxHEIGHT")
    width = int(m.group(1))
    return (width, int(m.group(2)) if m.group(2) else width)


def _as_tuple(value: Any, key: str, path: Path) -> tuple[str, ...]:
    if isinstance(value, str):
        return (value,)
    if isinstance(value, list) and all(isinstance(v, str) for v in value):
        return tuple(value)
    raise ConfigError(f"{path}: [ingest] {key} must be a string or a list of strings")


def _ingest_from_table(table: dict[str, Any], path: Path) -> ExtractOptions:
    known = {f.name for f in fields(ExtractOptions)}
    aliases = {"camera": "cameras", "action": "actions", "state": "states"}
    values: dict[str, Any] = {}
    for raw_key, value in table.items():
        key = aliases.get(raw_key, raw_key).replace("-", "_")
        if key not in known:
            raise ConfigError(f"{path}: unknown key {raw_key!r} in [ingest]")
        if key in ("cameras", "actions", "states"):
            values[key] = _as_tuple(value, raw_key, path)
        elif key in ("rate", "max_age", "split_gap", "hdf5_fps"):
            if not isinstance(value, int | float) or isinstance(value, bool) or value < 0:
                raise ConfigError(f"{path}: [ingest] {raw_key} must be a non-negative number")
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
