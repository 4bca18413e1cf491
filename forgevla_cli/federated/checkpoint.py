"""The global checkpoint file ``global-NNNN.pt``: a dict of tensors and plain values, validated on load.

Read with ``torch.load(weights_only=True, mmap=True)`` only: nothing but tensors and plain values is
ever unpickled. Its sha256 (what updates name as ``base_sha256``) is computed while it is written and
kept beside it in ``global-NNNN.pt.sha256`` with the file's size and mtime, so that the sites do not
re-read a multi-gigabyte checkpoint every round; a file whose size or mtime changed is hashed again.
The server never trusts the sidecar: it hashes the checkpoint it aggregates onto.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
from pathlib import Path
from typing import IO, Any

from forgevla_cli.errors import ForgevlaError, UsageError
from forgevla_cli.fsutil import atomic_file, atomic_write_json, hash_files
from forgevla_cli.torchfiles import check_finite, load_format_file

FORMAT = {"name": "forgevla-global", "version": 1}
REQUIRED = ("format", "round", "config", "instructions", "params", "trainable", "bank", "norm")


class CheckpointError(ForgevlaError):
    """A file that is not a valid global checkpoint."""


def checkpoint_path(folder: Path, round_index: int) -> Path:
    """The checkpoint of a round in a checkpoint folder: ``global-NNNN.pt``."""
    return folder / f"global-{round_index:04d}.pt"


def next_checkpoint_path(current: Path, round_index: int) -> Path:
    """``global-NNNN.pt`` for the next round, beside the current checkpoint."""
    return checkpoint_path(current.parent, round_index + 1)


def federation_origin(checkpoint: dict[str, Any], sha256: str) -> str:
    """The federation's identity: the sha256 of its round-0 checkpoint (``sha256``, the file's own, at
    round 0; its ``origin_sha256`` after), or "" for a later checkpoint written before that field."""
    if int(checkpoint["round"]) == 0:
        return sha256
    origin = checkpoint.get("origin_sha256", "")
    return origin if isinstance(origin, str) else ""


def lineage(checkpoint: dict[str, Any], sha256: str) -> dict[str, str]:
    """What a checkpoint made from ``checkpoint`` (of sha256 ``sha256``) records of where it comes from:
    its parent and, when known, its federation's round-0 checkpoint."""
    origin = federation_origin(checkpoint, sha256)
    return {"parent_sha256": sha256, **({"origin_sha256": origin} if origin else {})}


GLOBAL_RE = re.compile(r"global-(\d{4,})\.pt$")


def resolve_global(path: Path) -> Path:
    """A checkpoint file, or a folder: its highest-numbered ``global-NNNN.pt``."""
    if path.is_dir():
        found = sorted((int(m.group(1)), p) for p in path.iterdir() if (m := GLOBAL_RE.fullmatch(p.name)))
        if not found:
            raise UsageError(f"{path}: holds no global-NNNN.pt checkpoint")
        return found[-1][1]
    if not path.is_file():
        raise UsageError(f"{path}: no such global checkpoint")
    return path


def load_checkpoint(path: Path) -> dict[str, Any]:
    """Load and validate a global checkpoint; one-line :class:`CheckpointError` otherwise."""
    data = load_format_file(path, FORMAT, "global checkpoint", CheckpointError, REQUIRED, mmap=True)
    problem = _structure_problem(data)
    if problem:
        raise CheckpointError(f"{path}: checkpoint {problem}")
    if "server_state" in data:
        _check_server_state(path, data)
    return data


def _structure_problem(data: dict[str, Any]) -> str | None:
    """What is wrong with a checkpoint's fields before a model is built from them (types, the bank's
    shape, finiteness), or None: a file from another tool or a damaged one never reaches a model."""
    import torch

    from forgevla_cli.torchfiles import first_non_finite

    params, trainable, bank, instructions = data["params"], data["trainable"], data["bank"], data["instructions"]
    if not isinstance(instructions, list) or not instructions or not all(isinstance(t, str) for t in instructions):
        return "instructions must be a non-empty list of strings"
    if not isinstance(params, dict) or not all(isinstance(k, str) and isinstance(v, torch.Tensor)
                                               for k, v in params.items()):  # fmt: skip
        return "params must map names to tensors"
    if not isinstance(trainable, list) or not all(isinstance(n, str) and n in params for n in trainable):
        return "trainable must list names of params"
    if not isinstance(bank, torch.Tensor) or bank.dim() != 2 or bank.shape[0] != len(instructions):
        return f"bank must be a tensor of one row per instruction ({len(instructions)})"
    if not isinstance(data["round"], int) or isinstance(data["round"], bool) or data["round"] < 0:
        return f"round must be a non-negative integer, not {data['round']!r}"
    if not isinstance(data["config"], dict) or not isinstance(data["norm"], dict):
        return "config and norm must be tables"
    origin = data.get("origin_sha256", "")
    if not isinstance(origin, str) or not (origin == "" or re.fullmatch(r"[0-9a-f]{64}", origin)):
        return "origin_sha256 must be a sha256 in hex"
    found = first_non_finite({"params": params, "bank": bank, "norm": data["norm"]})
    return None if found is None else f"holds NaN or infinity (in {found})"


