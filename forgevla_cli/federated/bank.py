"""The task bank U (M unit rows, one per instruction) that the contrastive planning loss pulls latents
towards: its first rows, before any client uploaded. Its refresh from the clients' per-task mean latents
is pure math (:func:`~forgevla_cli.federated.algebra.refresh_bank`)."""

from __future__ import annotations

import torch
from torch.nn import functional as F


def random_bank(m: int, d: int, seed: int) -> torch.Tensor:
    """M unit rows, orthonormal when M <= d (QR of a Gaussian matrix)."""
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(max(m, d), d, generator=g, dtype=torch.float64)
    if m <= d:
        q, _ = torch.linalg.qr(x.T)
        return q.T[:m].float().contiguous()
    return F.normalize(x[:m], dim=-1).float()


def bank_from_latents(protos: torch.Tensor, counts: torch.Tensor, fallback: torch.Tensor) -> torch.Tensor:
    """Normalised per-task mean latents; tasks without a sample keep the fallback row."""
    rows = F.normalize(protos.double(), dim=-1).float()
    return torch.where(counts[:, None] > 0, rows, fallback)
