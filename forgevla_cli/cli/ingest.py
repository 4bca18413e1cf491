"""``forgevla ingest``."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import click

from forgevla_cli.cli.common import (
    default_workers,
    echo_json,
    error_line,
    info,
    json_option,
    progress,
    workers_option,
)
from forgevla_cli.config import load_config, parse_image_size
from forgevla_cli.errors import EXIT_FAILURE, EXIT_OK, EXIT_USAGE
from forgevla_cli.jobs.ingest import FileOutcome, ingest
from forgevla_cli.logs.episode import ExtractOptions

EXAMPLE = """\b
Examples:
  forgevla ingest logs/ --out episodes/
  forgevla ingest run1.bag run2/ --out episodes/ --camera /cam/front/image_raw/compressed \\
      --action /cmd_vel --state /joint_states:position,velocity --image-size 128
  forgevla ingest libero_goal/ --out libero/ --camera agentview_rgb --state joint_states --rotate-180

Topic mapping can also live in ./forgevla.toml (flags win):
\b
  [ingest]
  cameras = ["/cam/front/image_raw/compressed"]
  actions = ["/action"]
  states = ["/joint_states:position", "/ee_pose"]
  image_size = 128

Exit codes: 0 every file ingested (or already there), 1 a file failed, 2 usage error.
"""


MAPPING_KEYS = (
    "cameras", "actions", "states", "no_state", "rate", "max_age", "time_source", "split_gap", "image_size",
    "rotate_180", "hdf5_fps",
)  # fmt: skip


def mapping_options(func: Callable[..., Any]) -> Callable[..., Any]:
    """The topic-mapping and alignment flags of ingest (annotate takes them too, for raw logs)."""
    for deco in reversed(_MAPPING):
        func = deco(func)
    return func


def extract_options(flags: dict[str, Any]) -> ExtractOptions:
    """Flags (the :data:`MAPPING_KEYS` of a command's arguments) over ./forgevla.toml over the defaults."""
    values = {k: flags[k] for k in MAPPING_KEYS}
    values["time"] = values.pop("time_source")
    values["image_size"] = parse_image_size(values["image_size"], "--image-size")
    return replace(load_config().ingest, **{k: v for k, v in values.items() if v is not None and v != ()})


_MAPPING = [
    click.option(
        "--camera",
        "cameras",
        multiple=True,
        metavar="TOPIC[:NAME]",
        help="Camera topic (repeatable); the first is the time reference.",
    ),
    click.option(
        "--action",
        "actions",
        multiple=True,
        metavar="TOPIC[:FIELD]",
        help="Action topic and fields (repeatable, concatenated), e.g. /cmd_vel or /arm:position.",
    ),
    click.option(
        "--state",
        "states",
        multiple=True,
        metavar="TOPIC[:FIELD]",
        help="State topic and fields (repeatable, concatenated).",
    ),
    click.option("--no-state", is_flag=True, default=None, help="Store no state even if a state topic exists."),
    click.option(
        "--rate",
        type=click.FloatRange(min=0, min_open=True),
        metavar="HZ",
        help="Sample at this fixed rate instead of at the first camera's frames.",
    ),
    click.option(
        "--max-age",
        type=click.FloatRange(min=0),
        metavar="SECONDS",
        help="Oldest message a sample may use from each stream [default: 0.2].",
    ),
    click.option(
        "--time",
        "time_source",
        type=click.Choice(["header", "log"]),
        help="Header stamps where present, else log time (header); or always log time [default: header].",
    ),
    click.option(
        "--split-gap",
        type=click.FloatRange(min=0, min_open=True),
        metavar="SECONDS",
        help="Start a new episode where the reference stream pauses longer than this.",
    ),
    click.option("--image-size", metavar="N|WxH", help="Resize frames (e.g. 128 or 160x120)."),
    click.option(
        "--rotate-180", is_flag=True, default=None, help="Rotate frames by 180 degrees (LIBERO's HDF5 files)."
    ),
    click.option(
        "--hdf5-fps",
        type=click.FloatRange(min=0, min_open=True),
        help="Frame rate of HDF5 demos without an fps attribute [default: 20].",
    ),
]


@click.command("ingest", epilog=EXAMPLE)
@click.argument("paths", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--out", "-o", required=True, type=click.Path(path_type=Path), help="Dataset folder to create or extend.")
@mapping_options
@workers_option("Files")
@click.option("--keep-going", "-k", is_flag=True, help="Ingest the other files when one fails (exit 1).")
@json_option
def ingest_command(
    paths: tuple[Path, ...],
    out: Path,
    workers: int | None,
    keep_going: bool,
    as_json: bool,
    **mapping: Any,
) -> None:
    """Turn robot logs into time-aligned vision-action episodes.

    PATHS are log files or folders, searched recursively: ROS1 .bag, ROS2 bags (folders, .db3, .mcap),
    plain MCAP, and robomimic/LIBERO .hdf5 demo files. Re-running skips logs already in OUT.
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
            bar.advance(1, f"{samples:,} samples")

        report = ingest(
            list(paths), out, options, workers=workers, keep_going=keep_going, on_file=on_file, on_start=bar.start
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
