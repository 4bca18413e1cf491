"""``forgevla simulate``."""

from __future__ import annotations

from pathlib import Path

import click

from forgevla_cli.cli.common import echo_json, error_line, info, progress
from forgevla_cli.cli.options import (
    SEED_TYPE,
    FiniteFloatRange,
    default_workers,
    json_option,
    render_quality_option,
    workers_option,
)
from forgevla_cli.errors import EXIT_FAILURE, EXIT_OK, UsageError
from forgevla_cli.jobs.simulate import EpisodeOutcome, SimulateOptions, simulate
from forgevla_cli.sim.record import FORMATS
from forgevla_cli.sim.suites import get_suite

EXAMPLE = """\b
Examples:
  forgevla simulate --suite tabletop-reach --tasks 0,3,5 --episodes 30 --out site-a/logs --format ros1
  forgevla simulate --suite tabletop-reach --episodes 40 --out seed/ --annotated
  forgevla simulate --suite libero-goal --episodes 500 --out libero_goal/ --format hdf5 -j 2
Logs hold no instruction; the true task of each episode is in OUT/labels.json.
On libero-goal (LIBERO's own environments, in their venv: `make setup-libero`) episodes start from a
placement drawn with the seed, never an evaluation init state; the ROS logs hold both cameras at 10 Hz;
--format hdf5 writes LIBERO's own <task>_demo.hdf5 files (data/demo_N, frames upside down as LIBERO
stores them; the file names its task, so it is a labelled archive: read it back with `forgevla ingest
DIR --camera agentview_rgb --rotate-180`).
Re-running resumes: episodes already written are kept.
"""


@click.command("simulate", epilog=EXAMPLE)
@click.option("--suite", required=True, help="Task suite (see `forgevla suites`).")
@click.option("--tasks", default=None, metavar="LIST", help="Task indices, e.g. 0,3,5 or 0-4 [default: all].")
@click.option("--episodes", "-n", type=click.IntRange(min=1), required=True, help="Episodes to record.")
@click.option("--out", "-o", required=True, type=click.Path(path_type=Path), help="Output folder.")
@click.option(
    "--format",
    "fmt",
    type=click.Choice(FORMATS),
    default="ros2-mcap",
    show_default=True,
    help="Log format, one log per episode (libero-goal's hdf5: one LIBERO demo file per task).",
)
@click.option("--annotated", is_flag=True, help="Write a ready dataset with tasks instead of logs (a seed set).")
@click.option(
    "--obs",
    type=click.Choice(["image", "image+object-state"]),
    default="image",
    show_default=True,
    help="image+object-state also logs the privileged object positions (a simulation-only aid).",
)
@click.option(
    "--state",
    metavar="LAYOUT",
    help="The robot state an --annotated dataset holds: a layout of the suite (libero-goal: lerobot, the 8-D "
    "state of LeRobot's LIBERO datasets, or proprio, 16-D joints and eef pose) [default: the suite's first].",
)
@click.option("--seed", type=SEED_TYPE, default=0, show_default=True, help="Seeds every episode reproducibly.")
@render_quality_option
@click.option(
    "--noise",
    type=FiniteFloatRange(min=0),
    default=0.05,
    show_default=True,
    help="Gaussian action noise of the expert (so demonstrations differ).",
)
@workers_option("Episodes")
@json_option
def simulate_command(
    suite: str,
    tasks: str | None,
    episodes: int,
    out: Path,
    fmt: str,
    annotated: bool,
    obs: str,
    state: str | None,
    seed: int,
    render_quality: str,
    noise: float,
    workers: int | None,
    as_json: bool,
) -> None:
    """Roll out the scripted experts of a suite and record each episode as a robot log."""
    chosen = get_suite(suite).select(tasks)
    if state is not None:
        if not annotated:
            raise UsageError("--state is the layout of an --annotated dataset (logs hold every layout)")
        get_suite(suite).state_topics(state)  # an unknown layout: one line naming the suite's
    options = SimulateOptions(
        suite=suite,
        tasks=tuple(t.index for t in chosen),
        episodes=episodes,
        out=out,
        fmt=fmt,
        seed=seed,
        noise=noise,
        annotated=annotated,
        object_state=obs == "image+object-state",
        render_quality=render_quality,
        state=state,
    )
    failed = []
    with progress("simulate", "episodes") as bar:
        bar.start(episodes)
        ok = 0

        def on_episode(outcome: EpisodeOutcome) -> None:
            nonlocal ok
            if outcome.status == "failed":
                failed.append(outcome)
                error_line(f"episode {outcome.index} (task {outcome.task}, seed {outcome.seed}): {outcome.error}")
            ok += outcome.success
            bar.advance(1, f"expert success {ok}")

        report = simulate(options, workers=default_workers(workers), on_episode=on_episode)
    summary = report.to_dict()
    if as_json:
        echo_json(summary)
    else:
        rate = summary["expert_success_rate"]
        info(
            f"{summary['episodes_written']} episodes written, {summary['episodes_skipped']} already there, "
            f"{summary['episodes_failed']} failed; expert success "
            f"{'-' if rate is None else f'{rate:.0%}'} -> {out}"
        )
    raise SystemExit(EXIT_FAILURE if failed else EXIT_OK)
