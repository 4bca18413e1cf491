"""Never half-write: files appear complete under their name or not at all."""

from __future__ import annotations

import contextlib
import glob
import json
import os
import re
import shutil
import stat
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


PRIVATE_ENV = "FORGEVLA_PRIVATE"
"""Set to ``1`` to have forgevla write its files mode 0600 whatever the umask (a site's private files)."""

LEFTOVER = re.compile(r"^\..+\.[a-z0-9_]+\.tmp$")
"""The names :func:`temp_beside` gives (``.NAME.XXXXXXXX.tmp``, tempfile's random characters)."""
_RANDOM_TAIL = re.compile(r"^[a-z0-9_]+\.tmp$")


def _proc_umask() -> int | None:
    """The umask from ``/proc/self/status`` (Linux 4.7+): reading it there changes nothing, unlike
    ``os.umask``, which sets the process-wide value for a moment and so races with other threads."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    return None


def _import_umask() -> int:
    """The umask at import, read by setting and restoring it (only where /proc does not tell)."""
    old = os.umask(0o022)
    os.umask(old)
    return old


_PROC_UMASK = _proc_umask()
_UMASK_AT_IMPORT: int = _PROC_UMASK if _PROC_UMASK is not None else _import_umask()


def private_files() -> bool:
    """Whether ``FORGEVLA_PRIVATE=1`` asks for files only their owner can read."""
    return os.environ.get(PRIVATE_ENV, "").strip() not in ("", "0")


def file_mode() -> int:
    """The mode of a new file: what a plain ``open()`` gives (0666 less the umask), so checkpoints and
    datasets are as readable as the logs beside them; 0600 with ``FORGEVLA_PRIVATE=1``."""
    if private_files():
        return 0o600
    umask = _proc_umask()
    return 0o666 & ~(umask if umask is not None else _UMASK_AT_IMPORT)


def temp_beside(path: Path) -> tuple[int, Path]:
    """A new temp file ``.NAME.XXXXXXXX.tmp`` beside ``path``, open for writing, given :func:`file_mode`,
    and flocked for as long as the returned descriptor is open: :func:`remove_leftovers` takes only
    files whose lock it can take, so a live writer's temp file is never removed, by any process."""
    import fcntl

    while True:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            os.fchmod(fd, file_mode())
            if os.stat(tmp).st_ino == os.fstat(fd).st_ino:
                return fd, Path(tmp)
        except FileNotFoundError:
            pass  # a cleaner took the unlocked file between mkstemp and flock: take a new name
        except BaseException:
            os.close(fd)
            Path(tmp).unlink(missing_ok=True)
            raise
        os.close(fd)


