"""``forgevla flower``: run the federation on Flower's deployment engine (the ``flower`` extra)."""

from __future__ import annotations

from pathlib import Path

import click

from forgevla_cli.cli.common import echo_json, info
from forgevla_cli.cli.options import FiniteFloatRange, json_option

APP_EXAMPLE = """\b
Examples:
  forgevla flower app flower-app/ --global server/global/
  forgevla flower app flower-app/ --global server/global/ --rounds 10 --fraction-train 0.5
  forgevla flower app flower-app/ --global server/global/ --set max-steps=20 --set strategy=fedavg
  forgevla flower app flower-app/ --global server/global/ --superlink 10.0.0.5:9093 --force

\b
Then (see DIR/README.md):
  source flower-app/env.sh
  FLWR_HOME=$(mktemp -d) flower-superlink --insecure --host 127.0.0.1 --port 9093 \\
      --disable-runtime-dependency-installation
  FLWR_HOME=$(mktemp -d) flower-supernode --insecure --superlink 127.0.0.1:9093 --port 9094 \\
      --node-config "triplets='/data/site-a/triplets' global='/data/site-a/global' client='site-a'"
  flwr run flower-app/ forgevla --stream
"""


@click.group("flower")
def flower() -> None:
    """Run the same federation on Flower's deployment engine (pip install 'forgevla[flower]').

    The ClientApp runs the train step of `forgevla local-round`, the ServerApp the aggregation and bank
    refresh of `forgevla aggregate`; every global model is written as global-NNNN.pt.
    """


@flower.command("app", epilog=APP_EXAMPLE)
@click.argument("folder", metavar="DIR", type=click.Path(file_okay=False, path_type=Path))
@click.option(
    "--global",
    "global_path",
    required=True,
    type=click.Path(exists=True, path_type=Path),
    help="The global checkpoint, or its folder (each run starts from its latest global-NNNN.pt).",
)
@click.option("--rounds", type=click.IntRange(min=1), default=3, show_default=True, help="num-server-rounds.")
@click.option(
    "--fraction-train",
    type=FiniteFloatRange(0, 1, min_open=True),
    default=1.0,
    show_default=True,
    help="Sites sampled per round (weights w_i / p; unbiased with population-samples).",
)
@click.option("--superlink", default="127.0.0.1:9093", show_default=True, help="HOST:PORT the flwr CLI connects to.")
@click.option("--set", "assignments", metavar="KEY=VALUE", multiple=True, help="Any other run config value.")
@click.option("--force", is_flag=True, help="Replace the app's files if DIR holds them.")
@json_option
def app_command(
    folder: Path,
    global_path: Path,
    rounds: int,
    fraction_train: float,
    superlink: str,
    assignments: tuple[str, ...],
    force: bool,
    as_json: bool,
) -> None:
    """Write a ready Flower app to DIR: pyproject.toml ([tool.flwr.app] components and run config),
    the component modules, the flwr CLI's connection (.flwr/config.toml), env.sh and a README."""
    from forgevla_cli.integrations.flower.appdir import parse_assignment, write_app

    values: dict[str, bool | int | float | str] = {"num-server-rounds": rounds, "fraction-train": fraction_train}
    values.update(parse_assignment(a) for a in assignments)
    files = write_app(folder, global_path, values, superlink=superlink, force=force)
    if as_json:
        echo_json({"app": str(folder.resolve()), "files": [str(p) for p in files]})
        return
    for path in files:
        info(f"  {path}")
    info(f"Flower app -> {folder}; next: see {folder / 'README.md'}")
