"""The global checkpoint file ``global-NNNN.pt``: a dict of tensors and plain values, validated on load.

Read with ``torch.load(weights_only=True, mmap=True)`` only: nothing but tensors and plain values is
ever unpickled.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from forgevla_cli.errors import ForgevlaError
from forgevla_cli.fsutil import atomic_file

FORMAT = {"name": "forgevla-global", "version": 1}
REQUIRED = ("format", "round", "config", "instructions", "params", "trainable", "bank", "norm")


class CheckpointError(ForgevlaError):
    """A file that is not a valid global checkpoint."""


def load_checkpoint(path: Path) -> dict[str, Any]:
    """Load and validate a global checkpoint; one-line :class:`CheckpointError` otherwise."""
    import torch

    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
    except Exception as err:  # torch raises many kinds for a non-checkpoint file
        text = " ".join(str(err).split())[:200]
        raise CheckpointError(f"{path}: not a forgevla checkpoint ({type(err).__name__}: {text})") from err
    if not isinstance(data, dict) or not isinstance(data.get("format"), dict):
        raise CheckpointError(f"{path}: not a forgevla global checkpoint (no format record)")
    fmt = data["format"]
    if fmt.get("name") != FORMAT["name"]:
        raise CheckpointError(f"{path}: is a {fmt.get('name')!r} file, not a global checkpoint")
    if fmt.get("version") != FORMAT["version"]:
        raise CheckpointError(f"{path}: checkpoint format version {fmt.get('version')} is not supported")
    missing = [k for k in REQUIRED if k not in data]
    if missing:
        raise CheckpointError(f"{path}: checkpoint lacks {', '.join(missing)}")
    if not isinstance(data["params"], dict) or not isinstance(data["instructions"], list):
        raise CheckpointError(f"{path}: checkpoint params/instructions are malformed")
    return data


def save_checkpoint(path: Path, checkpoint: dict[str, Any]) -> None:
    """Write atomically (temp file beside it, fsync, rename); refuses to overwrite."""
    import torch

    if path.exists():
        raise CheckpointError(f"{path}: exists; refusing to overwrite")
    with atomic_file(path) as f:
        torch.save(checkpoint, f)