def _check_server_state(path: Path, data: dict[str, Any]) -> None:
    """The server optimiser's moments: a known optimiser, a step count, and for each moment one finite
    tensor per trainable parameter of its shape and dtype."""
    import torch

    from forgevla_cli.federated.options import SERVER_OPTIMIZERS
    from forgevla_cli.federated.server_opt import MOMENTS

    state = data["server_state"]
    bad = f"{path}: checkpoint server_state"
    if not isinstance(state, dict) or state.get("optimizer") not in SERVER_OPTIMIZERS:
        raise CheckpointError(f"{bad} names no known server optimiser")
    step = state.get("step")
    if not isinstance(step, int) or isinstance(step, bool) or step < 1:
        raise CheckpointError(f"{bad} step must be a positive integer")
    expected = set(MOMENTS[state["optimizer"]])
    if set(state) - {"optimizer", "step"} != expected:
        raise CheckpointError(f"{bad} holds {sorted(set(state) - {'optimizer', 'step'})}, not {sorted(expected)}")
    params = data["params"]
    trainable = set(data["trainable"]) if isinstance(data["trainable"], list) else set()
    for key in sorted(expected):
        moments = state[key]
        if not isinstance(moments, dict) or set(moments) != trainable:
            raise CheckpointError(f"{bad} {key} does not cover the trainable parameters")
        for name, t in moments.items():
            ref = params.get(name)
            if not isinstance(t, torch.Tensor) or not isinstance(ref, torch.Tensor):
                raise CheckpointError(f"{bad} {key} {name} is not a tensor")
            if t.shape != ref.shape or t.dtype != ref.dtype:
                raise CheckpointError(
                    f"{bad} {key} {name} has shape {tuple(t.shape)} {t.dtype}, not {tuple(ref.shape)} {ref.dtype}"
                )
            if not bool(torch.isfinite(t).all()):
                raise CheckpointError(f"{bad} {key} {name} holds NaN or Inf")


class _Hashing:
    """A write-only file wrapper that hashes what passes through (torch.save writes into it)."""

    def __init__(self, f: IO[bytes]) -> None:
        self.f = f
        self.digest = hashlib.sha256()

    def write(self, data: bytes) -> int:
        self.digest.update(data)
        return self.f.write(data)

    def flush(self) -> None:
        self.f.flush()


def _sidecar(path: Path) -> Path:
    return path.with_name(path.name + ".sha256")


def _stamp(path: Path) -> dict[str, int]:
    st = os.stat(path)
    return {"size": st.st_size, "mtime_ns": st.st_mtime_ns}


def checkpoint_sha256(path: Path, verify: bool = False) -> str:
    """The file's sha256, from its sidecar when size and mtime still match, else computed (and recorded).

    ``verify`` always hashes the file, and rewrites a sidecar that disagrees: the server verifies, so
    that a stale or edited sidecar cannot make every good update look trained from another checkpoint."""
    side = _sidecar(path)
    cached: Any = None
    with contextlib.suppress(OSError, ValueError, AttributeError):
        record = json.loads(side.read_text(encoding="utf-8"))
        if record.get("stat") == _stamp(path) and isinstance(record.get("sha256"), str):
            cached = str(record["sha256"])
    if cached is not None and not verify:
        return str(cached)
    digest = hash_files([path], with_names=False)
    if digest != cached:
        with contextlib.suppress(OSError):  # a read-only folder: hash again next time
            atomic_write_json(side, {"sha256": digest, "stat": _stamp(path)})
    return digest


def save_checkpoint(path: Path, checkpoint: dict[str, Any]) -> str:
    """Write atomically (temp file beside it, fsync, rename); refuses to overwrite. Returns the sha256."""
    import torch

    if path.exists():
        raise CheckpointError(f"{path}: exists; refusing to overwrite")
    check_finite(checkpoint, path, "checkpoint", CheckpointError)  # never publish a NaN to every site
    with atomic_file(path) as f:
        hashing = _Hashing(f)
        torch.save(checkpoint, hashing)  # type: ignore[arg-type]
    digest = hashing.digest.hexdigest()
    with contextlib.suppress(OSError):  # only a cache: a disk full after the checkpoint leaves it published
        atomic_write_json(_sidecar(path), {"sha256": digest, "stat": _stamp(path)})
    return digest


def publish_checkpoint(target: Path, checkpoint: dict[str, Any], report: dict[str, Any]) -> str:
    """The round's report, then its checkpoint (which marks the round done: a kill in between leaves no
    checkpoint without its report, and a re-run rewrites the report). A checkpoint that is not published
    (refused, disk full, interrupted) takes its report with it. Returns the checkpoint's sha256."""
    target.parent.mkdir(parents=True, exist_ok=True)
    report_path = target.with_suffix(".json")
    if target.exists():  # before the report: an existing round's report stays its own
        raise CheckpointError(f"{target}: exists; refusing to overwrite")
    try:
        atomic_write_json(report_path, report)
        return save_checkpoint(target, checkpoint)
    except BaseException:
        if not target.exists():
            with contextlib.suppress(OSError):
                report_path.unlink(missing_ok=True)
        raise


def fresh_checkpoint(
    instructions: list[str],
    config: dict[str, Any],
    norm: dict[str, Any],
    seed: int = 0,
    bank: Any = None,
    classifier_sha256: str = "",
) -> dict[str, Any]:
    """A round-0 checkpoint with seeded fresh weights (the bank random orthonormal unless given)."""
    import torch

    from forgevla_cli.federated.bank import random_bank
    from forgevla_cli.models.policy import build_policy, stored_params, trainable_names

    torch.manual_seed(seed)
    model = build_policy(config)
    return {
        "format": dict(FORMAT),
        "round": 0,
        "config": config,
        "instructions": list(instructions),
        "params": stored_params(model),
        "trainable": trainable_names(model),
        "bank": random_bank(len(instructions), model.latent_dim, seed) if bank is None else bank,
        "norm": norm,
        "classifier_sha256": classifier_sha256,
        "parent_sha256": "",
    }
