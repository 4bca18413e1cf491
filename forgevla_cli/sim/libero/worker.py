"""The LIBERO side of the ``libero-goal`` suite: run as a script by the LIBERO venv's python (``make
setup-libero``), it serves ``forgevla_cli.sim.wire`` requests on stdin/stdout and imports nothing else of
forgevla (robosuite 1.4 lives only in that venv).

Requests: ``make`` (task, camera size, cameras, hard or soft resets), ``tasks`` (the benchmark's own list,
to check ours against), ``reset`` (init state k of the task's file, LeRobot's protocol: seed, reset,
``set_init_state``, 10 settle steps of ``[0, 0, 0, 0, 0, 0, -1]``), ``step`` (an ``action`` array, clipped
to [-1, 1]), ``step_many`` (one step in each of several environments, one request) and ``expert_step``
(the task's scripted expert acts on the simulator's privileged state). Each request names its
environment (``slot``, 0 when absent): one worker holds several, stepped in turn. Observations: each
camera's frame rotated 180 degrees (robosuite 1.4 renders upside down; LIBERO-trained models see it
upright, as LeRobot's wrapper gives it), ``state`` = eef position, eef axis-angle, gripper qpos (8
floats, LeRobot's ``observation.state``), ``success`` = ``env.check_success()``; ``joint_pos`` (arm +
fingers, 9), ``joint_vel`` (9), ``eef_pos`` and ``eef_quat`` (x, y, z, w) as ``forgevla simulate`` logs
them; with ``record`` on the reset, ``sim_state`` (the flattened MuJoCo state, LIBERO's ``states``) at
every step too.

With ``hard_reset`` (LeRobot's default for benchmark results) every reset rebuilds the MuJoCo model,
its data and render context: an episode never inherits a solver warm start or controller state from the
one before, so its outcome depends on its init state and actions alone. Cameras are off through the
reset, the init state and the settle steps (robosuite renders at each of them): the first frame is the
only one rendered.

A reset without ``init_state`` draws the objects' placement from the BDDL's regions with ``seed`` (how
LIBERO's init states were made): demonstrations for training, never the evaluation's init states."""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
for _var, _value in (
    ("MUJOCO_GL", "egl"),
    ("PYOPENGL_PLATFORM", "egl"),
    ("OMP_NUM_THREADS", "1"),
    ("NUMBA_NUM_THREADS", "1"),
    ("MPLCONFIGDIR", os.path.join(os.environ.get("TMPDIR", "/tmp"), f"forgevla-libero-mpl-{os.getuid()}")),
):
    os.environ.setdefault(_var, _value)

SETTLE = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0]
SUITE = "libero_goal"
CAMERAS = ("agentview", "robot0_eye_in_hand")


MAX_CAMERA_SIZE = 480
"""Pixels a side at most: robosuite's offscreen buffer (640 x 480) is made once per context."""
RENDER_POOL = 3
"""Render contexts kept per worker for scenes not in use (each holds a scene's meshes and textures)."""


