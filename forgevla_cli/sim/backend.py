"""Importing robosuite quietly: it logs setup advice (macro files, optional robots) on every import."""

from __future__ import annotations

import contextlib
import io
import logging
import os
import sys
from typing import Any

from forgevla_cli.errors import UsageError


def import_robosuite() -> Any:
    """robosuite with its console logger at ERROR; a clear error when it or a renderer is missing."""
    if "robosuite" in sys.modules:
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
    logger = logging.getLogger("robosuite_logs")
    logger.setLevel(logging.ERROR)
    for handler in logger.handlers:
        if isinstance(handler, logging.StreamHandler) and not isinstance(handler, logging.FileHandler):
            handler.setStream(sys.stderr)
    return robosuite
