"""The server step's options and their defaults, in one place for every caller (``forgevla aggregate``,
the experiment, the Flower strategy). Free of torch, so that command help stays fast."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from forgevla_cli.config import options_from
from forgevla_cli.errors import UsageError

STRATEGIES = ("forgevla", "fedavg")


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


DEFAULTS = AggregateOptions()


def aggregate_options(settings: Mapping[str, Any]) -> AggregateOptions:
    """AggregateOptions from a settings mapping (None: the default), checked for consistency."""
    options = options_from(AggregateOptions, settings)
    if options.strategy not in STRATEGIES:
        raise UsageError(f"unknown strategy {options.strategy!r} (known: {', '.join(STRATEGIES)})")
    if options.population_samples is not None and options.participation_prob is None:
        raise UsageError("--population-samples needs --participation-prob")
    return options