class RenderPool:
    """Render contexts (a GL context and MuJoCo's, which holds the scene's meshes and textures: ~5 s to
    make for LIBERO's kitchen on these CPUs, most of a hard reset) shared by every simulation whose
    model has the same assets: a hard reset rebuilds the model and its data from the XML and borrows the
    context its previous model had, so it renders the same frames as a context made afresh."""

    def __init__(self) -> None:
        self.entries: dict[str, tuple[Any, Any]] = {}  # asset key -> (GL context, MjrContext)
        self.users: dict[str, int] = {}
        self.made = 0

    @staticmethod
    def key(model: Any) -> str:
        """What a MuJoCo render context uploads from a model: meshes, textures, height fields, skins,
        materials' texture slots, the offscreen buffer's size and quality."""
        import zlib

        import numpy as np

        crc, adler = 0, 1  # two 32-bit checksums over ~150 MB of textures: 0.15 s, a third of sha1's time
        parts: list[str] = []
        for name in (
            "mesh_vert", "mesh_normal", "mesh_face", "mesh_facenormal", "mesh_texcoord", "mesh_facetexcoord",
            "mesh_vertadr", "mesh_vertnum", "mesh_faceadr", "mesh_facenum", "mesh_normaladr", "mesh_texcoordadr",
            "tex_data", "tex_height", "tex_width", "tex_nchannel", "tex_type", "hfield_data", "hfield_size",
            "hfield_nrow", "hfield_ncol", "skin_vert", "skin_face", "geom_type", "geom_size", "geom_dataid",
            "mat_texid", "mat_texrepeat",
        ):  # fmt: skip
            a = getattr(model, name, None)
            if a is not None:
                data = np.ascontiguousarray(a).reshape(-1).view(np.uint8).tobytes() if a.size else b""
                parts.append(f"{name}:{a.dtype}:{a.shape}")
                crc, adler = zlib.crc32(data, crc), zlib.adler32(data, adler)
        parts.append(RenderPool.settings(model))
        return f"{crc:08x}{adler:08x}:{zlib.crc32(';'.join(parts).encode()):08x}"

    @staticmethod
    def settings(model: Any) -> str:
        """The model's rendering settings a context is made with (set on the model before it is made)."""
        vis = model.vis
        return repr((vis.global_.offwidth, vis.global_.offheight, vis.quality.offsamples, vis.quality.shadowsize,
                     vis.quality.numslices, vis.quality.numstacks, vis.quality.numquads, model.ntex, model.nmesh,
                     model.nmat, model.nskin, model.nhfield))  # fmt: skip

    def borrow(self, model: Any, make: Any, xml: str | None = None) -> tuple[str, Any, Any]:
        """A context for ``model``'s assets (``xml``: the hash of the XML it was compiled from, which
        names them, instead of checksumming them), made with ``make`` when none is pooled."""
        key = f"xml:{xml}:{self.settings(model)}" if xml else self.key(model)
        if key not in self.entries:
            self._evict()
            self.entries[key] = make()
            self.made += 1
        self.users[key] = self.users.get(key, 0) + 1
        gl_ctx, con = self.entries[key]
        return key, gl_ctx, con

    def give_back(self, key: str) -> None:
        self.users[key] = max(self.users.get(key, 1) - 1, 0)

    def _evict(self) -> None:
        idle = [k for k in self.entries if not self.users.get(k)]
        while len(self.entries) >= RENDER_POOL and idle:
            gl_ctx, con = self.entries.pop(idle.pop(0))
            con.free()
            gl_ctx.free()


POOL = RenderPool()


def patch_fast_rendering(pooled: bool = True) -> None:
    """Shadows, reflections, skybox and multisampling off in every render context robosuite makes
    (8-11 steps/s on these CPUs instead of ~3); with ``pooled``, the contexts come from :data:`POOL`."""
    import mujoco
    from robosuite.utils import binding_utils

    cls = binding_utils.MjRenderContext
    original = cls.__init__
    if getattr(original, "_forgevla_fast", False):
        return
    original_del = cls.__del__
    original_set = cls._set_mujoco_context_and_buffers

    def fast_init(self: Any, sim: Any, *args: Any, **kwargs: Any) -> None:
        sim.model._model.vis.quality.shadowsize = 0
        sim.model._model.vis.quality.offsamples = 0
        original(self, sim, *args, **kwargs)
        for flag in (
            mujoco.mjtRndFlag.mjRND_SHADOW,
            mujoco.mjtRndFlag.mjRND_REFLECTION,
            mujoco.mjtRndFlag.mjRND_SKYBOX,
        ):
            self.scn.flags[flag] = 0

    def pooled_set(self: Any) -> None:
        """MuJoCo's context from the pool (made, with its GL context, only for assets not seen yet)."""
        own_gl = self.gl_ctx

        def make() -> tuple[Any, Any]:
            original_set(self)
            return own_gl, self.con

        key, gl_ctx, con = POOL.borrow(self.model._model, make, getattr(self.sim, "_forgevla_xml", None))
        if gl_ctx is not own_gl:
            own_gl.free()
        self.gl_ctx, self.con, self._forgevla_pool_key = gl_ctx, con, key
        self.gl_ctx.make_current()
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self.con)

    def pooled_del(self: Any) -> None:
        key = getattr(self, "_forgevla_pool_key", None)
        if key is None:
            if hasattr(self, "con"):  # one whose making failed holds nothing to free
                original_del(self)
        else:
            POOL.give_back(key)

    def pooled_resize(self: Any, width: int, height: int) -> None:
        if width > self.con.offWidth or height > self.con.offHeight:  # the make's size check keeps within it
            raise ValueError(f"a {width}x{height} frame is larger than the offscreen buffer")

    fast_init._forgevla_fast = True  # type: ignore[attr-defined]
    cls.__init__ = fast_init
    if pooled:
        cls._set_mujoco_context_and_buffers = pooled_set
        cls.__del__ = pooled_del
        cls.update_offscreen_size = pooled_resize


MODEL_CACHE = 3
"""Compiled models kept per worker (one per scene's XML)."""
_MODELS: dict[str, Any] = {}


