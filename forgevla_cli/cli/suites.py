"""``forgevla suites``."""

from __future__ import annotations

from typing import Any

import click

from forgevla_cli.cli.common import echo_json
from forgevla_cli.cli.options import json_option
from forgevla_cli.sim.suites import SUITES

EXAMPLE = """\b
Examples:
  forgevla suites
  forgevla suites --json | jq '.[0].tasks[].instruction'
"""


@click.command("suites", epilog=EXAMPLE)
@json_option
def suites_command(as_json: bool) -> None:
    """List the simulated task suites and their tasks."""
    data: list[dict[str, Any]] = [
        {
            "name": s.name,
            "description": s.description,
            "camera": s.camera,
            "control_hz": s.control_hz,
            "camera_hz": s.camera_hz,
            "image_size": s.image_size,
            "action_dim": s.action_dim,
            "tasks": [
                {"index": t.index, "name": t.name, "instruction": t.instruction, "horizon": t.horizon} for t in s.tasks
            ],
        }
        for s in SUITES.values()
    ]
    if as_json:
        echo_json(data)
        return
    for s in data:
        click.echo(f"{s['name']}: {s['description']}")
        for t in s["tasks"]:
            click.echo(f"  {t['index']:>2}  {t['instruction']}  (horizon {t['horizon']})")
