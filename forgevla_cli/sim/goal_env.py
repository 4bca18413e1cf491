"""The ``tabletop-goal`` scene: four coloured blocks and four coloured pads shuffled over the table.

Every episode places all blocks and pads on jittered slots in a new order, so the first frame never
tells the task; only the instruction ("put the red block on the cyan pad") does: sixteen goals in one
scene, the LIBERO-Goal situation.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from robosuite.environments.manipulation.manipulation_env import ManipulationEnv
from robosuite.models.arenas import TableArena
from robosuite.models.objects import BoxObject
from robosuite.models.tasks import ManipulationTask

from forgevla_cli.sim.goal_layout import (
    BLOCK_COLOURS,
    BLOCK_HALF,
    CAMERA,
    JITTER,
    PAD_COLOURS,
    PAD_HALF,
    PAD_THICK,
    SLOTS_X,
    SLOTS_Y,
    YAW_NOISE,
)
from forgevla_cli.sim.render import fast_model_visuals, fast_scene_flags, look_at_quat


class TabletopGoal(ManipulationEnv):
    """Panda, four blocks (free) and four pads (fixed); the task is (block index, pad index)."""

    def __init__(self, fast_render: bool = True, **kwargs: Any) -> None:
        self.table_full_size = (0.8, 0.8, 0.05)
        self.table_offset = np.array((0.0, 0.0, 0.8))
        self.fast_render = fast_render
        self.block, self.pad = 0, 0
        kwargs.setdefault("robots", "Panda")
        kwargs.setdefault("use_camera_obs", False)
        kwargs.setdefault("has_renderer", False)
        kwargs.setdefault("has_offscreen_renderer", True)
        kwargs.setdefault("control_freq", 20)
        kwargs.setdefault("horizon", 10_000)
        kwargs.setdefault("ignore_done", True)
        kwargs.setdefault("hard_reset", False)
        super().__init__(**kwargs)

    def set_task(self, goal: dict[str, Any]) -> None:
        self.block, self.pad = int(goal["block"]), int(goal["pad"])

    def reward(self, action: Any = None) -> float:
        return float(self._check_success())

    def _load_model(self) -> None:
        super()._load_model()
        xpos = self.robots[0].robot_model.base_xpos_offset["table"](self.table_full_size[0])
        self.robots[0].robot_model.set_base_xpos(xpos)
        arena = TableArena(table_full_size=self.table_full_size, table_offset=self.table_offset)
        arena.set_origin([0, 0, 0])
        pos = np.array([0.42, 0.0, 1.3])
        arena.set_camera(CAMERA, pos, look_at_quat(pos, np.array([-0.03, 0.0, 0.81])), {"fovy": "44"})
        h = BLOCK_HALF
        self.blocks = [
            BoxObject(name=f"{c}_block", size=[h, h, h], rgba=list(rgba), density=400, friction=(1.5, 0.01, 0.001))
            for c, rgba in BLOCK_COLOURS.items()
        ]
        self.pads = [
            BoxObject(name=f"{c}_pad", size=[PAD_HALF, PAD_HALF, PAD_THICK], rgba=list(rgba), joints=None)
            for c, rgba in PAD_COLOURS.items()
        ]
        self.model = ManipulationTask(
            mujoco_arena=arena,
            mujoco_robots=[r.robot_model for r in self.robots],
            mujoco_objects=self.blocks + self.pads,
        )

    def _initialize_sim(self, xml_string: str | None = None) -> None:
        super()._initialize_sim(xml_string)
        if self.fast_render:
            fast_model_visuals(self.sim)

    def _setup_references(self) -> None:
        super()._setup_references()
        self.block_ids = [self.sim.model.body_name2id(b.root_body) for b in self.blocks]
        self.pad_ids = [self.sim.model.body_name2id(p.root_body) for p in self.pads]

    def _reset_internal(self) -> None:
        super()._reset_internal()
        if self.fast_render:
            fast_scene_flags(self.sim)
        slots = [(x, y) for x in SLOTS_X for y in SLOTS_Y]
        order = self.rng.permutation(len(slots))
        top = self.table_offset[2]
        for k, body in zip(order[4:], self.pad_ids, strict=True):
            x, y = slots[k]
            self.sim.model.body_pos[body] = [
                x + self.rng.uniform(-JITTER, JITTER),
                y + self.rng.uniform(-JITTER, JITTER),
                top + PAD_THICK,
            ]
        for k, block in zip(order[:4], self.blocks, strict=True):
            x, y = slots[k]
            yaw = self.rng.uniform(-YAW_NOISE, YAW_NOISE)
            quat = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
            pos = [
                x + self.rng.uniform(-JITTER, JITTER),
                y + self.rng.uniform(-JITTER, JITTER),
                top + BLOCK_HALF + 0.001,
            ]
            self.sim.data.set_joint_qpos(block.joints[0], np.concatenate([pos, quat]))
        self.sim.forward()

    def object_positions(self) -> np.ndarray:
        """8 x 3: the four block centres, then the four pad centres (privileged state)."""
        return np.array([self.sim.data.body_xpos[i] for i in self.block_ids + self.pad_ids])

    def eef_pos(self) -> np.ndarray:
        return np.array(self.sim.data.site_xpos[self.robots[0].eef_site_id["right"]])

    def _check_success(self) -> bool:
        """The block rests on the named pad (centre inside it, at rest height) and the gripper is clear."""
        block = self.sim.data.body_xpos[self.block_ids[self.block]]
        pad = self.sim.data.body_xpos[self.pad_ids[self.pad]]
        inside = bool(np.all(np.abs(block[:2] - pad[:2]) < PAD_HALF))
        resting = block[2] < pad[2] + PAD_THICK + 2 * BLOCK_HALF
        clear = np.linalg.norm(self.eef_pos() - block) > 0.06
        return inside and bool(resting) and bool(clear)
