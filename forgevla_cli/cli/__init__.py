"""The ``forgevla`` command: a thin click layer over the library (parse, call, render)."""

from __future__ import annotations

import os
import sys
from typing import Any

import click

from forgevla_cli import __version__
from forgevla_cli.cli.common import AppState, fail, terminate_as_interrupt
from forgevla_cli.errors import (
    EXIT_FAILURE,
    EXIT_INTERRUPTED,
    EXIT_TERMINATED,
    ForgevlaError,
    Terminated,
    os_error_line,
)

EPILOG = """\b
Files are written with the umask's mode (0644 under umask 022);
FORGEVLA_PRIVATE=1 in the environment writes them 0600.
\b
Shell completion (bash; use zsh_source / fish_source for zsh / fish):
  eval "$(_FORGEVLA_COMPLETE=bash_source forgevla)"
"""


COMMANDS = {
    "inspect": "inspection:inspect_command",
    "ingest": "ingest:ingest_command",
    "suites": "suites:suites_command",
    "simulate": "simulate:simulate_command",
    "evaluate": "evaluate:evaluate_command",
    "train-classifier": "train_classifier:train_classifier_command",
    "annotate": "annotate:annotate_command",
    "init": "init:init_command",
    "local-round": "local_round:local_round_command",
    "aggregate": "aggregate:aggregate_command",
    "diagnose": "diagnose:diagnose_command",
    "experiment": "experiment:experiment_command",
    "flower": "flower:flower",
}
"""Subcommand -> ``module:attribute`` under ``forgevla_cli.cli``, imported only when the command runs
(click's lazy-loading pattern), so ``forgevla aggregate`` does not pay for the simulator's or the log
readers' imports."""


class ForgevlaGroup(click.Group):
    """Loads subcommands lazily; maps library errors to one ``ERROR:`` line and their exit code."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted({*super().list_commands(ctx), *COMMANDS})

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name in COMMANDS and cmd_name not in self.commands:
            import importlib

            module, attr = COMMANDS[cmd_name].split(":")
            command = getattr(importlib.import_module(f"forgevla_cli.cli.{module}"), attr)
            self.add_command(command, cmd_name)
        return super().get_command(ctx, cmd_name)

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except ForgevlaError as err:
            fail(err)
        except BrokenPipeError:  # `forgevla ... | head`: the reader left; say nothing more
            sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - so that the interpreter's final flush is quiet
            sys.exit(EXIT_FAILURE)
        except OSError as err:  # the file system said no (not a folder, permission, disk full, a symlink loop)
            fail(ForgevlaError(os_error_line(err)))
        except KeyboardInterrupt as err:
            terminated = isinstance(err, Terminated)
            what = "terminated (SIGTERM)" if terminated else "interrupted"
            click.echo(f"{what}; finished work is kept and a re-run resumes", err=True)
            sys.exit(EXIT_TERMINATED if terminated else EXIT_INTERRUPTED)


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
    The federation (sites annotate and train; the server aggregates):
      forgevla train-classifier seed/ --out classifier.pt
      forgevla annotate logs/ --out triplets/
      forgevla init --seed-set seed/ --out global/global-0000.pt
      forgevla local-round triplets/ --out updates/site-a.pt
      forgevla aggregate updates/*.pt
      forgevla flower app flower-app/ --global global/     # the same on Flower
      forgevla diagnose global/ held-out/ --out diag/      # feature collapse
    \b
    The paper's experiment on a simulated suite, every method, resumable:
      forgevla experiment pipelines/experiments/tabletop-reach.toml --out exp/
    \b
    Simulation (benchmarks, sample archives, scoring):
      forgevla suites
      forgevla simulate --suite tabletop-reach --tasks 0,1,2 --episodes 30 --out logs/ --format ros1
      forgevla evaluate expert --suite tabletop-reach --episodes-per-task 20
    """
    ctx.obj = AppState(debug=debug, quiet=quiet)
    ctx.call_on_close(terminate_as_interrupt())
