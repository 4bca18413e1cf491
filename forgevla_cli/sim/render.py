"""Fast offscreen rendering settings for robosuite environments (CPU, EGL)."""

from __future__ import annotations

from typing import Any

import numpy as np


def look_at_quat(pos: np.ndarray, target: np.ndarray, up: np.ndarray | None = None) -> np.ndarray:
    """MuJoCo camera quaternion (w, x, y, z) at ``pos`` looking at ``target`` (cameras look along -z)."""
    up = np.array([0.0, 0.0, 1.0]) if up is None else up
    forward = target - pos
    forward = forward / np.linalg.norm(forward)
    z = -forward
    x = np.cross(up, z)
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    rot = np.stack([x, y, z], axis=1)
    w = np.sqrt(max(1e-12, 1.0 + rot[0, 0] + rot[1, 1] + rot[2, 2])) / 2.0
    return np.array(
        [
            w,
            (rot[2, 1] - rot[1, 2]) / (4 * w),
            (rot[0, 2] - rot[2, 0]) / (4 * w),
            (rot[1, 0] - rot[0, 1]) / (4 * w),
        ]
    )


def fast_model_visuals(sim: Any) -> None:
    """No shadow map and no multisampling: set before the render context is created."""
    quality = sim.model._model.vis.quality
    quality.shadowsize = 0
    quality.offsamples = 0


def fast_scene_flags(sim: Any) -> None:
    """Turn off shadows and reflections on the offscreen render context."""
    import mujoco

    ctx = sim._render_context_offscreen
    if ctx is not None:
        ctx.scn.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        ctx.scn.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0


def render_rgb(sim: Any, camera: str, height: int, width: int) -> np.ndarray:
    """An H x W x 3 uint8 RGB frame the right way up (MuJoCo renders bottom-up)."""
    frame = sim.render(width=width, height=height, camera_name=camera)
    return np.ascontiguousarray(frame[::-1])
