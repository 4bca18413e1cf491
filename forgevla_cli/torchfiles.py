"""Files written with ``torch.save`` (classifier, global checkpoint, update): loaded safely, checked alike.

Only ``torch.load(weights_only=True)`` is ever used: tensors and plain values, never arbitrary objects.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from forgevla_cli.errors import ForgevlaError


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

    if not path.is_file():
        raise error(f"{path}: no such {what} file")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True, mmap=mmap)
    except Exception as err:  # torch raises many kinds for a foreign, damaged or pickled file
        if "Unsupported global" in str(err):  # a pickled object, refused by the weights-only unpickler
            raise error(
                f"{path}: not loadable with weights_only=True (it holds pickled objects, not only tensors and plain "
                "values); refused"
            ) from err
        text = " ".join(str(err).split())[:160]
        raise error(f"{path}: not a forgevla {what} ({type(err).__name__}: {text})") from err
    if not isinstance(data, dict) or not isinstance(data.get("format"), dict):
        raise error(f"{path}: not a forgevla {what} (no format record)")
    found = data["format"]
    if found.get("name") != fmt["name"]:
        raise error(f"{path}: is a {found.get('name')!r} file, not a forgevla {what}")
    if found.get("version") != fmt["version"]:
        raise error(f"{path}: {what} format version {found.get('version')} is not supported")
    missing = [k for k in required if k not in data]
    if missing:
        raise error(f"{path}: {what} lacks {', '.join(missing)}")
    return data
