"""The Flower run config (``[tool.flwr.app.config]``) and node config (``--node-config``), as typed
settings with the defaults of ``forgevla local-round`` and ``forgevla aggregate``.

Flower config values are flat TOML scalars, so an unset optional number is written as 0 (no step limit,
no norm limit, the backbone's default learning rate, the population estimated).
"""

from __future__ import annotations

import os
import socket
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from forgevla_cli.errors import ConfigError, UsageError
from forgevla_cli.federated.options import DEFAULTS as SERVER
from forgevla_cli.federated.options import aggregate_options
from forgevla_cli.training.options import DEFAULTS as LOCAL
from forgevla_cli.training.options import round_options
from forgevla_cli.validate import COUNT, NON_NEGATIVE_COUNT, POSITIVE, Bound, check_name, check_value

RUN_DEFAULTS: dict[str, bool | int | float | str] = {
    "num-server-rounds": 3,
    "global": "",  # the global checkpoint, or its folder (the latest global-NNNN.pt); absolute
    "updates": "",  # where the replies are kept as update files [default: flower-updates/ beside global]
    "fraction-train": 1.0,
    "min-nodes": 2,  # a round waits for this many connected sites
    "min-train-nodes": 1,
    "population-samples": 0,  # samples of all sites under client sampling; 0: estimated (sum n_i / p)
    "round-timeout": 3600.0,
    # forgevla aggregate
    "strategy": SERVER.strategy,
    "alpha-ag": SERVER.alpha_ag,
    "eps-ag": SERVER.eps_ag,
    "max-update-norm": 0.0,
    "clip-update-norm": 0.0,
    "server-opt": SERVER.server_opt,
    "server-lr": 0.0,  # the server optimiser's default
    "server-momentum": SERVER.server_momentum,
    "server-beta1": SERVER.server_beta1,
    "server-beta2": SERVER.server_beta2,
    "server-tau": SERVER.server_tau,
    "seed-set": "",  # the public seed set the server trains each aggregate on (forgevla aggregate --seed-set)
    "server-epochs": 2,  # its epochs per round, when seed-set is given (0: none)
    # forgevla local-round
    "epochs": LOCAL.epochs,
    "max-steps": 0,
    "batch-size": LOCAL.batch_size,
    "lr-encoder": 0.0,  # the backbone's default
    "lr-decoder": LOCAL.lr_decoder,
    "warmup-steps": LOCAL.warmup_steps,
    "alpha-cp": LOCAL.alpha_cp,
    "tau": LOCAL.tau,
    "prox-mu": LOCAL.prox_mu,
    "seed": LOCAL.seed,
}
"""Every run config key with its default (what ``forgevla flower app`` writes into the pyproject)."""

UNSET_AS_ZERO = frozenset(
    {"population-samples", "max-update-norm", "clip-update-norm", "max-steps", "lr-encoder", "server-lr"}
)
"""Optional numbers: 0 in the run config means unset (None in the options)."""
RENAMES = {"num-server-rounds": "rounds", "global": "global_path"}

NODE_KEYS = ("triplets", "global", "client", "threads")


def _get(config: Mapping[str, Any], key: str, kind: type, where: str) -> Any:
    value = config.get(key, RUN_DEFAULTS.get(key))
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
        raise ConfigError(f"{where}: {key} must be {kind.__name__}, not {value!r}")
    return value


RUN_BOUNDS: dict[str, Bound] = {
    "num-server-rounds": COUNT,
    "fraction-train": Bound(0, 1, low_open=True),
    "min-nodes": COUNT,
    "min-train-nodes": NON_NEGATIVE_COUNT,
    "round-timeout": POSITIVE,
    "server-epochs": NON_NEGATIVE_COUNT,
}
"""The Flower-only keys' ranges (the others are the options of local-round and aggregate, checked by
their own factories)."""


@dataclass(frozen=True)
class RunSettings:
    """What the ServerApp needs: rounds, sampling, where the checkpoints and update files go, and the
    options of the two steps (sent to the sites with every round, so that all train alike)."""

    rounds: int
    global_path: Path
    updates: Path | None
    fraction_train: float
    min_nodes: int
    min_train_nodes: int
    population_samples: int | None
    round_timeout: float
    strategy: str
    alpha_ag: float
    eps_ag: float
    max_update_norm: float | None
    clip_update_norm: float | None
    server_opt: str
    server_lr: float | None
    server_momentum: float
    server_beta1: float
    server_beta2: float
    server_tau: float
    seed_set: Path | None
    server_epochs: int
    epochs: int
    max_steps: int | None
    batch_size: int
    lr_encoder: float | None
    lr_decoder: float
    warmup_steps: int
    alpha_cp: float
    tau: float
    prox_mu: float
    seed: int

    @classmethod
    def from_config(cls, config: Mapping[str, Any], where: str = "run config") -> RunSettings:
        unknown = sorted(set(config) - set(RUN_DEFAULTS))
        if unknown:
            raise ConfigError(f"{where}: unknown key {unknown[0]!r}")
        f = {k: _get(config, k, type(v), where) for k, v in RUN_DEFAULTS.items()}
        if not f["global"]:
            raise ConfigError(f"{where}: global must name the global checkpoint (or its folder)")
        for key, bound in RUN_BOUNDS.items():
            if not bound.holds(f[key]):
                raise ConfigError(f"{where}: {key} must be {bound.describe()}, not {f[key]!r}")

        values: dict[str, Any] = {
            RENAMES.get(k, k.replace("-", "_")): (v or None) if k in UNSET_AS_ZERO else v for k, v in f.items()
        }
        values["global_path"] = Path(f["global"]).expanduser()
        values["updates"] = Path(f["updates"]).expanduser() if f["updates"] else None
        values["seed_set"] = Path(f["seed-set"]).expanduser() if f["seed-set"] else None

        def label(name: str) -> str:
            return f"{where}: {name.replace('_', '-')}"

        try:  # checked as forgevla local-round and aggregate check their flags (the participation
            # probability comes with each round's sampling)
            aggregate_options({**values, "population_samples": None}, label)
            round_options(values, None, label)
            if values["population_samples"] is not None:
                check_value(values["population_samples"], COUNT, label("population_samples"))
        except UsageError as err:
            raise ConfigError(str(err)) from err
        return cls(**values)


@dataclass(frozen=True)
class NodeSettings:
    """One site: its triplets, its copy of a global checkpoint of the federation (the parts that do not
    travel: model config, instructions, normalisation, frozen tensors), its id and torch threads."""

    triplets: Path
    global_path: Path
    client: str
    threads: int

    @classmethod
    def from_config(cls, config: Mapping[str, Any], where: str = "node config") -> NodeSettings:
        def text(key: str, default: str | None = None) -> str:
            value = config.get(key, default)
            if not isinstance(value, str) or not value.strip():
                raise ConfigError(f"{where}: {key} must be set, e.g. --node-config \"{key}='/path'\"")
            return value.strip()

        threads = config.get("threads", 0)
        if not isinstance(threads, int) or isinstance(threads, bool) or threads < 0:
            raise ConfigError(f"{where}: threads must be a non-negative integer, not {threads!r}")
        return cls(
            triplets=Path(text("triplets")).expanduser(),
            global_path=Path(text("global")).expanduser(),
            client=check_name(text("client", socket.gethostname()), f"{where}: client", ConfigError),
            threads=threads or os.cpu_count() or 1,
        )
