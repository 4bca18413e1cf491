"""A minimal stand-in for ``torchvision``, for LeRobot's dataset code only.

PyPI's torchvision wheels link the CUDA build of libtorch and cannot load beside the CPU torch that the LeRobot
checking venv (``make setup-lerobot``) uses. ``lerobot.datasets`` (0.4.4) needs, from torchvision:

* ``torchvision.transforms.ToTensor`` (``lerobot/datasets/utils.py``, to turn decoded PNG/JPEG images into
  float32 CHW tensors in [0, 1]);
* ``torchvision.set_video_backend`` and ``torchvision.io.VideoReader`` with the ``"pyav"`` backend
  (``lerobot/datasets/video_utils.py``, to decode video features when torchcodec is absent);
* the names ``torchvision.transforms.v2``, ``v2.Transform`` and ``v2.functional`` at import time only
  (``lerobot/datasets/transforms.py``, image augmentations).

This package provides exactly those, with torchvision's semantics. Everything else raises an error that names this
shim. It lives in ``tests/compat/shim`` and is put on PYTHONPATH by ``tests/compat/lerobot.py`` only when running
the LeRobot venv's python; it is never importable from the project venv.
"""

from __future__ import annotations

from typing import Any

__version__ = "0.0.0+forgevla.shim"

_VIDEO_BACKEND = "pyav"


def _unsupported(what: str) -> NotImplementedError:
    return NotImplementedError(
        f"{what} is not provided by the forgevla torchvision stand-in (tests/compat/shim/torchvision), which only "
        "covers what lerobot.datasets needs to read and write datasets"
    )


def set_video_backend(backend: str) -> None:
    """Only the ``"pyav"`` backend exists here (``"video_reader"`` and ``"cuda"`` need torchvision's C++ ops)."""
    global _VIDEO_BACKEND
    if backend != "pyav":
        raise _unsupported(f"video backend {backend!r}")
    _VIDEO_BACKEND = backend


def get_video_backend() -> str:
    return _VIDEO_BACKEND


from . import io, transforms  # noqa: E402


def __getattr__(name: str) -> Any:
    if name.startswith("__"):
        raise AttributeError(name)
    raise AttributeError(str(_unsupported(f"torchvision.{name}")))


__all__ = ["get_video_backend", "io", "set_video_backend", "transforms"]
