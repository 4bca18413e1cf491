"""Importing robosuite quietly: it logs setup advice (macro files, optional robots) on every import;
MuJoCo's warnings go to stderr and are kept for the rollout to check."""

from __future__ import annotations

import contextlib
import io
import logging
import os
import sys
from typing import Any

from forgevla_cli.errors import UsageError


class MujocoWarnings:
    """MuJoCo's warning handler for this process: each warning on stderr (MuJoCo's own handler prints it
    on stdout, which breaks ``--json``, and appends it to MUJOCO_LOG.TXT in the current folder), kept
    until :meth:`take` (an unstable simulation is reset by MuJoCo and goes on: a rollout must not)."""

    def __init__(self) -> None:
        self.seen: list[str] = []

    def __call__(self, text: str | bytes) -> None:
        line = text.decode(errors="replace") if isinstance(text, bytes) else str(text)
        self.seen.append(line)
        sys.stderr.write(f"warning: MuJoCo: {line}\n")

    def take(self) -> list[str]:
        seen, self.seen = self.seen, []
        return seen


MUJOCO_WARNINGS = MujocoWarnings()
"""One per process, as MuJoCo's handler is."""


def route_mujoco_warnings() -> MujocoWarnings:
    """Install :data:`MUJOCO_WARNINGS` as MuJoCo's warning handler (once; cheap to call again)."""
    import mujoco

    if mujoco.get_mju_user_warning() is not MUJOCO_WARNINGS:
        mujoco.set_mju_user_warning(MUJOCO_WARNINGS)
    return MUJOCO_WARNINGS


def import_robosuite() -> Any:
    """robosuite with its console logger at ERROR and MuJoCo's warnings routed to stderr; a clear error
    when it or a renderer is missing."""
    if "robosuite" in sys.modules:
        route_mujoco_warnings()
        return sys.modules["robosuite"]
    os.environ.setdefault("MUJOCO_GL", "egl")
    buffer = io.StringIO()
    try:
        with contextlib.redirect_stderr(buffer):
            import robosuite
    except ImportError as err:
        raise UsageError(
            f"simulation needs robosuite 1.5.2 ({err}); run `make setup` or `pip install --no-deps robosuite==1.5.2`"
        ) from err
    route_mujoco_warnings()
    logger = logging.getLogger("robosuite_logs")
    logger.setLevel(logging.ERROR)
    for handler in logger.handlers:
        if isinstance(handler, logging.StreamHandler) and not isinstance(handler, logging.FileHandler):
            handler.setStream(sys.stderr)
    return robosuite
