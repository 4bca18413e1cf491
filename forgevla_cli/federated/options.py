"""The server step's options and their defaults, in one place for every caller (``forgevla aggregate``,
the experiment, the Flower strategy). Free of torch, so that command help stays fast."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from forgevla_cli.config import options_from
from forgevla_cli.errors import UsageError
from forgevla_cli.validate import COUNT, NON_NEGATIVE, POSITIVE, Bound, check_bounds, flag_label

STRATEGIES = ("forgevla", "fedavg")
SERVER_OPTIMIZERS = ("sgd", "fedavgm", "fedadam", "fedyogi")
DEFAULT_SERVER_LR = {"sgd": 1.0, "fedavgm": 1.0, "fedadam": 0.1, "fedyogi": 0.01}
"""Flower's defaults (FedAvgM's server_learning_rate, FedAdam's and FedYogi's eta)."""


@dataclass(frozen=True)
class ServerOptConfig:
    kind: str = "sgd"
    lr: float = 1.0
    momentum: float = 0.9
    beta1: float = 0.9
    beta2: float = 0.99
    tau: float = 1e-3


@dataclass
class AggregateOptions:
    """How the server combines the updates (adaptive aggregation or FedAvg) and what it refuses or clips."""

    strategy: str = "forgevla"
    alpha_ag: float = 0.1
    eps_ag: float = 1e-8  # relative to the mean squared update norm (see math.scaled_eps)
    participation_prob: float | None = None
    population_samples: int | None = None
    max_update_norm: float | None = None
    clip_update_norm: float | None = None
    server_opt: str = "sgd"
    server_lr: float | None = None  # None: the optimiser's default (DEFAULT_SERVER_LR)
    server_momentum: float = 0.9
    server_beta1: float = 0.9
    server_beta2: float = 0.99
    server_tau: float = 1e-3


DEFAULTS = AggregateOptions()
BOUNDS: dict[str, Bound] = {
    "alpha_ag": POSITIVE,
    "eps_ag": NON_NEGATIVE,
    "participation_prob": Bound(0, 1, low_open=True),
    "population_samples": COUNT,
    "max_update_norm": POSITIVE,
    "clip_update_norm": POSITIVE,
    "server_lr": POSITIVE,
    "server_momentum": Bound(0, 1, high_open=True),
    "server_beta1": Bound(0, 1, high_open=True),
    "server_beta2": Bound(0, 1, high_open=True),
    "server_tau": POSITIVE,
}
"""The range of each option: the flags, the experiment config and the Flower run config check these."""

SERVER_LR_BOUNDS: dict[str, Bound] = {
    "sgd": Bound(0, 10, low_open=True),
    "fedavgm": Bound(0, 10, low_open=True),
    "fedadam": Bound(0, 1, low_open=True),
    "fedyogi": Bound(0, 1, low_open=True),
}
"""The server learning rate each optimiser accepts. sgd and FedAvgM step along the aggregate itself (lr 1:
the clients' mean step): beyond 10 times it a round extrapolates further than any sweep found useful
(pipelines/experiments: 3 beat 10). FedAdam and FedYogi normalise each coordinate, so lr is the weight
change per coordinate and round (FedAdam's first step is +-lr everywhere): 1 already moves every weight by
more than its initial scale (Flower's defaults: 0.1 and 0.01)."""
FEDAVGM_STEADY_MAX = 100.0
"""FedAvgM's momentum sums the aggregates: a steady round steps lr / (1 - momentum) times the aggregate
(10 at the defaults, lr 1 and momentum 0.9); beyond 100 times, momentum alone publishes absurd weights."""


def aggregate_options(settings: Mapping[str, Any], label: Callable[[str], str] = flag_label) -> AggregateOptions:
    """AggregateOptions from a settings mapping (None: the default), each value checked against
    :data:`BOUNDS` and for consistency (errors name the value by ``label``: a flag, a config key)."""
    options = options_from(AggregateOptions, settings)
    if options.strategy not in STRATEGIES:
        raise UsageError(f"{label('strategy')}: unknown strategy {options.strategy!r} (known: {', '.join(STRATEGIES)})")
    if options.server_opt not in SERVER_OPTIMIZERS:
        raise UsageError(
            f"{label('server_opt')}: unknown server optimiser {options.server_opt!r} "
            f"(known: {', '.join(SERVER_OPTIMIZERS)})"
        )
    check_bounds(options, BOUNDS, label)
    if options.server_lr is not None:
        bound = SERVER_LR_BOUNDS[options.server_opt]
        if not bound.holds(options.server_lr):
            raise UsageError(
                f"{label('server_lr')} of {options.server_opt} must be {bound.describe()}, not {options.server_lr!r}"
            )
    if options.server_opt == "fedavgm":
        lr = options.server_lr if options.server_lr is not None else DEFAULT_SERVER_LR["fedavgm"]
        steady = lr / (1 - options.server_momentum)
        if steady > FEDAVGM_STEADY_MAX * (1 + 1e-9):  # 10 / (1 - 0.9) is 100.00000000000001
            raise UsageError(
                f"{label('server_lr')} / (1 - {label('server_momentum')}) of fedavgm, its steady step in aggregates, "
                f"must be at most {FEDAVGM_STEADY_MAX:g}, not {steady:g}"
            )
    if options.population_samples is not None and options.participation_prob is None:
        raise UsageError(f"{label('population_samples')} needs {label('participation_prob')}")
    return options


def server_opt_config(options: AggregateOptions) -> ServerOptConfig:
    """The server optimiser of these options, its learning rate defaulting by kind."""
    lr = options.server_lr if options.server_lr is not None else DEFAULT_SERVER_LR[options.server_opt]
    return ServerOptConfig(
        options.server_opt, lr, options.server_momentum, options.server_beta1, options.server_beta2, options.server_tau
    )
