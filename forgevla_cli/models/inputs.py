"""Episodes -> model inputs: frames decoded straight to the backbone's size, actions normalised.

Shared by classifier training and annotation so that both see exactly the same windows.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt
import torch

from forgevla_cli.imaging import DecodeError

_REDUCED = {2: cv2.IMREAD_REDUCED_COLOR_2, 4: cv2.IMREAD_REDUCED_COLOR_4, 8: cv2.IMREAD_REDUCED_COLOR_8}


def decode_frame(data: bytes, size: tuple[int, int]) -> npt.NDArray[np.uint8]:
    """Encoded frame -> ``size`` (height, width) RGB uint8.

    JPEG frames at an integer multiple of the size decode at reduced scale (the decoder skips the work);
    anything else is decoded in full and resized with area averaging.
    """
    if not data:
        raise DecodeError("stored image is empty")  # cv2.imdecode asserts on an empty buffer
    buf = np.frombuffer(data, dtype=np.uint8)
    bgr = None
    if data[:2] == b"\xff\xd8":
        shape = _jpeg_shape(data)
        if shape is not None and shape[0] % size[0] == 0 and shape[0] // size[0] == shape[1] // size[1]:
            factor = shape[0] // size[0]
            if factor in _REDUCED and shape[1] == size[1] * factor:
                bgr = cv2.imdecode(buf, _REDUCED[factor])
            elif factor == 1:
                bgr = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    if bgr is None:
        bgr = cv2.imdecode(buf, cv2.IMREAD_COLOR)
        if bgr is None:
            raise DecodeError("stored image does not decode")
    if bgr.shape[:2] != size:
        bgr = cv2.resize(bgr, (size[1], size[0]), interpolation=cv2.INTER_AREA)
    return np.asarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), dtype=np.uint8)


def _jpeg_shape(data: bytes) -> tuple[int, int] | None:
    """(height, width) from the JPEG's start-of-frame marker, without decoding."""
    i = 2
    n = len(data)
    while i + 9 < n:
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        seg = int.from_bytes(data[i + 2 : i + 4], "big")
        if marker in (0xC0, 0xC1, 0xC2):
            return int.from_bytes(data[i + 5 : i + 7], "big"), int.from_bytes(data[i + 7 : i + 9], "big")
        i += 2 + seg
    return None


@dataclass
class EpisodeInputs:
    """One episode ready for windowing: frames (T x H x W x 3 uint8) and normalised actions (T x A)."""

    frames: npt.NDArray[np.uint8]
    actions: npt.NDArray[np.float32]

    def __len__(self) -> int:
        return int(self.actions.shape[0])


def episode_inputs(
    encoded: list[bytes],
    actions: npt.NDArray[np.float32],
    size: tuple[int, int],
    action_mean: npt.NDArray[np.float32],
    action_std: npt.NDArray[np.float32],
    needed: npt.NDArray[np.int64] | None = None,
) -> EpisodeInputs:
    """Decode the frames (only the ``needed`` indices when given; the others stay black)."""
    frames = np.zeros((len(encoded), size[0], size[1], 3), dtype=np.uint8)
    indices = range(len(encoded)) if needed is None else np.unique(needed)
    for i in indices:
        frames[i] = decode_frame(encoded[i], size)
    norm = ((actions - action_mean) / action_std).astype(np.float32)
    return EpisodeInputs(frames, norm)


def window_frame_indices(
    starts: list[int] | npt.NDArray[np.int64], offsets: npt.NDArray[np.int64], reference: bool = False
) -> npt.NDArray[np.int64]:
    """Every frame index the windows at ``starts`` show (the episode's first frame too with ``reference``)."""
    idx = (np.asarray(starts, dtype=np.int64)[:, None] + offsets[None, :]).ravel()
    return np.concatenate([[0], idx]).astype(np.int64) if reference else idx


def window_batch(
    episodes: list[EpisodeInputs],
    starts: list[tuple[int, int]],
    window: int,
    offsets: npt.NDArray[np.int64],
    reference: bool = False,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(episode, start) pairs -> frames B x F x 3 x H x W float in [0, 1] and actions B x window x A.

    With ``reference`` the episode's first frame comes first: the frame the motion channels compare with.
    """
    lead = np.zeros(1, dtype=np.int64)
    frames = np.stack(
        [episodes[e].frames[np.concatenate([lead, s + offsets]) if reference else s + offsets] for e, s in starts]
    )
    actions = np.stack([episodes[e].actions[s : s + window] for e, s in starts])
    images = torch.from_numpy(frames).permute(0, 1, 4, 2, 3).float().div_(255.0)
    return images, torch.from_numpy(actions)


def random_shift(images: torch.Tensor, pad: int, generator: torch.Generator) -> torch.Tensor:
    """Random-shift augmentation (pad by replication, crop back), one shift per window."""
    b, f, c, h, w = images.shape
    x = torch.nn.functional.pad(images.flatten(0, 1), (pad, pad, pad, pad), mode="replicate").view(
        b, f, c, h + 2 * pad, w + 2 * pad
    )
    dy = torch.randint(0, 2 * pad + 1, (b,), generator=generator)
    dx = torch.randint(0, 2 * pad + 1, (b,), generator=generator)
    return torch.stack([x[i, :, :, dy[i] : dy[i] + h, dx[i] : dx[i] + w] for i in range(b)])
