"""Scripted experts on privileged state, one per suite; a little action noise keeps demos apart."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from forgevla_cli.sim.reach_layout import HALF, OBJECTS
from forgevla_cli.sim.rollout import Observation
from forgevla_cli.sim.suites import Task

EEF = slice(9, 12)
STEP_M = 0.05  # the OSC controller moves up to 5 cm per unit action


class ReachExpert:
    """Above the target, then straight down onto its top, gripper closed (a proportional controller)."""

    needs_object_state = True

    def __init__(self, noise: float = 0.0) -> None:
        self.noise = noise
        self.target = 0
        self.rng = np.random.default_rng(0)

    def reset(self, task: Task, rng: np.random.Generator) -> None:
        self.target = int(task.goal["object"])
        self.rng = rng

    def act(self, obs: Observation) -> npt.NDArray[np.float32]:
        assert obs.object_state is not None
        objects = obs.object_state.reshape(len(OBJECTS), 3)
        eef = obs.state[EEF]
        top = objects[self.target] + np.array([0.0, 0.0, HALF])
        above = top + np.array([0.0, 0.0, 0.08])
        goal = above if np.linalg.norm((above - eef)[:2]) > 0.03 else top + np.array([0.0, 0.0, 0.005])
        action = np.zeros(7, dtype=np.float32)
        action[:3] = np.clip((goal - eef) / STEP_M, -1.0, 1.0)
        if self.noise:
            action[:3] += self.rng.normal(0.0, self.noise, 3)
        action[6] = 1.0
        return action[None, :]


def expert_for(suite_name: str, noise: float = 0.0) -> ReachExpert:
    """The scripted expert of a suite."""
    if suite_name == "tabletop-reach":
        return ReachExpert(noise)
    from forgevla_cli.errors import UsageError

    raise UsageError(f"suite {suite_name} has no scripted expert")
