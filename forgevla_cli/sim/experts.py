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
    needs_images = False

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


class GoalExpert:
    """Pick the block from above and place it on the pad: approach, descend, close, lift, carry, lower,
    open, retreat; each phase a proportional move with its own exit test."""

    needs_object_state = True
    needs_images = False
    LIFT = 0.14  # carry height above the table top
    CLOSE_STEPS = 8
    OPEN_STEPS = 6

    def __init__(self, noise: float = 0.0) -> None:
        self.noise = noise
        self.block, self.pad = 0, 0
        self.phase, self.count = "approach", 0
        self.rng = np.random.default_rng(0)

    def reset(self, task: Task, rng: np.random.Generator) -> None:
        self.block, self.pad = int(task.goal["block"]), int(task.goal["pad"])
        self.phase, self.count = "approach", 0
        self.rng = rng

    def act(self, obs: Observation) -> npt.NDArray[np.float32]:
        from forgevla_cli.sim.goal_layout import BLOCK_HALF, BLOCKS, PAD_THICK

        assert obs.object_state is not None
        objects = obs.object_state.reshape(-1, 3)
        block, pad = objects[self.block], objects[len(BLOCKS) + self.pad]
        eef = obs.state[EEF]
        table = pad[2] - PAD_THICK
        grip = -1.0
        if self.phase == "approach":
            goal = np.array([block[0], block[1], table + self.LIFT])
            if np.linalg.norm((goal - eef)[:2]) < 0.008:
                self.phase = "descend"
        if self.phase == "descend":
            goal = np.array([block[0], block[1], block[2] - 0.005])
            if eef[2] - goal[2] < 0.012:
                self.phase, self.count = "close", 0
        if self.phase == "close":
            goal, grip = np.array([block[0], block[1], block[2] - 0.005]), 1.0
            self.count += 1
            if self.count >= self.CLOSE_STEPS:
                self.phase = "lift"
        if self.phase == "lift":
            goal, grip = np.array([eef[0], eef[1], table + self.LIFT]), 1.0
            if goal[2] - eef[2] < 0.02:
                self.phase = "carry"
        if self.phase == "carry":
            goal, grip = np.array([pad[0], pad[1], table + self.LIFT]), 1.0
            if np.linalg.norm((goal - eef)[:2]) < 0.008:
                self.phase = "lower"
        if self.phase == "lower":
            goal, grip = np.array([pad[0], pad[1], pad[2] + PAD_THICK + BLOCK_HALF + 0.012]), 1.0
            if eef[2] - goal[2] < 0.01:
                self.phase, self.count = "open", 0
        if self.phase == "open":
            goal, grip = eef.copy(), -1.0
            self.count += 1
            if self.count >= self.OPEN_STEPS:
                self.phase = "retreat"
        if self.phase == "retreat":
            goal = np.array([eef[0], eef[1], table + self.LIFT])
        action = np.zeros(7, dtype=np.float32)
        action[:3] = np.clip((goal - eef) / STEP_M, -1.0, 1.0)
        if self.noise and self.phase in ("approach", "carry", "retreat"):
            action[:3] += self.rng.normal(0.0, self.noise, 3)
        action[6] = grip
        return action[None, :]


def expert_for(suite_name: str, noise: float = 0.0) -> ReachExpert | GoalExpert:
    """The scripted expert of a suite."""
    if suite_name.startswith("tabletop-reach"):
        return ReachExpert(noise)
    if suite_name.startswith("tabletop-goal"):
        return GoalExpert(noise)
    from forgevla_cli.errors import UsageError

    raise UsageError(f"suite {suite_name} has no scripted expert")
