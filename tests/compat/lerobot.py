"""Run LeRobot's own dataset code (``LeRobotDataset``) from forgevla's tests, in the LeRobot checking venv.

LeRobot 0.4.4 cannot share the project venv (it pins torch<2.11), so ``make setup-lerobot`` builds a venv of its
own (``.venv-lerobot``) and the tests drive ``tests/compat/lerobot_probe.py`` in it as a subprocess. This module
runs in the project venv and never imports lerobot.

The subprocess gets ``tests/compat/shim`` on PYTHONPATH (a stand-in ``torchvision``, see its docstring),
``HF_HUB_OFFLINE=1``/``HF_DATASETS_OFFLINE=1`` (LeRobot falls back to the Hub when local metadata is not what it
expects, which here only hangs or fails), and ``HF_HOME``/``HF_LEROBOT_HOME``/``HF_DATASETS_CACHE`` in a fresh
temporary folder per call, so nothing touches the home directory.

The npz layouts of ``read`` and ``write`` are documented in ``lerobot_probe.py``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from collections.abc import Mapping
from pathlib import Path

import numpy as np

COMPAT_DIR = Path(__file__).resolve().parent
REPO_ROOT = COMPAT_DIR.parent.parent
PROBE = COMPAT_DIR / "lerobot_probe.py"
SHIM_DIR = COMPAT_DIR / "shim"
LEROBOT_VENV = Path(os.environ.get("FORGEVLA_LEROBOT_VENV") or REPO_ROOT / ".venv-lerobot")
LEROBOT_PY = LEROBOT_VENV / "bin" / "python"
SETUP_HINT = "run `make setup-lerobot` (builds the LeRobot checking venv, or set FORGEVLA_LEROBOT_VENV)"


class LeRobotProbeError(RuntimeError):
    """The probe exited non-zero; the message carries its stderr (last line: what failed)."""


def lerobot_available() -> bool:
    """True when the LeRobot venv exists and its python runs."""
    return LEROBOT_PY.is_file() and os.access(LEROBOT_PY, os.X_OK)


def require_lerobot() -> None:
    """Raise (not skip) when the LeRobot venv is missing, saying how to build it."""
    if not lerobot_available():
        raise LeRobotProbeError(f"LeRobot venv not found at {LEROBOT_VENV}: {SETUP_HINT}")


def probe_env(cache_dir: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "VIRTUAL_ENV", "HF_"))}
    hf = cache_dir / "hf"
    env.update(
        PYTHONPATH=str(SHIM_DIR),
        PYTHONNOUSERSITE="1",
        HF_HUB_OFFLINE="1",
        HF_DATASETS_OFFLINE="1",
        HF_HUB_DISABLE_TELEMETRY="1",
        HF_DATASETS_DISABLE_PROGRESS_BARS="1",
        HF_HOME=str(hf),
        HF_LEROBOT_HOME=str(hf / "lerobot"),
        HF_DATASETS_CACHE=str(hf / "datasets"),
        XDG_CACHE_HOME=str(cache_dir / "xdg"),
        MPLCONFIGDIR=str(cache_dir / "mpl"),
        TORCHINDUCTOR_CACHE_DIR=str(cache_dir / "inductor"),
        OMP_NUM_THREADS=os.environ.get("OMP_NUM_THREADS", "1"),
    )
    return env


def run_probe(*args: str | os.PathLike[str], timeout: float = 300) -> subprocess.CompletedProcess[str]:
    """Run ``lerobot_probe.py ARGS...`` with the LeRobot venv's python; raise with its stderr if it fails."""
    require_lerobot()
    # -P: no script folder on sys.path (it holds this module, named like the lerobot package)
    cmd = [str(LEROBOT_PY), "-P", str(PROBE), *(os.fspath(a) for a in args)]
    with tempfile.TemporaryDirectory(prefix="forgevla-lerobot-") as cache:
        try:
            proc = subprocess.run(
                cmd,
                env=probe_env(Path(cache)),
                cwd=cache,
                capture_output=True,
                text=True,
                timeout=timeout,
                check=False,
            )
        except subprocess.TimeoutExpired as exc:
            raise LeRobotProbeError(f"lerobot_probe {' '.join(cmd[3:])} timed out after {timeout:g} s") from exc
    if proc.returncode != 0:
        tail = "\n".join(proc.stderr.strip().splitlines()[-30:])
        raise LeRobotProbeError(
            f"lerobot_probe {' '.join(cmd[3:])} exited with {proc.returncode}:\n{tail or '(no stderr)'}"
        )
    return proc


def read_with_lerobot(
    root: str | os.PathLike[str], repo_id: str = "local/x", timeout: float = 300
) -> dict[str, np.ndarray]:
    """Open ``root`` with ``LeRobotDataset``, walk every item; the arrays of the probe's ``read`` npz."""
    with tempfile.TemporaryDirectory(prefix="forgevla-lerobot-read-") as tmp:
        out = Path(tmp) / "read.npz"
        run_probe("read", root, out, "--repo-id", repo_id, timeout=timeout)
        with np.load(out, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}


def write_with_lerobot(
    root: str | os.PathLike[str],
    spec: Mapping[str, np.ndarray | list[str] | list[int] | int | float],
    videos: bool = False,
    vcodec: str = "h264",
    repo_id: str = "local/x",
    timeout: float = 300,
) -> Path:
    """Create a dataset at ``root`` (must not exist) with LeRobot's writer from ``spec`` (keys: see the probe).

    Strings (``tasks``) may be given as a list of str; they are stored as a fixed-width unicode array.
    """
    arrays: dict[str, np.ndarray] = {}
    for key, value in spec.items():
        arr = np.asarray(value)
        if arr.dtype == object:
            arr = np.asarray([str(v) for v in value])  # type: ignore[union-attr]
        arrays[key] = arr
    with tempfile.TemporaryDirectory(prefix="forgevla-lerobot-write-") as tmp:
        spec_path = Path(tmp) / "spec.npz"
        np.savez(spec_path, **arrays)  # type: ignore[arg-type]
        args: list[str | os.PathLike[str]] = ["write", root, spec_path, "--repo-id", repo_id]
        if videos:
            args += ["--videos", "--vcodec", vcodec]
        run_probe(*args, timeout=timeout)
    return Path(root)


if __name__ == "__main__":  # python -m tests.compat.lerobot read DIR  -> prints a summary
    if len(sys.argv) == 3 and sys.argv[1] == "read":
        for key, value in read_with_lerobot(sys.argv[2]).items():
            print(key, value.dtype, value.shape, value if value.ndim == 0 else "")
    else:
        print("usage: python -m tests.compat.lerobot read DIR", file=sys.stderr)
        sys.exit(2)
