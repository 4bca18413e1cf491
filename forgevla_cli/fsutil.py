"""Never half-write: files appear complete under their name or not at all."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

from forgevla_cli.errors import ForgevlaError, UsageError


def fsync_dir(folder: Path) -> None:
    """Make a rename in ``folder`` durable."""
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextmanager
def atomic_file(path: Path) -> Iterator[IO[bytes]]:
    """A binary file that becomes ``path`` when the block ends without error: written under a temp name
    beside it, fsynced, renamed over it, folder fsynced. On error the temp file is removed."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)


HASH_BLOCK = 1 << 20


def hash_files(paths: list[Path], with_names: bool = True) -> str:
    """sha256 over the files' bytes in the given order (each preceded by its name with ``with_names``)."""
    import hashlib

    digest = hashlib.sha256()
    for path in paths:
        if with_names:
            digest.update(path.name.encode() + b"\0")
        with path.open("rb") as f:
            while block := f.read(HASH_BLOCK):
                digest.update(block)
    return digest.hexdigest()


def file_sha256(path: Path) -> str:
    """sha256 of one file's bytes (what ``base_sha256``, ``parent_sha256`` and ``classifier_sha256`` hold)."""
    return hash_files([path], with_names=False)


def link_or_copy(src: Path, folder: Path) -> Path:
    """A new name in ``folder`` for ``src``'s bytes: a hard link where the file system allows (data files
    are only ever replaced, never modified in place, so sharing the inode is safe), else a copy."""
    fd, tmp = tempfile.mkstemp(prefix="episode-", suffix=".parquet", dir=folder)
    os.close(fd)
    target = Path(tmp)
    try:
        target.unlink()
        os.link(src, target)
    except OSError:
        shutil.copyfile(src, target)
    return target


def resolved(path: Path, error: type[ForgevlaError] = UsageError) -> Path:
    """``path`` with every symlink resolved; a symlink loop (RuntimeError before Python 3.13) or an
    unreadable parent is one line, not a traceback."""
    try:
        return path.resolve()
    except (OSError, RuntimeError) as err:
        raise error(f"{path}: cannot resolve ({err})") from err


def check_output_paths(inputs: Sequence[Path], out: Path) -> None:
    """Refuse an output folder that is, or holds, one of the inputs (a re-run would read its own output)."""
    target = resolved(out)
    for path in inputs:
        src = resolved(path)
        if src == target or target in src.parents:
            raise UsageError(f"{out}: the output folder is (or holds) the input {path}")


def atomic_write_bytes(path: Path, data: bytes) -> None:
    with atomic_file(path) as f:
        f.write(data)


def atomic_write_json(path: Path, value: Any) -> None:
    atomic_write_bytes(path, (json.dumps(value, indent=2) + "\n").encode())


class FolderBusy(OSError):
    """Another process holds the folder's lock."""


@contextmanager
def folder_lock(folder: Path, name: str = ".forgevla.lock") -> Iterator[None]:
    """Hold an exclusive lock on ``folder`` (an flock on ``folder/name``, released by the kernel when the
    process dies, so a killed run never leaves a stale lock) or raise :class:`FolderBusy` at once."""
    import fcntl

    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / name, "a+") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError as err:
            f.seek(0)
            holder = f.read().strip() or "?"
            raise FolderBusy(f"{folder}: another forgevla process (pid {holder}) holds its lock; refused") from err
        f.seek(0)
        f.truncate()
        f.write(str(os.getpid()))
        f.flush()
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)
