"""``forgevla inspect``."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import click

from forgevla_cli.cli.common import echo_json, error_line, progress, state
from forgevla_cli.cli.options import json_option
from forgevla_cli.errors import EXIT_FAILURE, EXIT_OK
from forgevla_cli.jobs.inspection import inspect_paths

EXAMPLE = """\b
Examples:
  forgevla inspect logs/
  forgevla inspect run1.bag episodes/ --json | jq '.[].topics[].name'
"""


def _render(report: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console(highlight=False, width=None if sys.stdout.isatty() else 200)
    if report["kind"] == "dataset":
        console.print(
            f"[bold]{report['path']}[/]  {report['storage']}  {report['episodes']} episodes, "
            f"{report['samples']} samples, {report['fps']} Hz, {report['duration_s']} s "
            f"from {report['sources']} logs"
        )
        for cam, c in report["cameras"].items():
            kept = " (decoded from video, read as png)" if c.get("video") else ""
            console.print(f"  camera {cam}: {c['width']}x{c['height']} {c['codec']}{kept}")
        console.print(f"  action dim {report['action_dim']}, state dim {report['state_dim']}")
        for task, n in report["tasks"].items():
            console.print(f"  task {task!r}: {n} episodes")
        return
    extra = f", {report['demos']} demos" if "demos" in report else ""
    console.print(
        f"[bold]{report['path']}[/]  {report['storage']}  {report['duration_s']} s, "
        f"{report['message_count']} messages{extra}"
    )
    table = Table(box=None, pad_edge=False)
    for col in ("topic", "type", "count", "rate Hz", "image"):
        table.add_column(col, justify="right" if col in ("count", "rate Hz") else "left")
    for t in report["topics"]:
        image = f"{t['encoding']} {t['width']}x{t['height']}" if "encoding" in t else ""
        image = "not decoded" if "problem" in t else image
        declared = t.get("declared", t["count"])
        count = str(t["count"]) if declared == t["count"] else f"{t['count']} (declared {declared})"
        table.add_row(t["name"], t["type"], count, "" if t["rate_hz"] is None else f"{t['rate_hz']:g}", image)
    console.print(table)


@click.command("inspect", epilog=EXAMPLE)
@click.argument("paths", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option(
    "--keep-going",
    "-k",
    is_flag=True,
    help="Show a log whose message counts differ from what it declares, with a warning (else an error).",
)
@json_option
def inspect_command(paths: tuple[Path, ...], keep_going: bool, as_json: bool) -> None:
    """Show what is in robot logs and datasets.

    Per log: storage format, duration, message count, and per topic its type, count, rate and, for
    image topics, the encoding and size. Every message is read and counted; a topic whose count differs
    from what the log declares is an error (a warning with --keep-going), a topic whose type cannot be
    decoded is shown with a warning. Per dataset: episodes, samples, cameras, dimensions, tasks.
    """
    with progress("inspect", "logs", transient=True) as bar:

        def on_item(n: int) -> None:
            if n < 0:
                bar.start(-n)
            else:
                bar.advance(n)

        reports, errors = inspect_paths(list(paths), on_item, keep_going)
    if as_json:
        echo_json(reports)
    else:
        for report in reports:
            _render(report)
    for report in reports:
        for warning in report.get("warnings", []):
            click.echo(f"WARNING: {warning}", err=True)
    debug = state().debug
    for err in errors:
        if debug:
            import traceback

            traceback.print_exception(err)
        error_line(str(err))
    raise SystemExit(EXIT_FAILURE if errors else EXIT_OK)
