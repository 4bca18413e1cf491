"""The ``forgevla`` command: a thin click layer over the library (parse, call, render)."""

from __future__ import annotations

import sys
from typing import Any

import click

from forgevla_cli import __version__
from forgevla_cli.cli.common import AppState, fail
from forgevla_cli.errors import ForgevlaError

EPILOG = """\b
Shell completion (bash; use zsh_source / fish_source for zsh / fish):
  eval "$(_FORGEVLA_COMPLETE=bash_source forgevla)"
"""


class ForgevlaGroup(click.Group):
    """Maps library errors to one ``ERROR:`` line and their exit code."""

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except ForgevlaError as err:
            fail(err)
        except KeyboardInterrupt:
            click.echo("interrupted; finished work is kept and a re-run resumes", err=True)
            sys.exit(130)


@click.group(cls=ForgevlaGroup, epilog=EPILOG, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, "--version", prog_name="forgevla")
@click.option("--debug", is_flag=True, help="Show tracebacks for errors.")
@click.option("-q", "--quiet", is_flag=True, help="No progress bars or notes on stderr.")
@click.pass_context
def main(ctx: click.Context, debug: bool, quiet: bool) -> None:
    """Train a shared vision-language-action policy across robot sites from their own logs.

    \b
    A site:
      forgevla inspect logs/
      forgevla ingest logs/ --out episodes/
    \b
    \b
    The federation (sites annotate and train; the server aggregates):
      forgevla train-classifier seed/ --out classifier.pt
      forgevla annotate logs/ --out triplets/
      forgevla init --seed-set seed/ --out global/global-0000.pt
      forgevla local-round triplets/ --out updates/site-a.pt
      forgevla aggregate updates/*.pt
    \b
    Simulation (benchmarks, sample archives, scoring):
      forgevla suites
      forgevla simulate --suite tabletop-reach --tasks 0,1,2 --episodes 30 --out logs/ --format ros1
      forgevla evaluate expert --suite tabletop-reach --episodes-per-task 20
    """
    ctx.obj = AppState(debug=debug, quiet=quiet)


def _register() -> None:
    from forgevla_cli.cli.aggregate import aggregate_command
    from forgevla_cli.cli.annotate import annotate_command
    from forgevla_cli.cli.evaluate import evaluate_command
    from forgevla_cli.cli.ingest import ingest_command
    from forgevla_cli.cli.init import init_command
    from forgevla_cli.cli.inspect import inspect_command
    from forgevla_cli.cli.local_round import local_round_command
    from forgevla_cli.cli.simulate import simulate_command
    from forgevla_cli.cli.suites import suites_command
    from forgevla_cli.cli.train_classifier import train_classifier_command

    main.add_command(inspect_command)
    main.add_command(ingest_command)
    main.add_command(suites_command)
    main.add_command(simulate_command)
    main.add_command(evaluate_command)
    main.add_command(train_classifier_command)
    main.add_command(annotate_command)
    main.add_command(init_command)
    main.add_command(local_round_command)
    main.add_command(aggregate_command)


_register()
