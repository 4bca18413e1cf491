"""What every command shares: error rendering, JSON output, progress bars, config merging."""

from __future__ import annotations

import json
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import click

from forgevla_cli.errors import EXIT_FAILURE, ForgevlaError, Terminated


@dataclass
class AppState:
    """Global flags, stored on the click context."""

    debug: bool = False
    quiet: bool = False


def state() -> AppState:
    ctx = click.get_current_context()
    obj = ctx.find_object(AppState)
    return obj if obj is not None else AppState()


def echo_json(value: Any) -> None:
    """Machine-readable output on stdout (one JSON document)."""
    click.echo(json.dumps(value, indent=2, default=str))


def info(message: str) -> None:
    """A human-facing line on stderr, unless ``--quiet``."""
    if not state().quiet:
        click.echo(message, err=True)


def error_line(message: str) -> None:
    """``ERROR: message`` on one line, whatever the message holds (a library's multi-line text is
    joined with ``; ``), so scripts can rely on one line per error."""
    one = "; ".join(line.strip() for line in message.splitlines() if line.strip())
    click.echo(f"ERROR: {one}", err=True)


def fail(err: ForgevlaError) -> None:
    """Print one line (a traceback with ``--debug``) and exit with the error's code."""
    if state().debug:
        import traceback

        traceback.print_exception(err)
    error_line(str(err))
    sys.exit(getattr(err, "exit_code", EXIT_FAILURE))


def terminate_as_interrupt() -> Callable[[], None]:
    """Make SIGTERM raise :class:`~forgevla_cli.errors.Terminated` in this (main) process, as Ctrl-C raises
    KeyboardInterrupt, so that a stopped run cleans up as an interrupted one does; returns what restores
    the previous handler. A forked worker that inherited the handler dies of the signal as before (a
    process pool ends its workers with SIGTERM). Nothing changes where another handler is installed."""
    import os
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    previous = signal.getsignal(signal.SIGTERM)
    if previous is not signal.SIG_DFL:
        return lambda: None
    main_pid = os.getpid()

    def on_term(signum: int, frame: object) -> None:
        if os.getpid() != main_pid:
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
            os.kill(os.getpid(), signal.SIGTERM)
            return
        raise Terminated()

    signal.signal(signal.SIGTERM, on_term)

    def restore() -> None:
        if signal.getsignal(signal.SIGTERM) is on_term:
            signal.signal(signal.SIGTERM, previous)

    return restore


def progress_enabled() -> bool:
    return not state().quiet and sys.stderr.isatty()


class Progress:
    """A rich progress bar on stderr, or nothing when stderr is not a TTY or with ``--quiet``."""

    def __init__(self, description: str, unit: str, transient: bool = False) -> None:
        self.transient = transient
        self._bar: Any = None
        self._task: Any = None
        self.description = description
        self.unit = unit
        self.extra = ""

    def start(self, total: int | None) -> None:
        if not progress_enabled():
            return
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn, TimeRemainingColumn
        from rich.progress import Progress as RichProgress

        self._bar = RichProgress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn(self.unit),
            TextColumn("{task.fields[extra]}"),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            console=Console(stderr=True),
            transient=self.transient,
        )
        self._bar.start()
        self._task = self._bar.add_task(self.description, total=total, extra="")

    def advance(self, n: int = 1, extra: str | None = None) -> None:
        if self._bar is not None:
            self._bar.update(self._task, advance=n, extra=extra if extra is not None else self.extra)

    def stop(self) -> None:
        if self._bar is not None:
            self._bar.stop()
            self._bar = None


@contextmanager
def progress(description: str, unit: str, transient: bool = False) -> Iterator[Progress]:
    bar = Progress(description, unit, transient)
    try:
        yield bar
    finally:
        bar.stop()


def format_confusion(matrix: list[list[int]]) -> list[str]:
    """A confusion matrix as text lines (rows true, columns predicted; zeros as dots)."""
    m = len(matrix)
    width = max(3, len(str(max((max(r) for r in matrix), default=0))) + 1)
    lines = ["true\\pred " + "".join(f"{j:>{width}}" for j in range(m))]
    for i, row in enumerate(matrix):
        lines.append(f"{i:>9} " + "".join(f"{v if v else '.':>{width}}" for v in row))
    return lines
