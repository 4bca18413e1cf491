"""Server optimisers over the aggregated update (FedOpt, Reddi et al. 2021), as Flower's ``FedAvgM``,
``FedAdam`` and ``FedYogi`` define them, composable with either aggregation rule: the aggregate
delta = sum_j beta_j g_j (FedAvg's mean or eq. 6) is the pseudo-gradient the server steps along.

- ``sgd``: theta + lr * delta (lr 1: the aggregate as it is);
- ``fedavgm``: m = momentum * m - delta (m = -delta at its first step), theta - lr * m;
- ``fedadam``: m = b1 m + (1 - b1) delta, v = b2 v + (1 - b2) delta^2,
  theta + lr sqrt(1 - b2^(t+1)) / (1 - b1^(t+1)) * m / (sqrt(v) + tau), t the optimiser's step (1, 2, ...);
- ``fedyogi``: m as Adam, v = v - (1 - b2) delta^2 sign(v - delta^2), theta + lr * m / (sqrt(v) + tau).

The moments live in the global checkpoint (``server_state``: tensors, read with weights_only and
validated like the rest), so a server that stops and starts again continues exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import torch

from forgevla_cli.federated.options import ServerOptConfig

MOMENTS = {"sgd": (), "fedavgm": ("m",), "fedadam": ("m", "v"), "fedyogi": ("m", "v")}


def step_tensor(
    cfg: ServerOptConfig, t: int, theta: torch.Tensor, delta: torch.Tensor, moments: dict[str, torch.Tensor]
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """One tensor's new value and moments (float64 math, returned in the parameter's dtype); ``moments``
    empty at the optimiser's first step ``t = 1``."""
    x, d = theta.double(), delta.double()
    if cfg.kind == "sgd":
        return (x + cfg.lr * d).to(theta.dtype), {}
    if cfg.kind == "fedavgm":
        m = cfg.momentum * moments["m"].double() - d if "m" in moments else -d
        return (x - cfg.lr * m).to(theta.dtype), {"m": m.to(theta.dtype)}
    m = cfg.beta1 * moments.get("m", torch.zeros_like(x)).double() + (1 - cfg.beta1) * d
    v0 = moments.get("v", torch.zeros_like(x)).double()
    if cfg.kind == "fedadam":
        v = cfg.beta2 * v0 + (1 - cfg.beta2) * d * d
        lr = cfg.lr * math.sqrt(1 - cfg.beta2 ** (t + 1)) / (1 - cfg.beta1 ** (t + 1))
    elif cfg.kind == "fedyogi":
        v = v0 - (1 - cfg.beta2) * d * d * torch.sign(v0 - d * d)
        lr = cfg.lr
    else:
        raise ValueError(f"unknown server optimiser {cfg.kind!r}")
    new = x + lr * m / (v.sqrt() + cfg.tau)
    return new.to(theta.dtype), {"m": m.to(theta.dtype), "v": v.to(theta.dtype)}


@dataclass
class ServerOptimizer:
    """Steps every trainable tensor of a round; reads the moments of the checkpoint's ``server_state``
    when it was written by the same optimiser (else starts afresh: ``reset``) and collects the new ones."""

    cfg: ServerOptConfig
    previous: dict[str, Any] | None = None
    step: int = field(init=False)
    reset: bool = field(init=False)
    moments: dict[str, dict[str, torch.Tensor]] = field(init=False, default_factory=dict)
    step_sq: float = field(init=False, default=0.0)

    def __post_init__(self) -> None:
        prev = self.previous
        same = prev is not None and prev.get("optimizer") == self.cfg.kind
        self.reset = prev is not None and not same
        self.step = int(prev["step"]) + 1 if same and prev is not None else 1
        self._old: dict[str, dict[str, torch.Tensor]] = (
            {k: dict(prev[k]) for k in MOMENTS[self.cfg.kind]} if same and prev is not None else {}
        )

    def apply(self, name: str, theta: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
        old = {k: self._old[k][name] for k in self._old if name in self._old[k]}
        new, moments = step_tensor(self.cfg, self.step, theta, delta, old)
        for k, value in moments.items():
            self.moments.setdefault(k, {})[name] = value.contiguous()
        self.step_sq += float(((new.double() - theta.double()) ** 2).sum())
        return new

    def state(self) -> dict[str, Any] | None:
        """What the next checkpoint carries: None for sgd (nothing to remember)."""
        if self.cfg.kind == "sgd":
            return None
        return {"optimizer": self.cfg.kind, "step": self.step, **self.moments}

    def report(self) -> dict[str, Any]:
        return {
            "server_opt": self.cfg.kind,
            "server_lr": self.cfg.lr,
            "server_step": self.step,
            "server_state_reset": self.reset,
            "server_step_norm": math.sqrt(self.step_sq),
        }
