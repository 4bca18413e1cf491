"""``forgevla evaluate``."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from forgevla_cli.cli.common import echo_json, info, progress
from forgevla_cli.cli.options import SEED_TYPE, default_workers, json_option, render_quality_option, workers_option
from forgevla_cli.errors import EXIT_INTERRUPTED, EXIT_OK, EXIT_TERMINATED, Terminated, UsageError
from forgevla_cli.fsutil import atomic_write_json
from forgevla_cli.jobs.evaluate import (
    EXPERT,
    MAX_ENVS_PER_WORKER,
    EvalOptions,
    RolloutOutcome,
    evaluate,
    evaluate_offline,
)
from forgevla_cli.sim.libero.tasks import parse_init_states
from forgevla_cli.sim.suites import get_suite

EXAMPLE = """\b
Examples:
  forgevla evaluate global-0010.pt --suite tabletop-reach --episodes-per-task 10
  forgevla evaluate expert --suite tabletop-reach --episodes-per-task 20 --json
  forgevla evaluate global-0010.pt --suite tabletop-reach --tasks 0,1 --video videos/
  forgevla evaluate global-0010.pt --offline held-out-triplets/
  forgevla evaluate global-0010.pt --suite libero-goal --init-states 40-49   # choosing (validation)
  forgevla evaluate global-0010.pt --suite libero-goal --init-states 0-9     # reporting (LeRobot's)
"""


@click.command("evaluate", epilog=EXAMPLE)
@click.argument("checkpoint")
@click.option("--suite", default=None, help="Task suite to roll out in (see `forgevla suites`).")
@click.option("--tasks", default=None, metavar="LIST", help="Task indices, e.g. 0,3,5 [default: all].")
@click.option(
    "--episodes-per-task",
    "-n",
    type=click.IntRange(min=1),
    default=None,
    help="Episodes per task [default: 10, or one per --init-states].",
)
@click.option("--seed", type=SEED_TYPE, default=0, show_default=True, help="Seeds the evaluation episodes.")
@render_quality_option
@click.option("--k", "ks", type=click.IntRange(min=1), multiple=True, help="Pass@K values [default: 1, 3, 5].")
@click.option(
    "--init-states",
    "init_states",
    default=None,
    metavar="LIST",
    help="LIBERO: the init states episodes start from, e.g. 0-9 (LeRobot's), 40-49 or 0-49 (the paper's 50) "
    "[default: 0, 1, ... one per episode].",
)
@click.option(
    "--soft-reset",
    is_flag=True,
    help="LIBERO: reuse the simulation between episodes (faster; not the benchmark's protocol, whose hard "
    "resets rebuild it every episode).",
)
@click.option(
    "--envs-per-worker",
    type=click.IntRange(1, MAX_ENVS_PER_WORKER),
    default=EvalOptions.envs_per_worker,
    show_default=True,
    help="LIBERO: environments each worker steps side by side, one policy call for them (same outcomes).",
)
@click.option(
    "--camera-size",
    type=click.IntRange(16, 480),
    default=None,
    help="LIBERO: render frames at this size [default: the checkpoint's input size].",
)
@click.option("--video", "video_dir", type=click.Path(path_type=Path), help="Save an MP4 of one episode per task.")
@click.option(
    "--offline",
    "offline",
    type=click.Path(path_type=Path),
    help="Instead of rollouts: action error on these held-out triplets (no simulator).",
)
@click.option(
    "--out",
    "out",
    type=click.Path(path_type=Path),
    default=Path("eval.json"),
    show_default=True,
    help="Where to write the report.",
)
@workers_option("Environments")
@json_option
def evaluate_command(
    checkpoint: str,
    suite: str | None,
    tasks: str | None,
    episodes_per_task: int,
    seed: int,
    render_quality: str,
    ks: tuple[int, ...],
    init_states: str | None,
    soft_reset: bool,
    envs_per_worker: int,
    camera_size: int | None,
    video_dir: Path | None,
    offline: Path | None,
    out: Path,
    workers: int | None,
    as_json: bool,
) -> None:
    """Score a global checkpoint (or `expert`, the scripted experts) by rollouts in simulation.

    Reports per-task and overall success rate and Pass@K (unbiased), episode lengths and wall time.
    """
    if offline is not None:
        if checkpoint == EXPERT:
            raise click.UsageError("--offline needs a checkpoint, not `expert`")
        report = evaluate_offline(Path(checkpoint), offline)
        atomic_write_json(out, report)
        if as_json:
            echo_json(report)
        else:
            info(
                f"offline action error on {report['predictions']} predictions: MSE {report['mse']:.5f}, "
                f"L1 {report['l1']:.5f} -> {out}"
            )
        raise SystemExit(EXIT_OK)
    if suite is None:
        raise click.UsageError("--suite is required for rollouts")
    chosen = get_suite(suite).select(tasks)
    states: tuple[int, ...] | None = None
    if init_states is not None:
        try:
            states = parse_init_states(init_states)
        except ValueError as err:
            raise UsageError(f"--init-states: {err}") from None
    if episodes_per_task is None:
        episodes_per_task = len(states) if states is not None else 10
    options = EvalOptions(
        suite=suite,
        tasks=tuple(t.index for t in chosen),
        episodes_per_task=episodes_per_task,
        seed=seed,
        ks=tuple(ks) or (1, 3, 5),
        video_dir=video_dir,
        render_quality=render_quality,
        init_states=states,
        hard_reset=not soft_reset,
        envs_per_worker=envs_per_worker,
        camera_size=camera_size,
    )
    try:
        with progress("evaluate", "episodes") as bar:
            bar.start(len(chosen) * options.episodes_per_task)
            wins = 0

            def on_episode(o: RolloutOutcome) -> None:
                nonlocal wins
                wins += o.success
                bar.advance(1, f"{wins} successes")

            def on_restart(message: str) -> None:
                click.echo(f"warning: {message}", err=True)

            report = evaluate(
                checkpoint, options, workers=default_workers(workers), on_episode=on_episode, on_restart=on_restart
            )
    except KeyboardInterrupt as err:  # episodes are scored together: none is kept for a re-run
        terminated = isinstance(err, Terminated)
        what = "terminated (SIGTERM)" if terminated else "interrupted"
        click.echo(f"{what}; nothing is kept: {out} is not written, and a re-run starts the evaluation over", err=True)
        sys.exit(EXIT_TERMINATED if terminated else EXIT_INTERRUPTED)
    atomic_write_json(out, report)
    if as_json:
        echo_json(report)
    else:
        for t in report["per_task"]:
            passk = "  ".join(f"pass@{k} {v:.2f}" for k, v in t["pass_at_k"].items())
            info(
                f"  {t['task']:>2} {t['instruction']:<28} success {t['success_rate']:.0%}  {passk}  "
                f"mean length {t['mean_length']:.1f}"
            )
        passk = "  ".join(f"pass@{k} {v:.2f}" for k, v in report["pass_at_k"].items())
        info(
            f"success rate {report['success_rate']:.1%}  {passk}  ({report['episodes']} episodes, "
            f"{report['wall_s']:.1f} s, {report['steps_per_s']} steps/s) -> {out}"
        )
    raise SystemExit(EXIT_OK)
