"""The click options several commands share, and how their values become the library's options."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import click

from forgevla_cli.config import load_config, parse_image_size
from forgevla_cli.logs.episode import BOUNDS as INGEST
from forgevla_cli.logs.episode import ExtractOptions, extract_options_from
from forgevla_cli.logs.mapping import check_camera_names
from forgevla_cli.validate import SEED, Bound


class FiniteFloatRange(click.FloatRange):
    """click's FloatRange that also refuses NaN and infinity (which compare False with every bound, so
    click lets them through): a non-finite flag never reaches a model or a file."""

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        rv = super().convert(value, param, ctx)
        if not math.isfinite(rv):
            self.fail(f"{value!r} is not a finite number.", param, ctx)
        return rv


def bounded(bound: Bound) -> click.ParamType:
    """The click type of a :class:`~forgevla_cli.validate.Bound` (the same range a config key has)."""
    if bound.integer:
        return click.IntRange(
            None if bound.low is None else int(bound.low),
            None if bound.high is None else int(bound.high),
            min_open=bound.low_open,
            max_open=bound.high_open,
        )
    return FiniteFloatRange(bound.low, bound.high, min_open=bound.low_open, max_open=bound.high_open)


SEED_TYPE = bounded(SEED)
"""The type of every command's ``--seed``: an integer in 0..2**64-1, what numpy and torch both accept."""

json_option = click.option("--json", "as_json", is_flag=True, help="Print the report as JSON on stdout.")


def workers_option(what: str) -> Any:
    """``--workers/-j``: processes in parallel, default the number of cores."""
    return click.option(
        "--workers",
        "-j",
        type=click.IntRange(min=1),
        default=None,
        help=f"{what} in parallel processes [default: number of cores].",
    )


def default_workers(workers: int | None) -> int:
    import os

    return workers or os.cpu_count() or 1


render_quality_option = click.option(
    "--render-quality",
    type=click.Choice(["fast", "high"]),
    default="fast",
    show_default=True,
    help="fast: no shadows, reflections or multisampling; high: robosuite's defaults.",
)


MAPPING_KEYS = (
    "cameras", "actions", "states", "no_state", "rate", "max_age", "time_source", "split_gap", "image_size",
    "rotate_180", "hdf5_fps",
)  # fmt: skip


def mapping_options(func: Callable[..., Any]) -> Callable[..., Any]:
    """The topic-mapping and alignment flags of ingest (annotate takes them too, for raw logs)."""
    for deco in reversed(_MAPPING):
        func = deco(func)
    return func


def config_extract_options() -> ExtractOptions:
    """The ``[ingest]`` table of ./forgevla.toml over the defaults."""
    config = load_config()
    return extract_options_from(config.ingest, config.path)


def extract_options(flags: dict[str, Any]) -> ExtractOptions:
    """Flags (the :data:`MAPPING_KEYS` of a command's arguments) over ./forgevla.toml over the defaults."""
    values = {k: flags[k] for k in MAPPING_KEYS}
    check_camera_names(values["cameras"] or (), "--camera")
    values["time"] = values.pop("time_source")
    values["image_size"] = parse_image_size(values["image_size"], "--image-size")
    return replace(config_extract_options(), **{k: v for k, v in values.items() if v is not None and v != ()})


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
        type=bounded(INGEST["rate"]),
        metavar="HZ",
        help="Sample at this fixed rate instead of at the first camera's frames.",
    ),
    click.option(
        "--max-age",
        type=bounded(INGEST["max_age"]),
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
        type=bounded(INGEST["split_gap"]),
        metavar="SECONDS",
        help="Start a new episode where the reference stream pauses longer than this.",
    ),
    click.option("--image-size", metavar="N|WxH", help="Resize frames (e.g. 128 or 160x120)."),
    click.option(
        "--rotate-180", is_flag=True, default=None, help="Rotate frames by 180 degrees (LIBERO's HDF5 files)."
    ),
    click.option(
        "--hdf5-fps",
        type=bounded(INGEST["hdf5_fps"]),
        help="Frame rate of HDF5 demos without an fps attribute [default: 20].",
    ),
]
