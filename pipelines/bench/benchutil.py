"""What the benchmark scripts share: running forgevla commands as a user would."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path


def forgevla(*args: str, cwd: Path) -> str:
    """``forgevla -q ARGS`` in ``cwd`` (this interpreter); its stdout, or exit with its error."""
    cmd = [sys.executable, "-m", "forgevla_cli", "-q", *args]
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(args)} failed ({proc.returncode}): {proc.stderr.strip()[-800:]}")
    return proc.stdout
