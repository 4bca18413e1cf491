"""The ``tabletop-goal`` scenes: four coloured blocks and four coloured pads on the table.

``TabletopGoal`` keeps one arrangement (blocks and pads on a checkerboard of slots, jittered every
episode), as LIBERO-Goal does: every task starts from the same scene, so only the instruction ("put the
red block on the cyan pad") tells the sixteen goals apart. ``TabletopGoalShuffled`` deals the objects
over the slots in a new order every episode, which is harder than the paper's benchmark: the layout no
longer tells where each object is.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from robosuite.models.objects import BoxObject

from forgevla_cli.sim.goal_layout import (
    BLOCK_COLOURS,
    BLOCK_HALF,
    FIXED_ORDER,
    JITTER,
    PAD_COLOURS,
    PAD_HALF,
    PAD_THICK,
    SLOTS_X,
    SLOTS_Y,
    YAW_NOISE,
)
from forgevla_cli.sim.tabletop import TabletopEnv


class TabletopGoal(TabletopEnv):
    """Panda, four blocks (free) and four pads (fixed); the task is (block index, pad index)."""

    jitter = JITTER
    shuffle = False
    fixed_order = FIXED_ORDER
    camera_target = np.array([-0.03, 0.0, 0.81])
    camera_fovy = 44

    def __init__(self, fast_render: bool = True, **kwargs: Any) -> None:
        self.block, self.pad = 0, 0
        super().__init__(fast_render, **kwargs)

    def set_task(self, goal: dict[str, Any]) -> None:
        self.block, self.pad = int(goal["block"]), int(goal["pad"])

    def _make_objects(self) -> list[Any]:
        h = BLOCK_HALF
        blocks = [
            BoxObject(name=f"{c}_block", size=[h, h, h], rgba=list(rgba), density=400, friction=(1.5, 0.01, 0.001))
            for c, rgba in BLOCK_COLOURS.items()
        ]
        pads = [
            BoxObject(name=f"{c}_pad", size=[PAD_HALF, PAD_HALF, PAD_THICK], rgba=list(rgba), joints=None)
            for c, rgba in PAD_COLOURS.items()
        ]
        return blocks + pads

    def _slots(self) -> list[tuple[float, float]]:
        return [(x, y) for x in SLOTS_X for y in SLOTS_Y]

    def _place(self, slots: list[tuple[float, float]]) -> None:
        top = self.table_offset[2]
        n = len(BLOCK_COLOURS)
        for body, (x, y) in zip(self.body_ids[n:], slots[n:], strict=True):
            self.sim.model.body_pos[body] = [x, y, top + PAD_THICK]
        for block, (x, y) in zip(self.objects[:n], slots[:n], strict=True):
            self._free_pose(block, x, y, top + BLOCK_HALF + 0.001, self.rng.uniform(-YAW_NOISE, YAW_NOISE))

    def object_positions(self) -> np.ndarray:
        """8 x 3: the four block centres, then the four pad centres (privileged state)."""
        return np.array([self.sim.data.body_xpos[i] for i in self.body_ids])

    def _check_success(self) -> bool:
        """The block rests on the named pad (centre inside it, at rest height) and the gripper is clear."""
        n = len(BLOCK_COLOURS)
        block = self.sim.data.body_xpos[self.body_ids[self.block]]
        pad = self.sim.data.body_xpos[self.body_ids[n + self.pad]]
        inside = bool(np.all(np.abs(block[:2] - pad[:2]) < PAD_HALF))
        resting = bool(block[2] < pad[2] + PAD_THICK + 2 * BLOCK_HALF)
        clear = bool(np.linalg.norm(self.eef_pos() - block) > 0.06)
        return inside and resting and clear


class TabletopGoalShuffled(TabletopGoal):
    """The same objects dealt over the slots in a fresh order every episode."""

    shuffle = True
