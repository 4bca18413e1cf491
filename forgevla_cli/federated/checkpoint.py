"""The global checkpoint file ``global-NNNN.pt``: a dict of tensors and plain values, validated on load.

Read with ``torch.load(weights_only=True, mmap=True)`` only: nothing but tensors and plain values is
ever unpickled.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from forgevla_cli.errors import ForgevlaError
from forgevla_cli.fsutil import atomic_file
from forgevla_cli.torchfiles import load_format_file

FORMAT = {"name": "forgevla-global", "version": 1}
REQUIRED = ("format", "round", "config", "instructions", "params", "trainable", "bank", "norm")


class CheckpointError(ForgevlaError):
    """A file that is not a valid global checkpoint."""


def load_checkpoint(path: Path) -> dict[str, Any]:
    """Load and validate a global checkpoint; one-line :class:`CheckpointError` otherwise."""
    data = load_format_file(path, FORMAT, "global checkpoint", CheckpointError, REQUIRED, mmap=True)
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
