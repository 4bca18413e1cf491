"""Scripted experts for LIBERO-Goal on the simulator's privileged state, run inside the LIBERO worker
(they read the robot's end-effector frame, fixture joints and object poses directly).

Actions are the benchmark's own: 7-D OSC deltas in [-1, 1] (1.0 = 5 cm or 0.5 rad per step at 20 Hz),
gripper -1 open / +1 close; each expert is a generator of actions that the episode stops at success or
the horizon. Experts exist for the tasks listed in ``EXPERTS``; the others are not written yet."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

Action = Any


class Controller:
    """A proportional Cartesian controller that holds the gripper's starting orientation (or a target)."""

    def __init__(self, env: Any, kp: float = 10.0) -> None:
        self.env = env
        self.kp = kp
        self.robot = env.env.robots[0]
        self.r0 = self.eef_mat().copy()

    def eef(self) -> Any:
        return np.array(self.env.env.sim.data.site_xpos[self.robot.eef_site_id])

    def eef_mat(self) -> Any:
        return np.array(self.env.env.sim.data.site_xmat[self.robot.eef_site_id]).reshape(3, 3)

    def rotate_to(self, target: Any) -> Any:
        import robosuite.utils.transform_utils as tf

        err = target @ self.eef_mat().T
        return np.clip(tf.quat2axisangle(tf.mat2quat(err)) / 0.5, -1, 1)

    def action(self, target: Any, grip: float, rot: Any = None, kp: float | None = None, vmax: float = 1.0) -> Action:
        a = np.zeros(7)
        a[:3] = np.clip((kp or self.kp) * (np.asarray(target) - self.eef()), -vmax, vmax)
        a[3:6] = self.rotate_to(self.r0 if rot is None else rot)
        a[6] = grip
        return a


def yaw(angle: float) -> Any:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def body(env: Any, name: str) -> Any:
    return np.array(env.env.sim.data.body_xpos[env.env.obj_body_id[name]])


def site(env: Any, name: str) -> Any:
    return np.array(env.env.sim.data.get_site_xpos(name))


def turn_on_stove(env: Any) -> Iterator[Action]:
    """'turn on the stove': grasp the knob's bar (a 9 cm bar along world x on the hinge axis) with the
    fingers straddling it, then yaw the gripper about world +z. Success: the hinge ``flat_stove_1_button``
    at >= 0.5 rad."""
    import mujoco

    c = Controller(env)
    m, d = env.env.sim.model._model, env.env.sim.data._data
    joint = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "flat_stove_1_button")
    anchor = np.array(d.xanchor[joint])
    grasp = np.array([anchor[0], anchor[1], 0.935])
    above = grasp + np.array([0, 0, 0.08])
    for _ in range(80):
        if np.linalg.norm(c.eef() - above) < 0.01:
            break
        yield c.action(above, -1)
    for _ in range(50):
        if np.linalg.norm(c.eef() - grasp) < 0.006:
            break
        yield c.action(grasp, -1, kp=8)
    for _ in range(10):
        yield c.action(grasp, 1)
    n = 40
    rot = c.r0
    for k in range(n + 60):
        rot = yaw(0.9 * min(1.0, (k + 1) / n)) @ c.r0
        yield c.action(grasp, 1, rot)
    while True:
        yield c.action(grasp, -1, rot)


def push_plate(env: Any) -> Iterator[Action]:
    """'push the plate to the front of the stove': lower the closed fingers into the plate's dish and
    drag it by pressing the goal-side rim from the inside (the far side of the plate is at the arm's
    reach limit, beside the cabinet's handles); the hand yawed 45 degrees so that it clears both the
    handles and the bowl. Success: the plate within 4 cm of ``main_table_stove_front_region``'s centre."""
    c = Controller(env)
    goal = site(env, "main_table_stove_front_region")[:2] + np.array([0.01, 0.01])
    rot = yaw(np.pi / 4) @ c.r0
    p = body(env, "plate_1")
    z_in = p[2] + 0.012
    above = np.array([p[0], p[1], z_in + 0.09])
    for _ in range(80):
        if np.linalg.norm(c.eef() - above) < 0.01:
            break
        yield c.action(above, 1, rot)
    for _ in range(40):
        p = body(env, "plate_1")
        if abs(c.eef()[2] - z_in) < 0.006:
            break
        yield c.action(np.array([p[0], p[1], z_in]), 1, rot, kp=8)
    for _ in range(400):
        p = body(env, "plate_1")
        err = goal - p[:2]
        if np.linalg.norm(err) < 0.012:
            break
        u = err / max(np.linalg.norm(err), 1e-6)
        target = p[:2] + u * (0.045 + min(float(np.linalg.norm(err)), 0.015))
        yield c.action(np.array([target[0], target[1], z_in]), 1, rot, vmax=0.6)
    while True:
        eef = c.eef()
        yield c.action(np.array([eef[0], eef[1], z_in + 0.12]), 1, rot, kp=5)


EXPERTS: dict[int, Callable[[Any], Iterator[Action]]] = {5: push_plate, 7: turn_on_stove}
"""Task index -> expert (tasks 0-4, 6, 8, 9: not written yet)."""


def expert_for(task: int, env: Any) -> Iterator[Action]:
    if task not in EXPERTS:
        raise ValueError(f"no scripted expert for libero-goal task {task} yet (there are for {sorted(EXPERTS)})")
    return EXPERTS[task](env)
