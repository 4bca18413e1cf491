"""Policies stored in global checkpoints, behind the rollout :class:`~forgevla_cli.sim.rollout.Policy` API.

``state-mlp`` is the smallest policy kind: proprioception (and, in simulation, optionally the object
state) plus the instruction's index -> a chunk of normalised actions. The vision-language policies are
further kinds of the same interface.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from torch import nn

from forgevla_cli.errors import UsageError


class StateMLP(nn.Module):
    """[state, object state?, one-hot instruction] -> chunk x action_dim."""

    def __init__(
        self, state_dim: int, object_dim: int, num_instructions: int, action_dim: int, chunk: int, hidden: int = 128
    ) -> None:
        super().__init__()
        self.chunk, self.action_dim = chunk, action_dim
        self.net = nn.Sequential(
            nn.Linear(state_dim + object_dim + num_instructions, hidden),
            nn.ReLU(),
            nn.Linear(hidden, hidden),
            nn.ReLU(),
            nn.Linear(hidden, chunk * action_dim),
        )

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.net(features).view(-1, self.chunk, self.action_dim)


def build_policy(config: dict[str, Any], num_instructions: int) -> nn.Module:
    kind = config.get("kind")
    if kind == "state-mlp":
        return StateMLP(
            int(config["state_dim"]),
            int(config.get("object_dim", 0)),
            num_instructions,
            int(config["action_dim"]),
            int(config["chunk"]),
            int(config.get("hidden", 128)),
        )
    raise UsageError(f"unknown policy kind {kind!r}")


def new_checkpoint(
    instructions: list[str], config: dict[str, Any], norm: dict[str, Any], seed: int = 0
) -> dict[str, Any]:
    """A round-0 checkpoint with freshly initialised weights (seeded)."""
    from forgevla_cli.federated.checkpoint import FORMAT

    torch.manual_seed(seed)
    model = build_policy(config, len(instructions))
    params = {k: v.detach().clone() for k, v in model.state_dict().items()}
    return {
        "format": dict(FORMAT),
        "round": 0,
        "config": dict(config),
        "instructions": list(instructions),
        "params": params,
        "trainable": sorted(params),
        "bank": torch.zeros(len(instructions), 1),
        "norm": norm,
        "classifier_sha256": "",
        "parent_sha256": "",
    }


class CheckpointPolicy:
    """Rolls out the policy of a global checkpoint (actions are de-normalised with its statistics)."""

    def __init__(self, checkpoint: dict[str, Any]) -> None:
        self.config = checkpoint["config"]
        self.instructions: list[str] = checkpoint["instructions"]
        self.model = build_policy(self.config, len(self.instructions))
        self.model.load_state_dict(checkpoint["params"])
        self.model.eval()
        norm = checkpoint["norm"]
        self.state_mean = np.asarray(norm["state_mean"], dtype=np.float32)
        self.state_std = np.asarray(norm["state_std"], dtype=np.float32)
        self.action_mean = np.asarray(norm["action_mean"], dtype=np.float32)
        self.action_std = np.asarray(norm["action_std"], dtype=np.float32)
        self.needs_object_state = int(self.config.get("object_dim", 0)) > 0
        self.needs_images = False  # state-mlp reads proprioception only
        self.task_index = 0

    def reset(self, task: Any, rng: np.random.Generator) -> None:
        if task.instruction not in self.instructions:
            raise UsageError(f"the checkpoint does not know the instruction {task.instruction!r}")
        self.task_index = self.instructions.index(task.instruction)

    def act(self, obs: Any) -> npt.NDArray[np.float32]:
        onehot = np.zeros(len(self.instructions), dtype=np.float32)
        onehot[self.task_index] = 1.0
        parts = [(obs.state - self.state_mean) / self.state_std]
        if self.needs_object_state:
            parts.append(obs.object_state)
        parts.append(onehot)
        with torch.no_grad():
            out = self.model(torch.from_numpy(np.concatenate(parts)[None, :].astype(np.float32)))[0].numpy()
        return out * self.action_std + self.action_mean
