"""What the tabletop scenes share: a Panda at a table, a close task camera, fast rendering, and
objects dealt over jittered slots, either in a fresh order every episode (``shuffle``) or in one fixed
arrangement with per-episode jitter (the LIBERO-Goal situation). Either way the first frame alone does
not tell the task."""

from __future__ import annotations

from typing import Any

import numpy as np
from robosuite.environments.manipulation.manipulation_env import ManipulationEnv
from robosuite.models.arenas import TableArena
from robosuite.models.tasks import ManipulationTask

from forgevla_cli.sim.render import fast_model_visuals, fast_scene_flags, look_at_quat

CAMERA_POS = np.array([0.42, 0.0, 1.3])


class TabletopEnv(ManipulationEnv):
    """Subclasses build ``self.objects`` in :meth:`_make_objects`, place them in :meth:`_place`, and
    define :meth:`set_task`, :meth:`object_positions` and ``_check_success``."""

    camera = "taskview"
    camera_target = np.array([-0.05, 0.0, 0.83])
    camera_fovy = 56

    def __init__(self, fast_render: bool = True, **kwargs: Any) -> None:
        self.table_full_size = (0.8, 0.8, 0.05)
        self.table_offset = np.array((0.0, 0.0, 0.8))
        self.fast_render = fast_render
        for key, value in {
            "robots": "Panda",
            "use_camera_obs": False,
            "has_renderer": False,
            "has_offscreen_renderer": True,
            "control_freq": 20,
            "horizon": 10_000,
            "ignore_done": True,
            "hard_reset": False,
        }.items():
            kwargs.setdefault(key, value)
        super().__init__(**kwargs)

    def set_task(self, goal: dict[str, Any]) -> None:
        raise NotImplementedError

    def object_positions(self) -> np.ndarray:
        raise NotImplementedError

    def _make_objects(self) -> list[Any]:
        raise NotImplementedError

    def _place(self, slots: list[tuple[float, float]]) -> None:
        """Put every object on ``slots`` (already shuffled and jittered)."""
        raise NotImplementedError

    def _slots(self) -> list[tuple[float, float]]:
        raise NotImplementedError

    jitter = 0.0
    shuffle = True
    fixed_order: tuple[int, ...] = ()

    def reward(self, action: Any = None) -> float:
        return float(self._check_success())

    def _load_model(self) -> None:
        super()._load_model()
        xpos = self.robots[0].robot_model.base_xpos_offset["table"](self.table_full_size[0])
        self.robots[0].robot_model.set_base_xpos(xpos)
        arena = TableArena(table_full_size=self.table_full_size, table_offset=self.table_offset)
        arena.set_origin([0, 0, 0])
        quat = look_at_quat(CAMERA_POS, self.camera_target)
        arena.set_camera(self.camera, CAMERA_POS, quat, {"fovy": str(self.camera_fovy)})
        self.objects = self._make_objects()
        self.model = ManipulationTask(
            mujoco_arena=arena, mujoco_robots=[r.robot_model for r in self.robots], mujoco_objects=self.objects
        )

    def _initialize_sim(self, xml_string: str | None = None) -> None:
        super()._initialize_sim(xml_string)
        if self.fast_render:
            fast_model_visuals(self.sim)

    def _setup_references(self) -> None:
        super()._setup_references()
        self.body_ids = [self.sim.model.body_name2id(o.root_body) for o in self.objects]

    def _reset_internal(self) -> None:
        super()._reset_internal()
        if self.fast_render:
            fast_scene_flags(self.sim)
        slots = self._slots()
        order = self.rng.permutation(len(slots)) if self.shuffle else np.asarray(self.fixed_order)
        dealt = [
            (
                slots[k][0] + self.rng.uniform(-self.jitter, self.jitter),
                slots[k][1] + self.rng.uniform(-self.jitter, self.jitter),
            )
            for k in order
        ]
        self._place(dealt)
        self.sim.forward()

    def eef_pos(self) -> np.ndarray:
        return np.array(self.sim.data.site_xpos[self.robots[0].eef_site_id["right"]])

    def _free_pose(self, obj: Any, x: float, y: float, z: float, yaw: float) -> None:
        quat = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
        self.sim.data.set_joint_qpos(obj.joints[0], np.concatenate([[x, y, z], quat]))
