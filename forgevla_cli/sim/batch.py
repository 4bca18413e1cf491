"""A checkpoint's policy for several environments at once: one model call for every environment that
needs a chunk at a step, with the same preprocessing as :class:`~forgevla_cli.models.policy.CheckpointPolicy`
(each frame JPEG-encoded as logs are, decoded at the model's size; states normalised; ``state_delta``).

The model always runs on :data:`POLICY_BATCH` rows (the batch padded with copies of its last row): CPU
matrix products sum in an order that depends on the number of rows, so a row's actions would otherwise
differ in their last bits with how many environments share the call. At a fixed batch size a row's
result depends on that row alone, so an episode is the same whichever episodes run beside it, in
one environment per worker or several."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from forgevla_cli.errors import UsageError

POLICY_BATCH = 4
"""Rows per model call (more environments: several calls). Measured 2026-12-21 with the compact backbone
on one thread: 1 row ~10-18 ms, 4 rows ~23-26 ms, beside ~250 ms of simulation per chunk of 4 steps."""


@dataclass
class Row:
    """One environment's look: its instruction, frames by camera, state now and at its previous look."""

    instruction: str
    images: dict[str, npt.NDArray[np.uint8]]
    state: npt.NDArray[np.float32]
    previous: npt.NDArray[np.float32] | None


def frames_for(policy: Any, images: dict[str, npt.NDArray[np.uint8]]) -> list[npt.NDArray[np.uint8]]:
    """The frames the policy sees, in its camera order (a one-camera policy takes the only frame given
    under any name, as :class:`CheckpointPolicy` does)."""
    if len(policy.cameras) == 1:
        frame = images.get(policy.camera)
        if frame is None:
            if not images:
                raise UsageError("the simulator gave no frame where the policy needed one")
            frame = next(iter(images.values()))
        return [frame]
    missing = [c for c in policy.cameras if c not in images]
    if missing:
        raise UsageError(f"the policy sees cameras {policy.cameras}; the simulator gave no {missing[0]!r}")
    return [images[c] for c in policy.cameras]


def act_many(policy: Any, rows: list[Row]) -> list[npt.NDArray[np.float32]]:
    """Each row's chunk (its first ``execute`` actions, de-normalised), in row order."""
    import torch

    from forgevla_cli.imaging import CAMERA_JPEG_QUALITY, encode_jpeg
    from forgevla_cli.models.inputs import decode_frame
    from forgevla_cli.models.policy import frames_tensor, state_input

    for row in rows:
        if row.instruction not in policy.instructions:
            raise UsageError(f"the checkpoint does not know the instruction {row.instruction!r}")

    def seen(frame: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
        return decode_frame(encode_jpeg(frame, CAMERA_JPEG_QUALITY), policy.size)

    images = np.stack([np.stack([seen(f) for f in frames_for(policy, r.images)]) for r in rows])
    mean, std = policy.state_mean, policy.state_std
    states = []
    for r in rows:
        s = (np.asarray(r.state, dtype=np.float32) - mean) / std
        if policy.state_delta:
            before = s if r.previous is None else (np.asarray(r.previous, np.float32) - mean) / std
            s = state_input(s, before)
        states.append(s)
    state = np.stack(states).astype(np.float32)
    texts = [r.instruction for r in rows]
    out: list[npt.NDArray[np.float32]] = []
    for lo in range(0, len(rows), POLICY_BATCH):
        idx = list(range(lo, min(lo + POLICY_BATCH, len(rows))))
        padded = idx + [idx[-1]] * (POLICY_BATCH - len(idx))
        with torch.inference_mode():
            chunk, _ = policy.model(
                frames_tensor(images[padded]), torch.from_numpy(state[padded]), [texts[i] for i in padded]
            )
        got = chunk.numpy()[: len(idx)] * policy.action_std + policy.action_mean
        out.extend(np.asarray(c[: policy.execute], dtype=np.float32) for c in got)
    return out
