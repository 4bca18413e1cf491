"""Files written with ``torch.save`` (classifier, global checkpoint, update): loaded safely, checked alike.

Only ``torch.load(weights_only=True)`` is ever used: tensors and plain values, never arbitrary objects.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from forgevla_cli.errors import ForgevlaError

ZIP_MAGIC = b"PK\x03\x04"
GLOBAL = re.compile(r"GLOBAL (\S+)")


def _load_problem(err: Exception, what: str) -> str:
    """Why torch.load(weights_only=True) refused a file, in one line: a pickled object (named, never
    run) or a foreign/damaged file."""
    import pickle

    text = " ".join(str(err).split())
    found = GLOBAL.search(text)
    if isinstance(err, pickle.UnpicklingError) and found:
        return (
            f"holds a pickled {found.group(1)}, not only tensors and plain values; refused without running it "
            f"(not a forgevla {what})"
        )
    return f"not a forgevla {what} ({type(err).__name__}: {text[:160]})"


def load_format_file(
    path: Path,
    fmt: dict[str, Any],
    what: str,
    error: type[ForgevlaError],
    required: Sequence[str],
    mmap: bool = False,
) -> dict[str, Any]:
    """Load ``path`` and check its ``format`` record (name, version) and required keys.

    ``what`` names the kind of file in the one-line errors ("classifier", "global checkpoint", ...).
    """
    import torch

    if path.is_dir():
        raise error(f"{path}: is a folder, not a file (expected a forgevla {what})")
    if not path.is_file():
        raise error(f"{path}: no such {what} file")
    with open(path, "rb") as f:
        magic = f.read(4)
    if magic != ZIP_MAGIC:  # torch.save's zip format; anything else is refused before torch parses it
        kind = "an empty file" if not magic else "not a torch file"
        raise error(f"{path}: {kind}, not a forgevla {what}")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True, mmap=mmap)
    except Exception as err:  # torch raises many kinds for a foreign, damaged or pickled file
        raise error(f"{path}: {_load_problem(err, what)}") from err
    if not isinstance(data, dict) or not isinstance(data.get("format"), dict):
        raise error(f"{path}: not a forgevla {what} (no format record)")
    found = data["format"]
    name, version = found.get("name"), found.get("version")
    if not isinstance(name, str) or name != fmt["name"]:  # a tensor here must never reach a comparison
        shown = repr(name) if isinstance(name, str | int | None) else f"a {type(name).__name__}"
        raise error(f"{path}: is a {shown} file, not a forgevla {what}")
    if not isinstance(version, int) or isinstance(version, bool) or version != fmt["version"]:
        shown = str(version) if isinstance(version, str | int | float | None) else f"a {type(version).__name__}"
        raise error(f"{path}: {what} format version {shown} is not supported")
    missing = [k for k in required if k not in data]
    if missing:
        raise error(f"{path}: {what} lacks {', '.join(missing)}")
    return data


def first_non_finite(value: Any, where: str = "") -> str | None:
    """The key path of the first NaN or infinity in ``value`` (tensors, floats, nested dicts and lists),
    or None: what every writer of a torch file checks before anything is written."""
    import math

    import torch

    if isinstance(value, torch.Tensor):
        if value.is_floating_point() or value.is_complex():
            return None if bool(torch.isfinite(value).all()) else where or "value"
        return None
    if isinstance(value, float):
        return None if math.isfinite(value) else where or "value"
    if isinstance(value, dict):
        items: Any = value.items()
    elif isinstance(value, list | tuple):
        items = enumerate(value)
    else:
        return None
    for key, item in items:
        found = first_non_finite(item, f"{where}.{key}" if where else str(key))
        if found is not None:
            return found
    return None


def check_finite(value: Any, path: Path, what: str, error: type[ForgevlaError]) -> None:
    """Refuse to write a ``what`` holding a NaN or infinity (one line naming the first such entry)."""
    found = first_non_finite(value)
    if found is not None:
        raise error(f"{path}: the {what} holds NaN or infinity (in {found}); nothing written")