def remove_leftovers(folder: Path, name: str | None = None) -> list[Path]:
    """Remove the temp files killed writes left in ``folder`` (those of ``name`` only, when given), i.e.
    the :data:`LEFTOVER` names whose flock nobody holds; returns what went. A file is unlinked only
    while this process holds its lock and the name is still that file, so a writer that is alive
    (holding the lock until its rename) never loses its temp file."""
    import fcntl

    pattern = f".{glob.escape(name)}.*.tmp" if name is not None else ".*.tmp"
    removed: list[Path] = []
    for tmp in folder.glob(pattern):
        if not LEFTOVER.match(tmp.name) or (name is not None and not _RANDOM_TAIL.match(tmp.name[len(name) + 2 :])):
            continue
        try:
            fd = os.open(tmp, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
        except OSError:
            continue  # gone already, a symlink, unreadable: not ours to remove
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            st = os.fstat(fd)
            if stat.S_ISREG(st.st_mode) and os.stat(tmp, follow_symlinks=False).st_ino == st.st_ino:
                tmp.unlink()
                removed.append(tmp)
        except OSError:
            pass  # locked by a live writer, or renamed meanwhile
        finally:
            os.close(fd)
    return removed


class _Writes:
    """A binary file that remembers the first OSError its writes met: a writer that catches it and raises
    its own error instead (torch.save's "unexpected pos" RuntimeError on a full disk) still fails as what
    it was, a write that the file system refused."""

    def __init__(self, f: IO[bytes]) -> None:
        self._f = f
        self.failed: OSError | None = None

    def write(self, data: Any) -> int:
        try:
            return self._f.write(data)
        except OSError as err:
            self.failed = self.failed or err
            raise

    def flush(self) -> None:
        try:
            self._f.flush()
        except OSError as err:
            self.failed = self.failed or err
            raise

    def __getattr__(self, name: str) -> Any:
        return getattr(self._f, name)


def write_failure(path: Path, err: OSError) -> OSError:
    """``err`` (disk full, file too large, I/O error) as an OSError naming ``path``, the file that could not
    be written (not the temp name beside it, nor none): the CLI prints it as one line."""
    import errno as errnos

    code = err.errno if err.errno is not None else errnos.EIO
    return OSError(code, f"cannot write ({err.strerror or err}); nothing written", str(path))


@contextmanager
def atomic_file(path: Path) -> Iterator[IO[bytes]]:
    """A binary file that becomes ``path`` when the block ends without error: written under a temp name
    beside it, fsynced, renamed over it, folder fsynced. On error the temp file is removed; a kill
    leaves it, and the next write of ``path`` (or :func:`folder_lock` on the folder) removes it.
    A write the file system refuses (disk full) is an OSError naming ``path``, whatever the writer in the
    block made of it. The file gets :func:`file_mode` (tempfile's own 0600 is not kept)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_leftovers(path.parent, path.name)
    try:
        fd, tmp = temp_beside(path)
    except OSError as err:
        raise write_failure(path, err) from err
    writes: _Writes | None = None
    try:
        with os.fdopen(fd, "wb") as f:
            writes = _Writes(f)
            yield writes  # type: ignore[misc]
            writes.flush()
            os.fsync(f.fileno())
            os.replace(tmp, path)  # before close: the temp file stays locked until it has its name
    except BaseException as err:
        tmp.unlink(missing_ok=True)
        failed = writes.failed if writes is not None else None
        if failed is None and isinstance(err, OSError) and err.filename is None:
            failed = err  # fsync, or the close's last flush
        if failed is not None and not isinstance(err, KeyboardInterrupt):
            raise write_failure(path, failed) from err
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
        os.chmod(target, file_mode())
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


def missing_top(folder: Path) -> Path | None:
    """The outermost folder on the way to ``folder`` that does not exist yet (what a refused run removes
    again), or None; a file in the way is one clear error."""
    top = None
    path = folder.absolute()
    while not path.exists() and path != path.parent:
        top, path = path, path.parent
    if path.exists() and not path.is_dir():
        raise ForgevlaError(f"{path}: exists and is not a folder")
    return top


def remove_empty_folders(top: Path) -> None:
    """Remove ``top`` and the folders under it, deepest first, where empty (a folder with a file stays)."""
    for folder, _, _ in sorted(os.walk(top), key=lambda w: -len(w[0])):
        with contextlib.suppress(OSError):
            os.rmdir(folder)


def open_lock(path: Path) -> IO[str] | None:
    """``path`` opened and exclusively flocked, or None when another process holds it.

    Holders remove the lock file before they release it (so that nothing is left behind), so a lock won
    on a file that was meanwhile removed or replaced is stale: it is dropped and taken on the current
    file. The kernel releases an flock when its process dies, so a killed run never blocks the next."""
    import fcntl

    while True:
        f = open(path, "a+")  # noqa: SIM115 - returned to the caller, who closes it
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.close()
            return None
        try:
            same = os.stat(path).st_ino == os.fstat(f.fileno()).st_ino
        except FileNotFoundError:
            same = False
        if same:
            return f
        f.close()


@contextmanager
def folder_lock(folder: Path, name: str = ".forgevla.lock") -> Iterator[None]:
    """Hold an exclusive lock on ``folder`` (an flock on ``folder/name``) or raise :class:`FolderBusy` at
    once. Once held, the temp files of killed writes in ``folder`` are removed (:func:`remove_leftovers`);
    when released, the lock file goes too, and so do the folders the lock had to create if they are
    still empty: a refused run leaves nothing behind."""
    import fcntl

    created = missing_top(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    f = open_lock(path)
    if f is None:
        holder = "?"
        with contextlib.suppress(OSError):
            holder = path.read_text().strip() or "?"
        if created is not None:
            remove_empty_folders(created)
        raise FolderBusy(f"{folder}: another forgevla process (pid {holder}) holds its lock; refused")
    try:
        f.seek(0)
        f.truncate()
        f.write(str(os.getpid()))
        f.flush()
        remove_leftovers(folder)
        yield
    finally:
        path.unlink(missing_ok=True)  # while still held: a waiting process retries on a fresh file
        fcntl.flock(f, fcntl.LOCK_UN)
        f.close()
        if created is not None:
            remove_empty_folders(created)
