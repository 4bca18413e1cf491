"""``forgevla flower app DIR``: a ready Flower app folder for a federation.

The folder holds the ``pyproject.toml`` Flower reads (``[tool.flwr.app]``: components and the run config
with every option at its default), two one-line component modules that import forgevla's apps (so the
FAB Flower ships to the SuperLink holds no copy of the method), the ``flwr`` CLI's connection in
``.flwr/config.toml`` (Flower leaves ``.flwr/`` out of the FAB), an ``env.sh`` that keeps Flower off the
network, and a README with the commands. This module does not import flwr.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

from forgevla_cli import __version__
from forgevla_cli.errors import UsageError
from forgevla_cli.federated.checkpoint import resolve_global
from forgevla_cli.fsutil import atomic_write_bytes
from forgevla_cli.integrations.flower import FLWR_QUIET_ENV, FLWR_REQUIREMENT
from forgevla_cli.integrations.flower.settings import RUN_DEFAULTS, RunSettings

PACKAGE = "forgevla_flower"
CONNECTION = "forgevla"
DEFAULT_SUPERLINK = "127.0.0.1:9093"


def toml_value(value: bool | int | float | str) -> str:
    """A TOML scalar (JSON's string escapes are valid TOML basic strings)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    return json.dumps(value)


def parse_assignment(text: str) -> tuple[str, bool | int | float | str]:
    """``KEY=VALUE`` with a TOML value (``max-steps=20``, ``strategy="fedavg"``; a bare word is a string)."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or key not in RUN_DEFAULTS:
        known = ", ".join(RUN_DEFAULTS)
        raise UsageError(f"--set {text!r}: expected KEY=VALUE with KEY one of {known}")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    default = RUN_DEFAULTS[key]
    if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, bool | int | float | str):
        raise UsageError(f"--set {text!r}: the value must be a number, a boolean or a string")
    return key, value


def run_config(global_path: Path, values: dict[str, bool | int | float | str]) -> dict[str, bool | int | float | str]:
    """Every run config key: the defaults, the given values, ``global`` absolute; validated."""
    config = dict(RUN_DEFAULTS)
    config.update(values)
    resolve_global(global_path)  # a checkpoint, or a folder that holds one (the server takes its latest)
    config["global"] = str(global_path.expanduser().resolve())
    if config["updates"]:
        config["updates"] = str(Path(str(config["updates"])).expanduser().resolve())
    RunSettings.from_config(config, where="--set")
    return config


def pyproject(config: dict[str, bool | int | float | str]) -> str:
    lines = [
        "# A Flower app that runs a forgevla federation (written by `forgevla flower app`).",
        "# Flower needs forgevla installed where the SuperLink and the SuperNodes run: pip install 'forgevla[flower]'.",
        "[project]",
        'name = "forgevla-federation"',
        f'version = "{__version__}"',
        'description = "forgevla local rounds and aggregation on the Flower deployment engine"',
        'license = "Apache-2.0"',
        f'dependencies = ["forgevla[flower]=={__version__}", "{FLWR_REQUIREMENT}"]',
        "",
        "[tool.flwr.app]",
        'publisher = "forgevla"',
        "",
        "[tool.flwr.app.components]",
        f'serverapp = "{PACKAGE}.server_app:app"',
        f'clientapp = "{PACKAGE}.client_app:app"',
        "",
        "# Overridable per run: flwr run . forgevla --run-config 'num-server-rounds=5 fraction-train=0.5'",
        "# 0 means unset for max-steps, lr-encoder (the backbone's default), the norm limits and population-samples.",
        "[tool.flwr.app.config]",
    ]
    lines += [f"{key} = {toml_value(value)}" for key, value in config.items()]
    return "\n".join(lines) + "\n"


def connection(superlink: str) -> str:
    return (
        "# The flwr CLI's SuperLink connection; use it with FLWR_HOME set to this folder (see env.sh).\n"
        f'[superlink]\ndefault = "{CONNECTION}"\n\n[superlink.{CONNECTION}]\naddress = "{superlink}"\n'
        "insecure = true  # loopback or a private network only; see Flower's TLS guide otherwise\n"
    )


def env_sh(app: Path) -> str:
    lines = ["# source this file before running flower-superlink, flower-supernode or flwr"]
    lines += [f"export {k}={v}" for k, v in FLWR_QUIET_ENV.items()]
    lines.append(f"export FLWR_HOME={json.dumps(str(app / '.flwr'))}  # the flwr CLI's; give servers their own")
    return "\n".join(lines) + "\n"


def readme(app: Path, superlink: str) -> str:
    host, _, port = superlink.rpartition(":")
    return f"""# forgevla on Flower

Written by `forgevla flower app`. Every process below needs forgevla with its `flower` extra
(`pip install 'forgevla[flower]'`) and the environment of `env.sh` (telemetry and update checks off, a
private `FLWR_HOME`).

    source {app}/env.sh

The server (one SuperLink; it runs the ServerApp, which writes every global model as `global-NNNN.pt`):

    FLWR_HOME=$(mktemp -d) flower-superlink --insecure --host {host} --port {port} \\
        --disable-runtime-dependency-installation

One SuperNode per site, with its triplets and its copy of a global checkpoint of the federation (the
model config, instructions and frozen tensors; only trainable parameters travel):

    FLWR_HOME=$(mktemp -d) flower-supernode --insecure --superlink {superlink} --port 9094 \\
        --node-config "triplets='/data/site-a/triplets' global='/data/site-a/global' client='site-a'"

Then start the run (the connection is in `.flwr/config.toml`):

    flwr run {app} {CONNECTION} --stream
    flwr run {app} {CONNECTION} --stream --run-config 'num-server-rounds=5 fraction-train=0.5'

The run options are `[tool.flwr.app.config]` in `pyproject.toml`. Without `--insecure` the SuperLink and
SuperNodes need certificates (Flower's documentation: "Enable TLS connections").
"""


def write_app(
    folder: Path,
    global_path: Path,
    values: dict[str, bool | int | float | str] | None = None,
    superlink: str = DEFAULT_SUPERLINK,
    force: bool = False,
) -> list[Path]:
    """Write the app folder; refuses to replace a file unless ``force``. Returns the files written."""
    if ":" not in superlink:
        raise UsageError(f"--superlink {superlink!r}: expected HOST:PORT")
    config = run_config(global_path, values or {})
    app = folder.expanduser().resolve()
    files = {
        app / "pyproject.toml": pyproject(config),
        app / PACKAGE / "__init__.py": '"""forgevla\'s Flower apps (the method lives in forgevla_cli)."""\n',
        app / PACKAGE / "server_app.py": "from forgevla_cli.integrations.flower.server_app import app\n\n"
        '__all__ = ["app"]\n',
        app / PACKAGE / "client_app.py": "from forgevla_cli.integrations.flower.client_app import app\n\n"
        '__all__ = ["app"]\n',
        app / ".flwr" / "config.toml": connection(superlink),
        app / "env.sh": env_sh(app),
        app / "README.md": readme(app, superlink),
    }
    existing = [p for p in files if p.exists()]
    if existing and not force:
        raise UsageError(f"{existing[0]}: exists; use --force to replace the app's files")
    for path, text in files.items():
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(path, text.encode())
    return list(files)
