"""Exceptions of forgevla, one per subsystem, and the exit codes the CLI maps them to.

Every error carries a one-line message that names the file and the problem; the CLI prints
``ERROR: <message>`` and exits with :data:`EXIT_FAILURE` (or :data:`EXIT_USAGE`), never a traceback
unless ``--debug`` is given.
"""

from __future__ import annotations

from pathlib import Path

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130
"""Ctrl-C (128 + SIGINT), the shell's convention."""
EXIT_TERMINATED = 143
"""SIGTERM (128 + SIGTERM): a supervisor that stopped the run sees that it ended on its signal."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main process where Ctrl-C raises KeyboardInterrupt, so that the same clean-up
    runs (staging folders, locks, temp files), then the exit is :data:`EXIT_TERMINATED`."""


class ForgevlaError(Exception):
    """Base class: a problem the user can act on, described in one line."""

    exit_code = EXIT_FAILURE


class UsageError(ForgevlaError):
    """Bad flags, bad config or an impossible request (exit 2)."""

    exit_code = EXIT_USAGE


class ConfigError(UsageError):
    """A ``forgevla.toml`` that cannot be read or holds bad values."""


class LogError(ForgevlaError):
    """A robot log that cannot be read, decoded or aligned."""

    def __init__(self, path: Path | str, problem: str) -> None:
        super().__init__(f"{path}: {problem}")
        self.path = str(path)
        self.problem = problem


class MappingError(LogError):
    """The topics for cameras, actions or states cannot be chosen in a log."""

    exit_code = EXIT_USAGE


class DatasetError(ForgevlaError):
    """An episodes/triplets dataset that is missing, malformed or incompatible."""


class SimulatorError(ForgevlaError):
    """A simulator, its worker process or a policy's action failed during a rollout: the run stops and
    scores nothing (a lost episode is never counted as a failure of the policy)."""


def os_error_line(err: OSError) -> str:
    """An OSError in one line: ``PATH: reason`` (both paths for a rename)."""
    reason = err.strerror or str(err)
    if isinstance(err, FileExistsError) and err.filename is not None and not Path(err.filename).is_dir():
        reason = "exists and is not a folder"  # mkdir(parents=True) met a file on the way
    if err.filename is None:
        return reason
    where = str(err.filename) + (f" -> {err.filename2}" if err.filename2 is not None else "")
    return f"{where}: {reason}"
