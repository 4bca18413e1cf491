"""The LIBERO side of the ``libero-goal`` suite: run as a script by the LIBERO venv's python (``make
setup-libero``), it serves ``forgevla_cli.sim.wire`` requests on stdin/stdout and imports nothing else of
forgevla (robosuite 1.4 lives only in that venv).

Requests: ``make`` (task, camera size), ``tasks`` (the benchmark's own list, to check ours against),
``reset`` (init state k of the task's file, LeRobot's protocol: reset, ``set_init_state``, 10 settle steps
of ``[0, 0, 0, 0, 0, 0, -1]``), ``step`` (an ``action`` array, clipped to [-1, 1]) and ``expert_step``
(the task's scripted expert acts on the simulator's privileged state). Observations: each camera's
frame rotated 180 degrees (robosuite 1.4 renders upside down; LIBERO-trained models see it upright, as
LeRobot's wrapper gives it), ``state`` = eef position, eef axis-angle, gripper qpos (8 floats, LeRobot's),
``success`` = ``env.check_success()``; ``proprio`` = arm + finger joint positions (9), their velocities
(9), eef position and quaternion (x, y, z, w) as ``forgevla simulate`` logs them; with ``record`` on the
reset, ``sim_state`` (the flattened MuJoCo state, LIBERO's ``states``) at every step too.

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


def patch_fast_rendering() -> None:
    """Shadows, reflections, skybox and multisampling off in every render context robosuite makes
    (8-11 steps/s on these CPUs instead of ~3)."""
    import mujoco
    from robosuite.utils import binding_utils

    original = binding_utils.MjRenderContext.__init__
    if getattr(original, "_forgevla_fast", False):
        return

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

    fast_init._forgevla_fast = True  # type: ignore[attr-defined]
    binding_utils.MjRenderContext.__init__ = fast_init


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


class Session:
    """One task's environment at a time."""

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

    def _benchmark(self) -> Any:
        from libero.libero import benchmark

        return benchmark.get_benchmark_dict()[SUITE]()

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
        if not 16 <= size <= 512:
            raise ValueError(f"camera_size {size}: 16-512")
        b = self._benchmark()
        if not 0 <= task < b.get_num_tasks():
            raise ValueError(f"no task {task} in {SUITE} (0-{b.get_num_tasks() - 1})")
        route_mujoco_warnings()
        fast = bool(header.get("fast", True))
        if fast:
            patch_fast_rendering()
        elif fast_rendering_patched():
            raise ValueError("this worker renders fast (patched at its first make): start a new one for high quality")
        if self.env is not None:
            self.env.close()
            self.env = None
        info = b.get_task(task)
        states = np.asarray(b.get_task_init_states(task))  # the .npz, read with allow_pickle=False
        self.env = OffScreenRenderEnv(
            bddl_file_name=b.get_task_bddl_file_path(task),
            camera_heights=size,
            camera_widths=size,
            camera_names=list(cameras),
            control_freq=20,
            hard_reset=False,
            use_camera_obs=bool(cameras),
        )
        self.env.seed(0)
        self.env.reset()  # builds the simulation and its render context once; later resets are soft
        self.task, self.init_states, self.cameras = task, states, cameras
        MUJOCO_WARNINGS.clear()  # building a scene may warn; only an episode's own warnings are reported
        return {
            "task": task,
            "name": info.name,
            "language": info.language,
            "bddl_language": self.env.language_instruction,
            "init_states": len(states),
            "cameras": list(cameras),
            "camera_size": size,
            "pid": os.getpid(),
        }, {}

    def _need_env(self) -> None:
        if self.env is None:
            raise ValueError("no task made yet (make first)")

    def _render(self, on: bool) -> None:
        observables = self.env.env._observables
        for cam in self.cameras:
            observables[f"{cam}_image"].set_enabled(on)

    def _obs(self, raw: dict[str, Any], extra: dict[str, Any] | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
        import numpy as np

        arrays: dict[str, Any] = {}
        for cam in self.cameras:
            if f"{cam}_image" in raw:
                arrays[cam] = np.ascontiguousarray(raw[f"{cam}_image"][::-1, ::-1])
        arrays["state"] = np.concatenate(
            [raw["robot0_eef_pos"], quat2axisangle(raw["robot0_eef_quat"]), raw["robot0_gripper_qpos"]]
        ).astype(np.float32)
        arrays["joint_pos"] = np.concatenate([raw["robot0_joint_pos"], raw["robot0_gripper_qpos"]]).astype(np.float32)
        arrays["joint_vel"] = np.concatenate([raw["robot0_joint_vel"], raw["robot0_gripper_qvel"]]).astype(np.float32)
        arrays["eef_pos"] = np.asarray(raw["robot0_eef_pos"], dtype=np.float32)
        arrays["eef_quat"] = np.asarray(raw["robot0_eef_quat"], dtype=np.float32)
        if self.record:
            arrays["sim_state"] = np.asarray(self.env.get_sim_state(), dtype=np.float64)
        reply = {"t": self.t, "success": bool(self.env.check_success()), **(extra or {})}
        if MUJOCO_WARNINGS:  # an unstable simulation: MuJoCo reset its state and went on; the client stops
            reply["mujoco_warnings"] = MUJOCO_WARNINGS[:5]
            MUJOCO_WARNINGS.clear()
        return reply, arrays

    def reset(self, header: dict[str, Any], arrays: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
        import numpy as np

        self._need_env()
        k = header.get("init_state", 0)
        settle = int(header.get("settle", 10))
        seed = int(header.get("seed", 0 if k is None else k)) % 2**32
        # the fixtures' placement (about 1 cm) is drawn from numpy's global generator in reset() and is not
        # part of the init state: seeded, so that init state k is the same episode every time
        self.env.seed(seed)
        self.env.reset()
        if k is not None:
            self.env.set_init_state(self.init_states[int(k) % len(self.init_states)])
        self.record = bool(header.get("record", False))
        self.noise = float(header.get("noise", 0.0))
        if not 0.0 <= self.noise <= 1.0:
            raise ValueError(f"noise {self.noise}: 0-1")
        self.rng = np.random.default_rng(seed)
        self._render(False)  # the settle steps' frames are never seen: not rendered
        try:
            for _ in range(settle):
                self.env.step(SETTLE)
        finally:
            self._render(True)
        # the first frame afresh (a camera switched back on keeps a stale, zero frame until sampled)
        raw = self.env.env._get_observations(force_update=True)
        self.t = 0
        self.expert = None
        if header.get("expert"):
            from forgevla_cli.sim.libero.experts import expert_for

            self.expert = expert_for(self.task, self.env)
        return self._obs(raw)

    def _step(self, action: Any, render: bool) -> dict[str, Any]:
        import numpy as np

        a = np.clip(np.asarray(action, dtype=np.float64).reshape(7), -1.0, 1.0)
        # the cameras stay off during the step and render once at its end when asked: robosuite samples an
        # enabled camera at the first substep of each control period (a frame 1 substep old), and one
        # switched back on skips a period, so a frame asked for after unrendered steps would be missing
        self._render(False)
        try:
            raw, _, _, _ = self.env.step(a)
        finally:
            self._render(True)
        if render:
            raw = self.env.env._get_observations(force_update=True)
        self.t += 1
        return raw

    def step(self, header: dict[str, Any], arrays: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
        self._need_env()
        if "action" not in arrays or arrays["action"].size != 7:
            raise ValueError("step needs an 'action' array of 7 numbers")
        return self._obs(self._step(arrays["action"], bool(header.get("render", True))))

    def expert_step(self, header: dict[str, Any], arrays: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
        import numpy as np

        self._need_env()
        if self.expert is None:
            raise ValueError("no expert for this episode (reset with expert = true)")
        action = np.asarray(next(self.expert), dtype=np.float64)
        if self.noise:  # demonstrations that differ: noise on the motion, never on the gripper command
            action = action.copy()
            action[:6] += self.rng.normal(0.0, self.noise, 6)
        reply, out = self._obs(self._step(action, bool(header.get("render", True))))
        out["action"] = np.clip(action, -1.0, 1.0).astype(np.float32)
        return reply, out


def main() -> None:
    sys.path.insert(0, str(HERE.parents[2]))  # the folder that holds forgevla_cli (the wire format)
    from forgevla_cli.sim.wire import serve

    s = Session()
    handlers = {"tasks": s.tasks, "make": s.make, "reset": s.reset, "step": s.step, "expert_step": s.expert_step}
    serve(handlers, {"pid": os.getpid(), "python": sys.version.split()[0]})


if __name__ == "__main__":
    main()
