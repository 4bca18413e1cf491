"""The contrastive planning loss against a hand-computed InfoNCE."""

from __future__ import annotations

import math

import torch

from forgevla_cli.training.losses import contrastive_planning_loss


def test_cp_loss_is_infonce_over_the_bank() -> None:
    z = torch.tensor([[3.0, 0.0], [0.0, -2.0]])
    bank = torch.tensor([[1.0, 0.0], [0.0, 2.0], [-1.0, -1.0]])
    targets = torch.tensor([0, 2])
    tau = 0.5
    # sample 0: z^ = (1, 0); cosines with the bank rows 1, 0, -1/sqrt2
    # sample 1: z^ = (0, -1); cosines 0, -1, 1/sqrt2
    s = 1 / math.sqrt(2)
    rows = [([1.0, 0.0, -s], 0), ([0.0, -1.0, s], 2)]
    want = 0.0
    for cos, t in rows:
        logits = [c / tau for c in cos]
        want += -logits[t] + math.log(sum(math.exp(v) for v in logits))
    got = contrastive_planning_loss(z, bank, targets, tau)
    assert math.isclose(float(got), want / 2, rel_tol=1e-6)
    # scale-invariant in z and in the bank rows
    assert torch.isclose(contrastive_planning_loss(5 * z, 3 * bank, targets, tau), got)
