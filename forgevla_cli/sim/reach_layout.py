"""Layout of the ``tabletop-reach`` scene, importable without robosuite."""

from __future__ import annotations

COLOURS: dict[str, tuple[float, float, float, float]] = {
    "red": (0.85, 0.1, 0.1, 1.0),
    "green": (0.1, 0.75, 0.15, 1.0),
    "blue": (0.1, 0.25, 0.9, 1.0),
    "yellow": (0.95, 0.85, 0.1, 1.0),
    "purple": (0.6, 0.15, 0.75, 1.0),
}
SHAPES = ("cube", "ball")
OBJECTS = [f"{c}_{s}" for s in SHAPES for c in COLOURS]
HALF = 0.03
SLOTS_X = (-0.09, 0.07)
SLOTS_Y = (-0.24, -0.12, 0.0, 0.12, 0.24)
JITTER = 0.02
# The fixed arrangement: slot k (x-major over SLOTS_X x SLOTS_Y) of each object in OBJECTS order, chosen so
# that a cube and the ball of its colour are never neighbours.
FIXED_ORDER = (0, 6, 2, 8, 4, 7, 3, 9, 5, 1)
TOUCH_XY = 0.025
TOUCH_Z = 0.02
