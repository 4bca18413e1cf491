"""An untrained LIBERO-Goal checkpoint for rollout tests (seeded fresh weights, no seed set needed): both
cameras, a 64 x 64 compact backbone, ``state_delta``, the state layout asked for (8-D LeRobot or 16-D
proprioception). Its actions move the arm (unit normalisation, random weights), so episodes from
different init states end in different states: what the sameness tests compare."""

from __future__ import annotations

from pathlib import Path

from forgevla_cli.federated.checkpoint import fresh_checkpoint, save_checkpoint
from forgevla_cli.models.backbones import parse_backbone
from forgevla_cli.models.policy import policy_config
from forgevla_cli.sim.libero.client import CAMERAS
from forgevla_cli.sim.libero.tasks import LIBERO_GOAL


def untrained_checkpoint(path: Path, state_dim: int = 8, seed: int = 0, cameras: tuple[str, ...] = CAMERAS) -> Path:
    config = policy_config(parse_backbone("compact"), state_dim, 7, list(cameras), state_delta=True)
    norm = {
        "state_mean": [0.0] * state_dim,
        "state_std": [1.0] * state_dim,
        "action_mean": [0.0] * 7,
        "action_std": [0.5] * 6 + [1.0],
    }
    instructions = [instruction for _, instruction, _ in LIBERO_GOAL]
    save_checkpoint(path, fresh_checkpoint(instructions, config, norm, seed))
    return path
