"""Scripted experts for LIBERO-Goal on the simulator's privileged state, run inside the LIBERO worker
(they read the robot's end-effector frame, fixture joints and object poses directly).

Actions are the benchmark's own: 7-D OSC deltas in [-1, 1] (1.0 = 5 cm or 0.5 rad per step at 20 Hz),
gripper -1 open / +1 close; each expert is a generator of actions that the episode stops at success or
the horizon. One per task (``EXPERTS``): pick-and-place by the object's measured pose (carried until its
own origin is above the goal, lowered until it touches the support, released), drawers by a sideways
grasp of the handle bar, the stove knob by a twist, the plate dragged by its dish's inner rim once the
cream cheese in its way is swept aside."""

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


CHEESE_CLEAR_Y = 0.31
"""Where the cream cheese is swept to (world y, beyond the goal region) before the plate is pushed: the
stove's burner blocks it at x ~ -0.16 on the other side."""


def sweep(c: Controller, env: Any, obj: str, u: Any, to: float, rot: Any) -> Iterator[Action]:
    """Push ``obj`` along the world xy direction ``u`` until its origin's coordinate along ``u`` reaches
    ``to``, with the closed fingers at table height (down 4 cm behind its origin, clear of a box's short
    side, then a push and up); it stops early when the object no longer moves (blocked)."""
    u = np.asarray(u, dtype=float)
    o = body(env, obj)
    z = o[2] + 0.004
    start = np.array([*(o[:2] - 0.04 * u), z])
    yield from move(c, start + np.array([0, 0, 0.07]), 1, rot, tol=0.02, steps=80)
    yield from move(c, start, 1, rot, tol=0.006, steps=50, kp=8)
    best, stalled = float(o[:2] @ u), 0
    for _ in range(120):
        o = body(env, obj)
        along = float(o[:2] @ u)
        if along >= to or stalled > 15:
            break
        stalled = 0 if along > best + 0.001 else stalled + 1
        best = max(best, along)
        target = o[:2] + 0.05 * u
        yield c.action(np.array([target[0], target[1], z]), 1, rot, vmax=0.8)
    e = c.eef()
    yield from move(c, np.array([e[0], e[1], z + 0.06]), 1, rot, tol=0.015, steps=30)


def push_plate(env: Any) -> Iterator[Action]:
    """'push the plate to the front of the stove': first sweep the cream cheese (which lies between the
    plate and the goal region: pushed along, it jams against the stove and the plate rides onto it) past
    the goal region, then lower the
    closed fingers into the plate's dish and drag it by pressing the goal-side rim from the inside (the
    far side of the plate is at the arm's reach limit, beside the cabinet's handles); the hand yawed 45
    degrees so that it clears both the handles and the bowl. Success: the plate's origin inside
    ``main_table_stove_front_region`` (8 x 8 cm)."""
    c = Controller(env)
    goal = site(env, "main_table_stove_front_region")[:2] + np.array([0.01, 0.01])
    rot = yaw(np.pi / 4) @ c.r0
    yield from sweep(c, env, "cream_cheese_1", (0.0, 1.0), CHEESE_CLEAR_Y, rot)
    p = body(env, "plate_1")
    z_in = p[2] + 0.008
    above = np.array([p[0], p[1], z_in + 0.07])
    for _ in range(80):
        if np.linalg.norm(c.eef() - above) < 0.02:
            break
        yield c.action(above, 1, rot)
    for _ in range(40):
        p = body(env, "plate_1")
        if abs(c.eef()[2] - z_in) < 0.006:
            break
        yield c.action(np.array([p[0], p[1], z_in]), 1, rot, kp=8)
    flat = p[2]
    for _ in range(400):
        p = body(env, "plate_1")
        err = goal - p[:2]
        if np.linalg.norm(err) < 0.012:
            break
        u = err / max(np.linalg.norm(err), 1e-6)
        if p[2] > flat + 0.006:  # the plate tips up on its leading edge: ease off towards its centre
            for _ in range(8):
                back = body(env, "plate_1")[:2] + 0.02 * u
                yield c.action(np.array([back[0], back[1], z_in + 0.01]), 1, rot, vmax=0.3)
            continue
        target = p[:2] + u * (0.045 + min(float(np.linalg.norm(err)), 0.015))
        yield c.action(np.array([target[0], target[1], z_in]), 1, rot, vmax=0.6)
    while True:
        eef = c.eef()
        yield c.action(np.array([eef[0], eef[1], z_in + 0.12]), 1, rot, kp=5)


