"""A local round's options and their defaults, in one place for every caller (``forgevla local-round``,
the experiment, the Flower apps). Free of torch, so that command help stays fast."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import Any

from forgevla_cli.config import options_from
from forgevla_cli.errors import UsageError
from forgevla_cli.validate import (
    COUNT,
    NON_NEGATIVE,
    NON_NEGATIVE_COUNT,
    POSITIVE,
    SEED,
    Bound,
    check_bounds,
    flag_label,
)

COMPACT_LR_ENCODER = 1e-3
HF_LR_ENCODER = 1e-5  # LoRA on a pretrained VLM
SCHEDULES = ("constant", "cosine")


@dataclass
class RoundOptions:
    """A local round's optimisation (paper Appendix: AdamW without weight decay, warmup, two rates)."""

    # the defaults are the measured recipe (the reach-recipe grids, pipelines/experiments/RESULTS.md): one
    # epoch per round at 1e-3, a short warmup; three epochs per round drift, whatever the server does
    epochs: int = 1
    max_steps: int | None = None
    batch_size: int = 32
    lr_encoder: float = COMPACT_LR_ENCODER
    lr_decoder: float = 1e-3
    warmup_steps: int = 5
    alpha_cp: float = 0.2
    tau: float = 0.07
    prox_mu: float = 0.0
    shift: int = 4
    seed: int = 0
    schedule: str = "constant"  # within the round, after the warmup: constant, or cosine down to 0
    round_decay: float = 1.0  # the round's learning rates are lr * round_decay ** round
    # the part of the cosine (0 = its top, 1 = its end at 0) a cosine round runs through: all of it by
    # default; a cooldown over K rounds gives round j of them [j / K, (j + 1) / K]
    cosine_start: float = 0.0
    cosine_end: float = 1.0


DEFAULTS = RoundOptions()
BOUNDS: dict[str, Bound] = {
    "epochs": COUNT,
    "max_steps": COUNT,
    "batch_size": COUNT,
    "lr_encoder": POSITIVE,
    "lr_decoder": POSITIVE,
    "warmup_steps": NON_NEGATIVE_COUNT,
    "alpha_cp": NON_NEGATIVE,
    "tau": POSITIVE,
    "prox_mu": NON_NEGATIVE,
    "shift": NON_NEGATIVE_COUNT,
    "seed": SEED,
    "round_decay": Bound(0, 1, low_open=True),
    "cosine_start": Bound(0, 1),
    "cosine_end": Bound(0, 1),
}
"""The range of each option: the flags, the experiment config and the Flower run config check these."""


def default_lr_encoder(policy_config: Mapping[str, Any]) -> float:
    """The encoder learning rate a local round uses unless told: lower for an hf backbone's LoRA."""
    return HF_LR_ENCODER if policy_config["backbone"].get("kind") == "hf" else COMPACT_LR_ENCODER


def round_options(
    settings: Mapping[str, Any],
    policy_config: Mapping[str, Any] | None = None,
    label: Callable[[str], str] = flag_label,
) -> RoundOptions:
    """RoundOptions from a settings mapping (None: the default), each value checked against
    :data:`BOUNDS` (errors name it by ``label``: a flag, a config key); without an ``lr_encoder`` the
    checkpoint's policy config (its backbone) chooses it."""
    options = options_from(RoundOptions, settings)
    check_bounds(options, BOUNDS, label)
    if options.schedule not in SCHEDULES:
        raise UsageError(
            f"{label('schedule')}: unknown learning-rate schedule {options.schedule!r} (known: {', '.join(SCHEDULES)})"
        )
    if options.cosine_start >= options.cosine_end:
        raise UsageError(
            f"{label('cosine_start')}: {options.cosine_start:g} must be below "
            f"{label('cosine_end')} ({options.cosine_end:g})"
        )
    if settings.get("lr_encoder") is None and policy_config is not None:
        options = replace(options, lr_encoder=default_lr_encoder(policy_config))
    return options


def for_round(options: RoundOptions, round_index: int) -> RoundOptions:
    """The options of global round ``round_index``: both learning rates times ``round_decay ** round``."""
    if options.round_decay == 1.0:
        return options
    scale = options.round_decay**round_index
    return replace(options, lr_encoder=options.lr_encoder * scale, lr_decoder=options.lr_decoder * scale)
