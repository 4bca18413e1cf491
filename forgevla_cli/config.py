"""Settings from ``forgevla.toml`` in the working folder, loaded into the library's typed options (the
``[ingest]`` table by :func:`forgevla_cli.logs.episode.extract_options_from`).

Flags override the file; unknown keys in a known table are an error so that typos do not pass silently;
unknown tables are left alone (a newer forgevla may read them).
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Mapping
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path
from typing import Any, TypeVar

from forgevla_cli.errors import ConfigError, UsageError
from forgevla_cli.validate import check_name

CONFIG_NAME = "forgevla.toml"


SECTIONS: dict[str, dict[str, str]] = {
    "annotate": {"classifier": "path", "min_confidence": "fraction", "batch_size": "count", "instructions": "path"},
    "federation": {"global": "path", "client": "name"},
}
"""Tables other than ``[ingest]``: key -> kind (``path`` values are relative to the file's folder)."""


@dataclass(frozen=True)
class Config:
    """What a ``forgevla.toml`` holds: the ``[ingest]`` mapping and the settings of later commands."""

    path: Path | None = None
    ingest: dict[str, Any] = field(default_factory=dict)  # the [ingest] table as written (logs/ reads it)
    settings: dict[str, dict[str, Any]] = field(default_factory=dict)

    def get(self, section: str, key: str) -> Any:
        """A typed setting, or None when the file does not set it."""
        return self.settings.get(section, {}).get(key)

    def over(self, section: str, flags: Mapping[str, Any]) -> dict[str, Any]:
        """The section's settings with the flags that were given (not None) on top."""
        return {**self.settings.get(section, {}), **{k: v for k, v in flags.items() if v is not None}}


T = TypeVar("T")


def options_from(cls: type[T], settings: Mapping[str, Any]) -> T:
    """An options dataclass from a settings mapping (flags, a config table, a Flower run config): each
    field takes its value from the mapping, or its default where the mapping lacks it or holds None.
    Keys that are not fields are ignored, so one mapping can feed several option types; the values are
    checked by whoever parsed them (click, the config loaders)."""
    values = {}
    for f in fields(cls):  # type: ignore[arg-type]
        value = settings.get(f.name)
        if value is not None:
            values[f.name] = value
        elif f.default is MISSING and f.default_factory is MISSING:
            raise UsageError(f"{f.name} must be set")
    return cls(**values)


def _setting(value: Any, kind: str, where: str, folder: Path) -> Any:
    if kind == "path":
        if not isinstance(value, str) or not value:
            raise ConfigError(f"{where} must be a path (a string)")
        return folder / Path(value).expanduser()
    if kind == "name":
        return check_name(value, where, ConfigError)
    if kind == "fraction":
        if not isinstance(value, int | float) or isinstance(value, bool) or not 0 <= value <= 1:
            raise ConfigError(f"{where} must be a number between 0 and 1")
        return float(value)
    if kind == "count":
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise ConfigError(f"{where} must be a positive integer")
        return value
    raise AssertionError(kind)


def _settings(data: dict[str, Any], path: Path) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for section, keys in SECTIONS.items():
        table = data.get(section, {})
        if not isinstance(table, dict):
            raise ConfigError(f"{path}: [{section}] must be a table")
        values = {}
        for raw_key, value in table.items():
            key = raw_key.replace("-", "_")
            if key not in keys:
                raise ConfigError(f"{path}: unknown key {raw_key!r} in [{section}]")
            values[key] = _setting(value, keys[key], f"{path}: [{section}] {raw_key}", path.parent)
        out[section] = values
    return out


def parse_image_size(text: str | int | None, label: str = "image_size") -> tuple[int, int] | None:
    """``128`` -> (128, 128); ``160x120`` -> (width 160, height 120)."""
    if text is None:
        return None
    m = re.fullmatch(r"\s*(\d+)\s*(?:[xX]\s*(\d+))?\s*", str(text))
    if not m or int(m.group(1)) <= 0 or (m.group(2) and int(m.group(2)) <= 0):
        raise UsageError(f"bad {label} {text!r}: expected N or WIDTHxHEIGHT")
    width = int(m.group(1))
    return (width, int(m.group(2)) if m.group(2) else width)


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
    return Config(path=path, ingest=dict(ingest_table), settings=_settings(data, path))
