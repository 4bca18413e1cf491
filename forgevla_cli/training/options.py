"""A local round's options and their defaults, in one place for every caller (``forgevla local-round``,
the experiment, the Flower apps). Free of torch, so that command help stays fast."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

from forgevla_cli.config import options_from

COMPACT_LR_ENCODER = 3e-4
HF_LR_ENCODER = 1e-5  # LoRA on a pretrained VLM


@dataclass
class RoundOptions:
    """A local round's optimisation (paper Appendix: AdamW without weight decay, warmup, two rates)."""

    epochs: int = 5
    max_steps: int | None = None
    batch_size: int = 32
    lr_encoder: float = COMPACT_LR_ENCODER
    lr_decoder: float = 1e-4
    warmup_steps: int = 20
    alpha_cp: float = 0.2
    tau: float = 0.07
    prox_mu: float = 0.0
    shift: int = 4
    seed: int = 0


DEFAULTS = RoundOptions()


def default_lr_encoder(checkpoint: Mapping[str, Any]) -> float:
    """The encoder learning rate a local round uses unless told: lower for an hf backbone's LoRA."""
    return HF_LR_ENCODER if checkpoint["config"]["backbone"].get("kind") == "hf" else COMPACT_LR_ENCODER


def round_options(settings: Mapping[str, Any], checkpoint: Mapping[str, Any] | None = None) -> RoundOptions:
    """RoundOptions from a settings mapping (None: the default); without an ``lr_encoder`` the
    checkpoint's backbone chooses it."""
    options = options_from(RoundOptions, settings)
    if settings.get("lr_encoder") is None and checkpoint is not None:
        options = replace(options, lr_encoder=default_lr_encoder(checkpoint))
    return options