def touching(env: Any, a: str, b: str) -> bool:
    """Whether any geom of object/fixture ``a`` touches any geom of ``b`` (bodies grouped by their root body)."""
    m, d = env.env.sim.model._model, env.env.sim.data._data
    ra, rb = int(env.env.obj_body_id[a]), int(env.env.obj_body_id[b])
    for i in range(d.ncon):
        c = d.contact[i]
        r1, r2 = int(m.body_rootid[m.geom_bodyid[c.geom1]]), int(m.body_rootid[m.geom_bodyid[c.geom2]])
        if (r1, r2) in ((ra, rb), (rb, ra)):
            return True
    return False


def move(
    c: Controller,
    target: Any,
    grip: float,
    rot: Any = None,
    tol: float = 0.01,
    steps: int = 80,
    kp: float | None = None,
    vmax: float = 1.0,
) -> Iterator[Action]:
    """Drive the end effector to ``target`` (stop within ``tol`` or after ``steps``)."""
    for _ in range(steps):
        if np.linalg.norm(c.eef() - target) < tol:
            return
        yield c.action(target, grip, rot, kp=kp, vmax=vmax)


def grip_for(c: Controller, grip: float, n: int, rot: Any = None, at: Any = None) -> Iterator[Action]:
    """Hold the end effector still (or at ``at``) for ``n`` steps while opening/closing the gripper."""
    hold = c.eef() if at is None else at
    for _ in range(n):
        yield c.action(hold, grip, rot)


def pick(
    c: Controller,
    grasp: Any,
    rot: Any = None,
    lift_z: float = 1.10,
    approach: float = 0.10,
    kp_down: float = 8.0,
    transit_z: float | None = None,
    tol_down: float = 0.004,
    vlift: float = 1.0,
    n_close: int = 12,
) -> Iterator[Action]:
    """Open, go above ``grasp`` (first horizontally at ``transit_z`` if given), descend onto it, close
    (``n_close`` steps), lift straight up to ``lift_z``."""
    if transit_z is not None:
        yield from move(c, np.array([grasp[0], grasp[1], transit_z]), -1, rot, tol=0.03, steps=60, kp=15)
    e = c.eef()
    if e[2] < grasp[2] + approach - 0.02:  # rise first, never drag the hand through the scene
        yield from move(c, np.array([e[0], e[1], grasp[2] + approach]), -1, rot, steps=30)
    yield from move(c, grasp + np.array([0, 0, approach]), -1, rot, tol=0.008, steps=100)
    yield from move(c, grasp, -1, rot, tol=tol_down, steps=60, kp=kp_down)
    yield from grip_for(c, 1, n_close, rot, at=grasp)
    yield from move(c, np.array([grasp[0], grasp[1], lift_z]), 1, rot, tol=0.01, steps=60, vmax=vlift)


def place(
    env: Any,
    c: Controller,
    obj: str,
    support: str,
    goal: Any,
    rot: Any = None,
    carry_z: float = 1.10,
    vdown: float = 0.25,
    floor: float | None = None,
) -> Iterator[Action]:
    """Carry the held ``obj`` so that its body origin is above ``goal`` (xy, closed loop on the object's
    position), lower it at ``vdown`` until it touches ``support`` (or its origin is below ``floor``), open,
    and rise 12 cm."""
    for _ in range(120):
        err = goal[:2] - body(env, obj)[:2]
        e = c.eef()
        if np.linalg.norm(err) < 0.006 and abs(e[2] - carry_z) < 0.015:
            break
        yield c.action(np.array([e[0] + err[0], e[1] + err[1], carry_z]), 1, rot)
    for _ in range(120):
        p = body(env, obj)
        if touching(env, obj, support) or (floor is not None and p[2] < floor):
            break
        err = goal[:2] - p[:2]
        e = c.eef()
        yield c.action(np.array([e[0] + err[0], e[1] + err[1], e[2] - 0.05]), 1, rot, vmax=vdown)
    yield from grip_for(c, -1, 8, rot)
    e = c.eef()
    while True:
        yield c.action(np.array([e[0], e[1], e[2] + 0.12]), -1, rot, kp=5)


# ----------------------------------------------------------------------------------------------------------
# the black bowl (akita_black_bowl_1): body origin at its bottom; the upper wall is a ring of thin boxes at
# r ~0.047 m, z 0.015-0.053 m above the origin (outer diameter 9.4 cm > the Panda's ~8 cm opening), so it is
# grasped by its rim: the hand (fingers down, opening along world y) goes down with one finger inside and one
# outside the wall at the +y or -y side of the bowl.

BOWL_RIM_R = 0.045
BOWL_GRASP_DZ = 0.032


