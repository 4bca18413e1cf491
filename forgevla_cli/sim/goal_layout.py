"""Layout of the ``tabletop-goal`` scene, importable without robosuite."""

from __future__ import annotations

BLOCK_COLOURS: dict[str, tuple[float, float, float, float]] = {
    "red": (0.85, 0.1, 0.1, 1.0),
    "green": (0.1, 0.7, 0.15, 1.0),
    "blue": (0.1, 0.25, 0.9, 1.0),
    "yellow": (0.95, 0.85, 0.1, 1.0),
}
PAD_COLOURS: dict[str, tuple[float, float, float, float]] = {
    "orange": (1.0, 0.5, 0.0, 1.0),
    "purple": (0.55, 0.1, 0.7, 1.0),
    "black": (0.08, 0.08, 0.08, 1.0),
    "cyan": (0.0, 0.8, 0.85, 1.0),
}
BLOCKS = list(BLOCK_COLOURS)
PADS = list(PAD_COLOURS)
BLOCK_HALF = 0.022
PAD_HALF = 0.045
PAD_THICK = 0.002
SLOTS_X = (-0.09, 0.07)
SLOTS_Y = (-0.21, -0.07, 0.07, 0.21)
JITTER = 0.015
# The fixed arrangement: slot k (x-major over SLOTS_X x SLOTS_Y) for blocks 0-3, then pads 0-3, a
# checkerboard so that every block sits next to pads and carries go both along and across the table.
FIXED_ORDER = (0, 5, 2, 7, 4, 1, 6, 3)
YAW_NOISE = 0.25  # radians; blocks spawn near-aligned so that a top grasp needs no wrist turn
HORIZON = 160
