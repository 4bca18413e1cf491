"""``torchvision.transforms.v2.functional`` stand-in: importable, every attribute raises."""

from __future__ import annotations

from typing import Any


def __getattr__(name: str) -> Any:
    if name.startswith("__"):
        raise AttributeError(name)
    from ... import _unsupported

    raise AttributeError(str(_unsupported(f"torchvision.transforms.v2.functional.{name}")))