def bowl_rim_grasp(env: Any, axis: int = 1, side: float | None = None) -> Any:
    """The rim point on the bowl's side along world ``axis`` (1: the +y or -y side, for the start hand whose
    fingers open along y; 0: the +x or -x side, for a hand yawed 90 deg): ``side`` (+1 / -1) if given, else
    the side whose outer finger is farther from the other objects."""
    p = body(env, "akita_black_bowl_1")
    others = [body(env, n)[:2] for n in ("cream_cheese_1", "wine_bottle_1", "plate_1")]
    u = np.eye(2)[axis]
    best, best_d = 1.0, -1.0
    for s in (-1.0, 1.0):
        outer = p[:2] + s * (BOWL_RIM_R + 0.04) * u
        dmin = min(float(np.linalg.norm(outer - o)) for o in others)
        if dmin > best_d:
            best, best_d = s, dmin
    g = p[:2] + (best if side is None else side) * BOWL_RIM_R * u
    return np.array([g[0], g[1], p[2] + BOWL_GRASP_DZ])


def bowl_on_stove(env: Any) -> Iterator[Action]:
    """'put the bowl on the stove': grasp the bowl's rim, lift to 1.10 m, carry the bowl's centre above
    ``flat_stove_1_cook_region``, lower it until it touches the stove, release, rise. Success: the bowl's
    origin within 7.5 cm (x, y) of the cook region's centre, 0-10 cm above it, and touching the stove."""
    c = Controller(env)
    yield from pick(c, bowl_rim_grasp(env))
    yield from place(env, c, "akita_black_bowl_1", "flat_stove_1", site(env, "flat_stove_1_cook_region"))


def bowl_on_plate(env: Any) -> Iterator[Action]:
    """'put the bowl on the plate': grasp the bowl's rim, lift, carry the bowl's centre above ``plate_1``'s
    centre, lower until it touches the plate, release, rise. Success: the bowl's origin within 3 cm (x, y)
    of the plate's, not below it, and touching it."""
    c = Controller(env)
    yield from pick(c, bowl_rim_grasp(env))
    yield from place(env, c, "akita_black_bowl_1", "plate_1", body(env, "plate_1"))


def bowl_on_cabinet(env: Any) -> Iterator[Action]:
    """'put the bowl on top of the cabinet': grasp the bowl's rim, lift to 1.25 m (the cabinet's top is at
    1.127 m), carry the bowl above ``wooden_cabinet_1_top_side``, lower until it touches the cabinet, release.
    Success: the bowl's origin within (12.5, 9.4) cm of the site, 0-10 cm above it, touching the cabinet."""
    c = Controller(env)
    yield from pick(c, bowl_rim_grasp(env), lift_z=1.25)
    yield from place(
        env, c, "akita_black_bowl_1", "wooden_cabinet_1", site(env, "wooden_cabinet_1_top_side"), carry_z=1.25
    )


def cheese_in_bowl(env: Any) -> Iterator[Action]:
    """'put the cream cheese in the bowl': the cheese box lies flat, 8.2 cm along world x, 4.2 cm along y,
    1.8 cm tall, so the default hand (opening along y) grasps it from above across its 4.2 cm side, the
    fingertips just above the table; lift, carry it above the bowl's origin, lower until it touches the bowl,
    release. Success: the cheese's origin within 3 cm (x, y) of the bowl's, not below it, touching it."""
    c = Controller(env)
    p = body(env, "cream_cheese_1")
    yield from pick(c, p + np.array([0, 0, 0.004]))
    yield from place(env, c, "cream_cheese_1", "akita_black_bowl_1", body(env, "akita_black_bowl_1"))


# the wine bottle (wine_bottle_1): origin at its bottom; body a 3 cm wide cylinder up to 7.3 cm, shoulder at
# 8 cm, neck ~1.6 cm wide from 4.8 cm to 15.8 cm. Grasped by the neck from above (the palm then stays above
# the bottle's top) and carried upright.

BOTTLE_GRASP_DZ = 0.115


def bottle_on_cabinet(env: Any) -> Iterator[Action]:
    """'put the wine bottle on top of the cabinet': grasp the bottle's neck from above, lift to 1.30 m (its
    bottom then clears the cabinet top at 1.127 m), carry it upright above ``wooden_cabinet_1_top_side``,
    lower until it touches the cabinet, release. Success: the bottle's origin within (12.5, 9.4) cm of the
    site, 0-10 cm above it, touching the cabinet."""
    c = Controller(env)
    p = body(env, "wine_bottle_1")
    yield from pick(c, p + np.array([0, 0, BOTTLE_GRASP_DZ]), lift_z=1.32)
    yield from place(env, c, "wine_bottle_1", "wooden_cabinet_1", site(env, "wooden_cabinet_1_top_side"), carry_z=1.32)