def patch_model_cache() -> None:
    """robosuite's hard reset compiles the scene's XML again (~1-2 s for LIBERO's kitchen); the XML is
    the same every episode of a task, so a copy of the model it compiled to is the same model: a new
    simulation, its own model and data, without the compile."""
    import copy
    import hashlib

    import mujoco
    from robosuite.utils import binding_utils

    sim_class = binding_utils.MjSim
    if getattr(sim_class.from_xml_string, "_forgevla_cached", False):
        return

    def from_xml_string(cls: Any, xml: str) -> Any:
        key = hashlib.sha1(xml.encode()).hexdigest()
        if key not in _MODELS:
            while len(_MODELS) >= MODEL_CACHE:
                _MODELS.pop(next(iter(_MODELS)))
            _MODELS[key] = mujoco.MjModel.from_xml_string(xml)
        sim = cls(copy.copy(_MODELS[key]))
        sim._forgevla_xml = key  # the same XML names the same asset files: the render pool's key
        return sim

    from_xml_string._forgevla_cached = True  # type: ignore[attr-defined]
    sim_class.from_xml_string = classmethod(from_xml_string)


MUJOCO_WARNINGS: list[str] = []
"""MuJoCo's warnings since the last reply that reported them (one process, one handler)."""


def route_mujoco_warnings() -> None:
    """MuJoCo's warnings on stderr and into the next step's reply, never on stdout or into a
    MUJOCO_LOG.TXT in the user's current folder (MuJoCo's own handler does both)."""
    import mujoco

    def warn(text: Any) -> None:
        line = text.decode(errors="replace") if isinstance(text, bytes) else str(text)
        MUJOCO_WARNINGS.append(line)
        sys.stderr.write(f"warning: MuJoCo: {line}\n")

    mujoco.set_mju_user_warning(warn)


def fast_rendering_patched() -> bool:
    from robosuite.utils import binding_utils

    return bool(getattr(binding_utils.MjRenderContext.__init__, "_forgevla_fast", False))


def quat2axisangle(quat: Any) -> Any:
    """xyzw quaternion -> axis-angle, as LeRobot's and OpenVLA's LIBERO evaluations compute the state."""
    import numpy as np

    q = np.array(quat, dtype=np.float64)
    q[3] = np.clip(q[3], -1.0, 1.0)
    den = np.sqrt(1.0 - q[3] * q[3])
    if np.isclose(den, 0.0):
        return np.zeros(3)
    return (q[:3] * 2.0 * np.arccos(q[3])) / den


class Slot:
    """One environment (one task's simulation) of the worker."""

    def __init__(self) -> None:
        self.env: Any = None
        self.task = -1
        self.init_states: Any = None
        self.cameras: tuple[str, ...] = CAMERAS
        self.expert: Any = None
        self.t = 0
        self.record = False
        self.noise = 0.0
        self.rng: Any = None
        self.hard_reset = False


MAX_SLOTS = 16
"""Environments one worker holds at most (each is a simulation and a render context, ~100 MB)."""


