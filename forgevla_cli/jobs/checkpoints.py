"""Finding the global checkpoint a federated command works from: a flag, else forgevla.toml."""

from __future__ import annotations

from pathlib import Path

from forgevla_cli.config import load_config
from forgevla_cli.errors import UsageError
from forgevla_cli.federated.checkpoint import GlobalCheckpoint, checkpoint_sha256, load_checkpoint, resolve_global


def global_checkpoint(flag: Path | None, verify: bool = False) -> tuple[Path, GlobalCheckpoint, str]:
    """``--global`` (a file, or a folder: its latest global-NNNN.pt), else ``[federation] global`` of
    forgevla.toml; returns the path, the validated checkpoint and the file's sha256 (``verify``: hashed,
    never read from the sidecar)."""
    path = flag or load_config().get("federation", "global")
    if path is None:
        raise UsageError("no global checkpoint: pass --global PATH or set [federation] global in forgevla.toml")
    path = resolve_global(Path(path))
    return path, load_checkpoint(path), checkpoint_sha256(path, verify)
