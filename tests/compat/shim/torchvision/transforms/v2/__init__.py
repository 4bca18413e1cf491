"""``torchvision.transforms.v2`` stand-in: the names ``lerobot/datasets/transforms.py`` imports, nothing usable.

Image augmentations are not part of what the forgevla checks run; building or calling any of them raises.
"""

from __future__ import annotations

from typing import Any

import torch

from ... import _unsupported
from . import functional


class Transform(torch.nn.Module):
    """Base class, so that ``class X(Transform)`` in lerobot imports; using a transform raises."""

    def forward(self, *inputs: Any) -> Any:
        raise _unsupported(f"torchvision.transforms.v2.Transform ({type(self).__name__})")

    def _call_kernel(self, *args: Any, **kwargs: Any) -> Any:
        raise _unsupported("torchvision.transforms.v2.Transform._call_kernel")


def __getattr__(name: str) -> Any:
    if name.startswith("__"):
        raise AttributeError(name)
    raise AttributeError(str(_unsupported(f"torchvision.transforms.v2.{name}")))


__all__ = ["Transform", "functional"]