class Session:
    """The worker's environments, by slot."""

    def __init__(self) -> None:
        self.slots: dict[int, Slot] = {}

    def _benchmark(self) -> Any:
        from libero.libero import benchmark

        return benchmark.get_benchmark_dict()[SUITE]()

    def _slot(self, header: dict[str, Any], create: bool = False) -> Slot:
        k = header.get("slot", 0)
        if not isinstance(k, int) or isinstance(k, bool) or not 0 <= k < MAX_SLOTS:
            raise ValueError(f"slot {k!r}: 0-{MAX_SLOTS - 1}")
        if k not in self.slots:
            if not create:
                raise ValueError(f"no task made in slot {k} yet (make first)")
            self.slots[k] = Slot()
        return self.slots[k]

    def tasks(self, header: dict[str, Any], arrays: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
        b = self._benchmark()
        out = []
        for i in range(b.get_num_tasks()):
            t = b.get_task(i)
            out.append({"name": t.name, "language": t.language})
        return {"tasks": out}, {}

    def make(self, header: dict[str, Any], arrays: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
        import numpy as np
        from libero.libero.envs import OffScreenRenderEnv

        task = int(header["task"])
        size = int(header.get("camera_size", 128))
        cameras = tuple(str(c) for c in header.get("cameras", CAMERAS))
        hard = bool(header.get("hard_reset", False))
        if not 16 <= size <= MAX_CAMERA_SIZE:
            raise ValueError(f"camera_size {size}: 16-{MAX_CAMERA_SIZE}")
        unknown = [c for c in cameras if c not in CAMERAS]
        if unknown:
            raise ValueError(f"camera {unknown[0]!r}: one of {', '.join(CAMERAS)}")
        b = self._benchmark()
        if not 0 <= task < b.get_num_tasks():
            raise ValueError(f"no task {task} in {SUITE} (0-{b.get_num_tasks() - 1})")
        slot = self._slot(header, create=True)
        route_mujoco_warnings()
        fast = bool(header.get("fast", True))
        if hard:
            patch_model_cache()
        if fast:
            patch_fast_rendering()
        elif fast_rendering_patched():
            raise ValueError("this worker renders fast (patched at its first make): start a new one for high quality")
        if slot.env is not None:
            slot.env.close()
            slot.env = None
        info = b.get_task(task)
        states = np.asarray(b.get_task_init_states(task))  # the .npz, read with allow_pickle=False
        slot.env = OffScreenRenderEnv(
            bddl_file_name=b.get_task_bddl_file_path(task),
            camera_heights=size,
            camera_widths=size,
            camera_names=list(cameras) or ["agentview"],
            control_freq=20,
            hard_reset=hard,
            use_camera_obs=bool(cameras),
            has_offscreen_renderer=bool(cameras),
        )
        slot.task, slot.init_states, slot.cameras, slot.hard_reset = task, states, cameras, hard
        slot.env.seed(0)
        if not hard:  # builds the simulation and its render context once; later resets are soft
            self._quiet(slot, slot.env.reset)
        MUJOCO_WARNINGS.clear()  # building a scene may warn; only an episode's own warnings are reported
        return {
            "task": task,
            "name": info.name,
            "language": info.language,
            "bddl_language": slot.env.language_instruction,
            "init_states": len(states),
            "cameras": list(cameras),
            "camera_size": size,
            "hard_reset": hard,
            "pid": os.getpid(),
        }, {}

    @staticmethod
    def _render(slot: Slot, on: bool) -> None:
        observables = slot.env.env._observables
        for cam in slot.cameras:
            observables[f"{cam}_image"].set_enabled(on)

    def _quiet(self, slot: Slot, fn: Any, *args: Any) -> Any:
        """``fn`` with the cameras off (robosuite renders every enabled camera at a reset and an init state)."""
        self._render(slot, False)
        try:
            return fn(*args)
        finally:
            self._render(slot, True)

    @staticmethod
    def _look(slot: Slot) -> dict[str, Any]:
        """Every camera of the slot sampled now, in its own render context (robosuite makes a context
        current only when it is made: several environments in one process must switch)."""
        context = slot.env.env.sim._render_context_offscreen
        if context is not None:
            context.gl_ctx.make_current()
        return dict(slot.env.env._get_observations(force_update=True))

    def _obs(
        self, slot: Slot, raw: dict[str, Any], extra: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        import numpy as np

        arrays: dict[str, Any] = {}
        for cam in slot.cameras:
            if f"{cam}_image" in raw:
                arrays[cam] = np.ascontiguousarray(raw[f"{cam}_image"][::-1, ::-1])
        arrays["state"] = np.concatenate(
            [raw["robot0_eef_pos"], quat2axisangle(raw["robot0_eef_quat"]), raw["robot0_gripper_qpos"]]
        ).astype(np.float32)
        arrays["joint_pos"] = np.concatenate([raw["robot0_joint_pos"], raw["robot0_gripper_qpos"]]).astype(np.float32)
        arrays["joint_vel"] = np.concatenate([raw["robot0_joint_vel"], raw["robot0_gripper_qvel"]]).astype(np.float32)
        arrays["eef_pos"] = np.asarray(raw["robot0_eef_pos"], dtype=np.float32)
        arrays["eef_quat"] = np.asarray(raw["robot0_eef_quat"], dtype=np.float32)
        if slot.record:
            arrays["sim_state"] = np.asarray(slot.env.get_sim_state(), dtype=np.float64)
        reply = {"t": slot.t, "success": bool(slot.env.check_success()), **(extra or {})}
        if MUJOCO_WARNINGS:  # an unstable simulation: MuJoCo reset its state and went on; the client stops
            reply["mujoco_warnings"] = MUJOCO_WARNINGS[:5]
            MUJOCO_WARNINGS.clear()
        return reply, arrays

    def reset(self, header: dict[str, Any], arrays: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
        import numpy as np

        slot = self._slot(header)
        k = header.get("init_state", 0)
        settle = int(header.get("settle", 10))
        seed = int(header.get("seed", 0 if k is None else k)) % 2**32
        noise = float(header.get("noise", 0.0))
        if not 0.0 <= noise <= 1.0:
            raise ValueError(f"noise {noise}: 0-1")
        if k is not None and not 0 <= int(k) < len(slot.init_states):
            raise ValueError(f"init state {k}: the task's file holds 0-{len(slot.init_states) - 1}")
        env = slot.env
        self._render(slot, False)  # the reset's, init state's and settle steps' frames are never seen
        try:
            # the fixtures' placement (about 1 cm) is drawn from numpy's global generator in reset() and is
            # not part of the init state: seeded, so that init state k is the same episode every time
            env.seed(seed)
            env.reset()
            if k is not None:
                env.set_init_state(slot.init_states[int(k)])
            for _ in range(settle):
                env.step(SETTLE)
        finally:
            self._render(slot, True)
        slot.record, slot.noise = bool(header.get("record", False)), noise
        slot.rng = np.random.default_rng(seed)
        # the first frame afresh (a camera switched back on keeps a stale, zero frame until sampled)
        raw = self._look(slot)
        slot.t = 0
        slot.expert = None
        if header.get("expert"):
            from forgevla_cli.sim.libero.experts import expert_for

            slot.expert = expert_for(slot.task, env)
        return self._obs(slot, raw)

    def _step(self, slot: Slot, action: Any, render: bool) -> dict[str, Any]:
        import numpy as np

        a = np.clip(np.asarray(action, dtype=np.float64).reshape(7), -1.0, 1.0)
        # the cameras stay off during the step and render once at its end when asked: robosuite samples an
        # enabled camera at the first substep of each control period (a frame 1 substep old), and one
        # switched back on skips a period, so a frame asked for after unrendered steps would be missing
        raw, _, _, _ = self._quiet(slot, slot.env.step, a)
        if render:
            raw = self._look(slot)
        slot.t += 1
        return raw

    def step(self, header: dict[str, Any], arrays: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
        slot = self._slot(header)
        if "action" not in arrays or arrays["action"].size != 7:
            raise ValueError("step needs an 'action' array of 7 numbers")
        return self._obs(slot, self._step(slot, arrays["action"], bool(header.get("render", True))))

    def step_many(self, header: dict[str, Any], arrays: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
        """One step in each of ``slots`` (``actions``: one row each; ``render``: a flag each); the reply's
        arrays are named ``<slot>/<name>``, its ``steps`` holds each slot's ``t`` and ``success``."""
        slots, render = header.get("slots"), header.get("render")
        actions = arrays.get("actions")
        if not isinstance(slots, list) or not slots or len(set(slots)) != len(slots):
            raise ValueError("step_many needs a list of distinct slots")
        if not isinstance(render, list) or len(render) != len(slots):
            raise ValueError("step_many needs a render flag per slot")
        if actions is None or actions.shape != (len(slots), 7):
            raise ValueError(f"step_many needs 'actions' of shape ({len(slots)}, 7)")
        chosen = [self._slot({"slot": k}) for k in slots]
        steps: list[dict[str, Any]] = []
        out: dict[str, Any] = {}
        for k, slot, action, shown in zip(slots, chosen, actions, render, strict=True):
            reply, got = self._obs(slot, self._step(slot, action, bool(shown)))
            steps.append(reply)
            out.update({f"{k}/{name}": value for name, value in got.items()})
        return {"steps": steps}, out

    def expert_step(self, header: dict[str, Any], arrays: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
        import numpy as np

        slot = self._slot(header)
        if slot.expert is None:
            raise ValueError("no expert for this episode (reset with expert = true)")
        action = np.asarray(next(slot.expert), dtype=np.float64)
        if slot.noise:  # demonstrations that differ: noise on the motion, never on the gripper command
            action = action.copy()
            action[:6] += slot.rng.normal(0.0, slot.noise, 6)
        reply, out = self._obs(slot, self._step(slot, action, bool(header.get("render", True))))
        out["action"] = np.clip(action, -1.0, 1.0).astype(np.float32)
        return reply, out


def main() -> None:
    sys.path.insert(0, str(HERE.parents[2]))  # the folder that holds forgevla_cli (the wire format)
    from forgevla_cli.sim.wire import serve

    s = Session()
    handlers = {
        "tasks": s.tasks,
        "make": s.make,
        "reset": s.reset,
        "step": s.step,
        "step_many": s.step_many,
        "expert_step": s.expert_step,
    }
    serve(handlers, {"pid": os.getpid(), "python": sys.version.split()[0]})


if __name__ == "__main__":
    main()
