"""``torchvision.transforms`` stand-in: ``ToTensor`` only (plus the ``v2`` names imported by lerobot)."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from .. import _unsupported


class ToTensor:
    """Same conversion as torchvision's ``ToTensor``.

    A PIL image or an HxWxC ``numpy.ndarray`` becomes a CxHxW tensor; 8-bit data (PIL modes ``L``, ``LA``, ``P``,
    ``RGB``, ``RGBA``, ``CMYK``, ``YCbCr``, ``1``; ndarrays of dtype uint8) is scaled to float32 in [0, 1], other
    data keeps its dtype and values, as in torchvision.
    """

    def __call__(self, pic: Any) -> torch.Tensor:
        if isinstance(pic, np.ndarray):
            arr = pic
            if arr.ndim == 2:
                arr = arr[:, :, None]
            if arr.ndim != 3:
                raise ValueError(f"ToTensor expects an HxW or HxWxC array, got shape {arr.shape}")
        else:
            try:
                mode = pic.mode
            except AttributeError:
                raise TypeError(f"ToTensor expects a PIL image or a numpy.ndarray, got {type(pic)}") from None
            arr = np.array(pic, copy=True)
            if mode == "1":
                arr = arr.astype(np.uint8) * 255
            if arr.ndim == 2:
                arr = arr[:, :, None]
        tensor = torch.from_numpy(np.ascontiguousarray(arr.transpose(2, 0, 1)))
        if tensor.dtype == torch.uint8:
            return tensor.to(torch.float32).div(255)
        return tensor

    def __repr__(self) -> str:
        return "ToTensor()"


from . import v2  # noqa: E402


def __getattr__(name: str) -> Any:
    if name.startswith("__"):
        raise AttributeError(name)
    raise AttributeError(str(_unsupported(f"torchvision.transforms.{name}")))


__all__ = ["ToTensor", "v2"]