def bottle_on_rack(env: Any) -> Iterator[Action]:
    """'put the wine bottle on the rack': the goal site ``wine_rack_1_top_region`` sits on the lower edge of
    the rack's upper board (slanted ~31 deg, rising toward -y); its region is a slab 10 cm up that board,
    +-2.2 cm about its plane, +-10 cm along x. Grasp the bottle's neck from above, lift it so that its bottom
    clears the board's top (z 1.25 m), carry it upright above the point 5 cm up the board from the site,
    lower until it touches the rack, release. Success: the bottle's origin (its bottom) inside that slab,
    touching the rack."""
    c = Controller(env)
    p = body(env, "wine_bottle_1")
    frame = np.array(env.env.sim.data.get_site_xmat("wine_rack_1_top_region")).reshape(3, 3)
    goal = site(env, "wine_rack_1_top_region") + 0.05 * frame[2] - 0.01 * frame[1]
    carry = 1.25 + BOTTLE_GRASP_DZ
    yield from pick(c, p + np.array([0, 0, BOTTLE_GRASP_DZ]), lift_z=carry)
    yield from place(env, c, "wine_bottle_1", "wine_rack_1", goal, carry_z=carry)


# the cabinet's drawers: slide joints wooden_cabinet_1_{top,middle,bottom}_level along world -y (opening =
# negative qpos = the drawer moves +y, range [-0.16, 0.01]); handle bars (box geoms g18 top, g29 middle,
# g40 bottom) 8.8 cm along x, 1.6 cm in y and z, 1.6 cm in front of the drawer front, posts 6.5 cm apart;
# the top handle sits 7.4 cm above the middle one. From above the fingers cannot get round a bar, so the hand
# is pitched -90 deg about world x: fingers horizontal pointing -y (toward the cabinet), opening along z,
# finger width along x (between the posts); it straddles the bar from the front, closes, and pulls along +y.

HANDLE_GEOMS = {"top": "wooden_cabinet_1_g18", "middle": "wooden_cabinet_1_g29", "bottom": "wooden_cabinet_1_g40"}


def geom(env: Any, name: str) -> Any:
    import mujoco

    m, d = env.env.sim.model._model, env.env.sim.data._data
    return np.array(d.geom_xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)])


def side_grip(c: Controller) -> Any:
    """The start orientation pitched -90 deg about world x: approach axis world -y, fingers opening along z."""
    return np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]]) @ c.r0


def open_drawer(env: Any, c: Controller, level: str, fast: bool = False, pull: float = 0.19) -> Iterator[Action]:
    """Sideways grasp of the ``level`` drawer's handle bar, pull it along +y (at most ``pull`` m) until the
    drawer is out >= 15.5 cm, release, back off 5 cm along +y (the hand stays pitched). ``fast``: one
    approach waypoint instead of two, higher gains, shorter closing (used where the 300-step budget is
    tight; it reached only 11/20 on the middle drawer, whose approach passes just under the top handle)."""
    rot = side_grip(c)
    h = geom(env, HANDLE_GEOMS[level])
    grasp = h + np.array([0, 0.004, 0])
    if fast:
        yield from move(c, grasp + np.array([0, 0.08, 0]), -1, rot, tol=0.02, steps=80, kp=15)
        yield from move(c, grasp, -1, rot, tol=0.006, steps=40, kp=12)
        yield from grip_for(c, 1, 8, rot, at=grasp)
    else:
        e = c.eef()
        yield from move(c, np.array([h[0], h[1] + 0.16, max(e[2], h[2] + 0.04)]), -1, rot, tol=0.02, steps=60)
        yield from move(c, grasp + np.array([0, 0.09, 0]), -1, rot, tol=0.006, steps=80)
        yield from move(c, grasp, -1, rot, tol=0.004, steps=60, kp=8)
        yield from grip_for(c, 1, 10, rot, at=grasp)
    joint = f"wooden_cabinet_1_{level}_level"
    for k in range(120):
        if float(env.env.sim.data.get_joint_qpos(joint)) < -0.155:
            break
        target = np.array([grasp[0], min(grasp[1] + 0.01 * (k + 1), grasp[1] + pull), grasp[2]])
        yield c.action(target, 1, rot)
    yield from grip_for(c, -1, 5 if fast else 6, rot)
    e = c.eef()
    yield from move(c, e + np.array([0, 0.05, 0]), -1, rot, tol=0.01, steps=15 if fast else 20)


