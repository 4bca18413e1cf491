"""Ground-truth labels of logs: which instruction each log (episode) carries.

Two JSON shapes are read: the ``labels.json`` that ``forgevla simulate`` writes
(``{"episodes": [{"log": "episode_00000.bag", "instruction": "..."}, ...]}``) and a plain mapping
``{"episode_00000.bag": "...", ...}``. Logs are matched by file (or bag folder) name.
"""

from __future__ import annotations

import json
from pathlib import Path

from forgevla_cli.errors import UsageError


def load_labels(path: Path) -> dict[str, str]:
    """Log name -> instruction."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as err:
        raise UsageError(f"{path}: no such labels file") from err
    except (OSError, ValueError) as err:
        raise UsageError(f"{path}: cannot read labels: {err}") from err
    labels: dict[str, str] = {}
    if isinstance(data, dict) and isinstance(data.get("episodes"), list):
        for i, entry in enumerate(data["episodes"]):
            if not (isinstance(entry, dict) and isinstance(entry.get("log"), str)):
                raise UsageError(f"{path}: episodes[{i}] has no 'log'")
            if not isinstance(entry.get("instruction"), str):
                raise UsageError(f"{path}: episodes[{i}] has no 'instruction'")
            labels[Path(entry["log"]).name] = entry["instruction"]
    elif isinstance(data, dict) and all(isinstance(k, str) and isinstance(v, str) for k, v in data.items()):
        labels = {Path(k).name: v for k, v in data.items()}
    else:
        raise UsageError(f"{path}: expected {{'episodes': [{{'log', 'instruction'}}]}} or {{log: instruction}}")
    if not labels:
        raise UsageError(f"{path}: holds no labels")
    return labels


def label_of(source: str, labels: dict[str, str]) -> str | None:
    """The label of a log by its name (a ROS2 bag's files are matched by their folder too)."""
    path = Path(source)
    for name in (path.name, path.parent.name):
        if name in labels:
            return labels[name]
    return None


def read_instructions(path: Path) -> list[str]:
    """An instruction list file: one instruction per line; blank lines and ``#`` comments are skipped."""
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except FileNotFoundError as err:
        raise UsageError(f"{path}: no such instructions file") from err
    except (OSError, UnicodeDecodeError) as err:
        raise UsageError(f"{path}: cannot read: {err}") from err
    out = [ln.strip() for ln in lines if ln.strip() and not ln.lstrip().startswith("#")]
    if not out:
        raise UsageError(f"{path}: holds no instructions")
    dupes = sorted({s for s in out if out.count(s) > 1})
    if dupes:
        raise UsageError(f"{path}: instruction listed twice: {dupes[0]!r}")
    return out
