"""The ``tabletop-reach`` scenes: ten large coloured objects (five colours, cube or ball) on the table.

``TabletopReach`` keeps one arrangement (jittered every episode), as LIBERO-Goal keeps one scene: every
task starts from the same frame, so only the instruction ("touch the red ball") tells the task.
``TabletopReachShuffled`` deals the objects over the slots in a new order every episode, so the policy
must also find the named object in the image. A close camera sees the whole workspace.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from robosuite.models.objects import BallObject, BoxObject

from forgevla_cli.sim.reach_layout import (
    COLOURS,
    FIXED_ORDER,
    HALF,
    JITTER,
    OBJECTS,
    SLOTS_X,
    SLOTS_Y,
    TOUCH_XY,
    TOUCH_Z,
)
from forgevla_cli.sim.tabletop import TabletopEnv


class TabletopReach(TabletopEnv):
    """Panda at a table with ten objects; ``target`` (an index into :data:`OBJECTS`) is set per episode."""

    jitter = JITTER
    shuffle = False
    fixed_order = FIXED_ORDER

    def __init__(self, fast_render: bool = True, **kwargs: Any) -> None:
        self.target = 0
        super().__init__(fast_render, **kwargs)

    def set_task(self, goal: dict[str, Any]) -> None:
        self.target = int(goal["object"])

    def _make_objects(self) -> list[Any]:
        objects: list[Any] = []
        for name in OBJECTS:
            colour, shape = name.split("_")
            rgba = list(COLOURS[colour])
            if shape == "cube":
                objects.append(BoxObject(name=name, size=[HALF, HALF, HALF], rgba=rgba, density=300))
            else:
                objects.append(BallObject(name=name, size=[HALF], rgba=rgba, density=300))
        return objects

    def _slots(self) -> list[tuple[float, float]]:
        return [(x, y) for x in SLOTS_X for y in SLOTS_Y]

    def _place(self, slots: list[tuple[float, float]]) -> None:
        for obj, (x, y) in zip(self.objects, slots, strict=True):
            z = self.table_offset[2] + HALF + 0.001
            self._free_pose(obj, x, y, z, self.rng.uniform(-np.pi, np.pi))

    def object_positions(self) -> np.ndarray:
        """10 x 3 centres of the objects (privileged state)."""
        return np.array([self.sim.data.body_xpos[i] for i in self.body_ids])

    def _check_success(self) -> bool:
        """The gripper tip is on the target: within 2.5 cm sideways and 2 cm above its top."""
        top = self.object_positions()[self.target] + np.array([0.0, 0.0, HALF])
        gap = self.eef_pos() - top
        return bool(np.linalg.norm(gap[:2]) < TOUCH_XY and -0.01 < gap[2] < TOUCH_Z)


class TabletopReachShuffled(TabletopReach):
    """The same objects dealt over the slots in a fresh order every episode."""

    shuffle = True