def open_middle_drawer(env: Any) -> Iterator[Action]:
    """'open the middle drawer of the cabinet': sideways grasp of the middle handle bar (``wooden_cabinet_1_g29``:
    hand pitched so the fingers point -y and open along z, straddling the bar from the front, clear of the
    top handle 7.4 cm above), pull along +y until the drawer is out 15.5 cm, release. Success:
    ``wooden_cabinet_1_middle_level`` qpos < -0.14 m."""
    c = Controller(env)
    yield from open_drawer(env, c, "middle")
    e = c.eef()
    while True:
        yield c.action(e, -1, side_grip(c))


def bowl_in_top_drawer(env: Any) -> Iterator[Action]:
    """'open the top drawer and put the bowl inside': the bowl starts right in front of the top drawer, which
    when open overhangs the bowl's cabinet side; the hand's palm (20 cm along the finger axis, 9 cm above
    the grip point) then cannot come down onto any rim point. So: (1) push the bowl with the closed fingers
    along (-0.89, 0.45) (away from the drawer and the wine bottle) until its centre is 15.5 cm -x of the
    handle, i.e. the palm will clear the drawer's side wall (hand yawed 90 deg for this, so that its palm
    clears the drawer handles);
    (2) open the top drawer with the sideways handle grasp (as for the middle drawer; out >= 15.5 cm),
    release; (3) grasp the bowl's rim on its +y side, lift to 1.25 m (the bowl, held by one point of its
    rim, swings down to hang ~7 cm below the grip; it must clear the drawer's walls, z 1.122, and the
    cabinet's top plate, z 1.128), carry its origin above the ``wooden_cabinet_1_top_region`` site (it moves
    with the drawer) and drop it in from there (the fingers cannot go down into the drawer: its front wall
    and the top plate are closer to the bowl than the outer finger).
    Success: the bowl's origin inside the site's box (the drawer's joint itself is not checked)."""
    carry_z = 1.25
    c = Controller(env)
    handle = geom(env, HANDLE_GEOMS["top"])
    p = body(env, "akita_black_bowl_1")
    x_goal = handle[0] - 0.155
    z_push = p[2] + 0.038
    u = np.array([-0.89, 0.45, 0.0])  # -x and a little +y: away from the drawer and from the wine bottle
    start = p + u * -(0.047 + 0.02)
    start[2] = z_push
    rot = yaw(np.pi / 2) @ c.r0  # palm (20 cm along the finger axis) along x: clear of the drawer handles
    yield from move(c, start + np.array([0, 0, 0.05]), 1, rot, tol=0.015, steps=40, kp=15)
    yield from move(c, start, 1, rot, tol=0.008, steps=20, kp=15)
    for _ in range(60):
        p = body(env, "akita_black_bowl_1")
        if p[0] < x_goal:
            break
        t = p - u * (0.047 + 0.005 - 0.03)
        yield c.action(np.array([t[0], t[1], z_push]), 1, rot, vmax=0.4)
    e = c.eef()
    yield from move(c, np.array([e[0] + 0.02, e[1], z_push + 0.06]), 1, rot, tol=0.02, steps=10)
    yield from open_drawer(env, c, "top", fast=True)
    yield from pick(
        c,
        bowl_rim_grasp(env, side=1.0),
        lift_z=carry_z,
        approach=0.06,
        transit_z=1.15,
        kp_down=12,
        tol_down=0.006,
        n_close=9,
    )
    goal = site(env, "wooden_cabinet_1_top_region")
    for _ in range(100):
        err = goal[:2] - body(env, "akita_black_bowl_1")[:2]
        e = c.eef()
        if np.linalg.norm(err) < 0.01:
            break
        yield c.action(np.array([e[0] + err[0], e[1] + err[1], carry_z]), 1)
    yield from grip_for(c, -1, 8)
    e = c.eef()
    while True:
        yield c.action(np.array([e[0], e[1], 1.30]), -1, kp=5)


EXPERTS: dict[int, Callable[[Any], Iterator[Action]]] = {
    0: open_middle_drawer,
    1: bowl_on_stove,
    2: bottle_on_cabinet,
    3: bowl_in_top_drawer,
    4: bowl_on_cabinet,
    5: push_plate,
    6: cheese_in_bowl,
    7: turn_on_stove,
    8: bowl_on_plate,
    9: bottle_on_rack,
}
"""Task index -> expert."""


def expert_for(task: int, env: Any) -> Iterator[Action]:
    if task not in EXPERTS:
        raise ValueError(f"no scripted expert for libero-goal task {task} (there are for {sorted(EXPERTS)})")
    return EXPERTS[task](env)
