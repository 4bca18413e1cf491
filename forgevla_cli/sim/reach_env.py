"""The ``tabletop-reach`` scene: ten large coloured objects (five colours, cube or ball) at random slots.

Every episode places all ten objects, shuffled over jittered slots, so the first frame never tells the
task; only the instruction ("touch the red ball") does. A close camera sees the whole workspace.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from robosuite.environments.manipulation.manipulation_env import ManipulationEnv
from robosuite.models.arenas import TableArena
from robosuite.models.objects import BallObject, BoxObject
from robosuite.models.tasks import ManipulationTask

from forgevla_cli.sim.reach_layout import (
    CAMERA,
    COLOURS,
    HALF,
    JITTER,
    OBJECTS,
    SLOTS_X,
    SLOTS_Y,
    TOUCH_XY,
    TOUCH_Z,
)
from forgevla_cli.sim.render import fast_model_visuals, fast_scene_flags, look_at_quat


class TabletopReach(ManipulationEnv):
    """Panda at a table with ten objects; ``target`` (an index into :data:`OBJECTS`) is set per episode."""

    def __init__(self, fast_render: bool = True, **kwargs: Any) -> None:
        self.table_full_size = (0.8, 0.8, 0.05)
        self.table_offset = np.array((0.0, 0.0, 0.8))
        self.fast_render = fast_render
        self.target = 0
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
        self.target = int(goal["object"])

    def reward(self, action: Any = None) -> float:
        return float(self._check_success())

    def _load_model(self) -> None:
        super()._load_model()
        xpos = self.robots[0].robot_model.base_xpos_offset["table"](self.table_full_size[0])
        self.robots[0].robot_model.set_base_xpos(xpos)
        arena = TableArena(table_full_size=self.table_full_size, table_offset=self.table_offset)
        arena.set_origin([0, 0, 0])
        pos = np.array([0.42, 0.0, 1.3])
        arena.set_camera(CAMERA, pos, look_at_quat(pos, np.array([-0.05, 0.0, 0.83])), {"fovy": "56"})
        self.objects = []
        for name in OBJECTS:
            colour, shape = name.split("_")
            if shape == "cube":
                obj = BoxObject(name=name, size=[HALF, HALF, HALF], rgba=list(COLOURS[colour]), density=300)
            else:
                obj = BallObject(name=name, size=[HALF], rgba=list(COLOURS[colour]), density=300)
            self.objects.append(obj)
        self.model = ManipulationTask(
            mujoco_arena=arena, mujoco_robots=[r.robot_model for r in self.robots], mujoco_objects=self.objects
        )

    def _initialize_sim(self, xml_string: str | None = None) -> None:
        super()._initialize_sim(xml_string)
        if self.fast_render:
            fast_model_visuals(self.sim)

    def _setup_references(self) -> None:
        super()._setup_references()
        self.object_body_ids = [self.sim.model.body_name2id(o.root_body) for o in self.objects]

    def _reset_internal(self) -> None:
        super()._reset_internal()
        if self.fast_render:
            fast_scene_flags(self.sim)
        slots = [(x, y) for x in SLOTS_X for y in SLOTS_Y]
        order = self.rng.permutation(len(slots))
        for obj, k in zip(self.objects, order, strict=True):
            x, y = slots[k]
            x += self.rng.uniform(-JITTER, JITTER)
            y += self.rng.uniform(-JITTER, JITTER)
            z = self.table_offset[2] + HALF + 0.001
            yaw = self.rng.uniform(-np.pi, np.pi)
            quat = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
            self.sim.data.set_joint_qpos(obj.joints[0], np.concatenate([[x, y, z], quat]))
        self.sim.forward()

    def object_positions(self) -> np.ndarray:
        """10 x 3 centres of the objects (privileged state)."""
        return np.array([self.sim.data.body_xpos[i] for i in self.object_body_ids])

    def eef_pos(self) -> np.ndarray:
        return np.array(self.sim.data.site_xpos[self.robots[0].eef_site_id["right"]])

    def _check_success(self) -> bool:
        """The gripper tip is on the target: within 2.5 cm sideways and 2 cm above its top."""
        top = self.object_positions()[self.target] + np.array([0.0, 0.0, HALF])
        gap = self.eef_pos() - top
        return bool(np.linalg.norm(gap[:2]) < TOUCH_XY and -0.01 < gap[2] < TOUCH_Z)
