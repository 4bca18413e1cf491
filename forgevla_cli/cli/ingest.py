"""``forgevla ingest``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from forgevla_cli.cli.common import echo_json, error_line, info, progress
from forgevla_cli.cli.options import default_workers, extract_options, json_option, mapping_options, workers_option
from forgevla_cli.errors import EXIT_FAILURE, EXIT_OK, EXIT_USAGE
from forgevla_cli.jobs.ingest import FileOutcome, ingest

EXAMPLE = """\b
Examples:
  forgevla ingest logs/ --out episodes/
  forgevla ingest run1.bag run2/ --out episodes/ --camera /cam/front/image_raw/compressed \\
      --action /cmd_vel --state /joint_states:position,velocity --image-size 128
  forgevla ingest libero_goal/ --out libero/ --camera agentview_rgb --state joint_states --rotate-180
  forgevla ingest old-forgevla-dataset/ --out episodes/          (format 1 -> LeRobot v3.0)
  forgevla ingest ~/lerobot/my_dataset/ --out archive/ --drop-tasks  (a LeRobot dataset as an unannotated archive)

Topic mapping can also live in ./forgevla.toml (flags win):
\b
  [ingest]
  cameras = ["/cam/front/image_raw/compressed"]
  actions = ["/action"]
  states = ["/joint_states:position", "/ee_pose"]
  image_size = 128

Exit codes: 0 every file ingested (or already there), 1 a file failed, 2 usage error.
"""


@click.command("ingest", epilog=EXAMPLE)
@click.argument("paths", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--out", "-o", required=True, type=click.Path(path_type=Path), help="Dataset folder to create or extend.")
@mapping_options
@workers_option("Files")
@click.option(
    "--keep-going",
    "-k",
    is_flag=True,
    help="Ingest the other files when one fails (exit 1), and a log whose message counts differ from what "
    "it declares (with a warning).",
)
@click.option(
    "--drop-tasks", is_flag=True, help="Leave the episodes of input datasets unlabelled (their tasks dropped)."
)
@json_option
def ingest_command(
    paths: tuple[Path, ...],
    out: Path,
    workers: int | None,
    keep_going: bool,
    drop_tasks: bool,
    as_json: bool,
    **mapping: Any,
) -> None:
    """Turn robot logs into time-aligned vision-action episodes.

    PATHS are log files or folders, searched recursively: ROS1 .bag, ROS2 bags (folders, .db3, .mcap),
    plain MCAP, and robomimic/LIBERO .hdf5 demo files; or dataset folders (LeRobot v3.0 datasets with
    image features, forgevla's of either format), whose episodes are copied as stored. OUT is a LeRobot
    v3.0 dataset. Re-running skips logs and episodes already in OUT.
    """
    options = extract_options(mapping)
    workers = default_workers(workers)
    codes: list[int] = []
    with progress("ingest", "files") as bar:
        samples = 0

        def on_file(outcome: FileOutcome) -> None:
            nonlocal samples
            samples += outcome.samples
            if outcome.status == "failed":
                bar.stop()
                error_line(outcome.error or outcome.path)
                codes.append(EXIT_USAGE if outcome.error_code == EXIT_USAGE else EXIT_FAILURE)
            for warning in outcome.warnings:
                click.echo(f"WARNING: {warning}", err=True)
            bar.advance(1, f"{samples:,} samples")

        report = ingest(
            list(paths),
            out,
            options,
            workers=workers,
            keep_going=keep_going,
            on_file=on_file,
            on_start=bar.start,
            drop_tasks=drop_tasks,
        )
    summary = report.to_dict()
    if as_json:
        echo_json(summary)
    else:
        for note in report.notes:
            info(f"note: {note}")
        info(
            f"{summary['files_ok']} files ingested, {summary['files_skipped']} already there, "
            f"{summary['files_failed']} failed; {summary['episodes']} episodes, {summary['samples']} samples, "
            f"{summary['samples_dropped']} dropped -> {out}"
        )
        for reason, count in summary["dropped_by_reason"].items():
            info(f"  dropped {count}: {reason}")
    raise SystemExit(max(codes) if codes else EXIT_OK)
