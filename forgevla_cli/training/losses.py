"""Training losses: the contrastive planning loss of the local round (paper eq. 5)."""

from __future__ import annotations

import torch
from torch.nn import functional as F


def contrastive_planning_loss(z: torch.Tensor, bank: torch.Tensor, targets: torch.Tensor, tau: float) -> torch.Tensor:
    """InfoNCE of each latent against the task bank: cross-entropy of (z^ . u^_m / tau) over the M rows,
    the sample's own task the positive. ``z`` B x d, ``bank`` M x d (fixed during a round), ``targets`` B.
    The caller scales it by alpha_CP."""
    logits = F.normalize(z, dim=-1) @ F.normalize(bank, dim=-1).T / tau
    return F.cross_entropy(logits, targets)
