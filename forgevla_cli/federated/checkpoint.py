"""The global checkpoint file ``global-NNNN.pt``: a :class:`GlobalCheckpoint`, validated once on load.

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
from dataclasses import dataclass, field, fields, replace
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


@dataclass(frozen=True)
class GlobalCheckpoint:
    """A global checkpoint, typed: every reader gets its fields checked once, by :meth:`from_dict`.

    :meth:`to_dict` gives what ``torch.save`` writes, its keys in the order every writer has always put
    them (a round's file is the same bytes as before the record existed); keys of another writer that
    this version does not know are kept after them, in their order."""

    round: int
    config: dict[str, Any]
    instructions: tuple[str, ...]
    params: dict[str, Any]
    """Every tensor of the model by name (the trainable ones and the frozen ones)."""
    trainable: tuple[str, ...]
    bank: Any
    """The task bank U: one row per instruction (a float tensor)."""
    norm: dict[str, Any]
    classifier_sha256: str = ""
    parent_sha256: str = ""
    pretrain: dict[str, Any] | None = None
    """Round 0's warm start on the seed set (epochs and losses), when it had one."""
    origin_sha256: str = ""
    """The federation's round-0 checkpoint, from round 1 on ("" at round 0 and in older files)."""
    server_state: dict[str, Any] | None = None
    """The server optimiser's moments (FedAvgM, FedAdam, ...), when it keeps any."""
    extra: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "checkpoint") -> GlobalCheckpoint:
        """The record of a loaded file's dict, or a one-line :class:`CheckpointError` naming ``where``."""
        missing = [k for k in REQUIRED if k not in data]
        if missing:
            raise CheckpointError(f"{where}: global checkpoint lacks {', '.join(missing)}")
        problem = _structure_problem(data)
        if problem:
            raise CheckpointError(f"{where}: checkpoint {problem}")
        if "server_state" in data:
            _check_server_state(where, data)
        known = {f.name for f in fields(cls)} - {"extra"}
        return cls(
            round=data["round"],
            config=data["config"],
            instructions=tuple(data["instructions"]),
            params=data["params"],
            trainable=tuple(data["trainable"]),
            bank=data["bank"],
            norm=data["norm"],
            classifier_sha256=data.get("classifier_sha256", ""),
            parent_sha256=data.get("parent_sha256", ""),
            pretrain=data.get("pretrain"),
            origin_sha256=data.get("origin_sha256", ""),
            server_state=data.get("server_state"),
            extra={k: v for k, v in data.items() if k not in known and k != "format"},
        )

    def to_dict(self) -> dict[str, Any]:
        """What the file holds: the format record, the fields (the optional ones only when set), then
        the keys of other writers."""
        out: dict[str, Any] = {
            "format": dict(FORMAT),
            "round": self.round,
            "config": self.config,
            "instructions": list(self.instructions),
            "params": self.params,
            "trainable": list(self.trainable),
            "bank": self.bank,
            "norm": self.norm,
            "classifier_sha256": self.classifier_sha256,
            "parent_sha256": self.parent_sha256,
        }
        if self.pretrain is not None:
            out["pretrain"] = self.pretrain
        if self.origin_sha256:
            out["origin_sha256"] = self.origin_sha256
        if self.server_state is not None:
            out["server_state"] = self.server_state
        return {**out, **self.extra}

    def federation_origin(self, sha256: str) -> str:
        """The federation's identity: the sha256 of its round-0 checkpoint (``sha256``, the file's own,
        at round 0; its ``origin_sha256`` after), or "" for a later checkpoint written before that field."""
        return sha256 if self.round == 0 else self.origin_sha256

    def next_round(self, sha256: str, **changes: Any) -> GlobalCheckpoint:
        """The checkpoint made from this one (of sha256 ``sha256``) for the next round: its parent and,
        when known, its federation's round-0 checkpoint recorded, ``changes`` applied."""
        lineage = {"parent_sha256": sha256, "origin_sha256": self.federation_origin(sha256)}
        return replace(self, **{"round": self.round + 1, **lineage, **changes})

    def trainable_params(self) -> dict[str, Any]:
        """The trainable tensors by name, in the trainable list's order."""
        return {n: self.params[n] for n in self.trainable}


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


def load_checkpoint(path: Path) -> GlobalCheckpoint:
    """Load and validate a global checkpoint; one-line :class:`CheckpointError` otherwise."""
    data = load_format_file(path, FORMAT, "global checkpoint", CheckpointError, REQUIRED, mmap=True)
    return GlobalCheckpoint.from_dict(data, str(path))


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
    for key in ("origin_sha256", "parent_sha256", "classifier_sha256"):
        value = data.get(key, "")
        if not isinstance(value, str) or not (value == "" or re.fullmatch(r"[0-9a-f]{64}", value)):
            return f"{key} must be a sha256 in hex"
    if not isinstance(data.get("pretrain", {}), dict):
        return "pretrain must be a table"
    found = first_non_finite({"params": params, "bank": bank, "norm": data["norm"]})
    return None if found is None else f"holds NaN or infinity (in {found})"


def _check_server_state(path: str, data: dict[str, Any]) -> None:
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


def save_checkpoint(path: Path, checkpoint: GlobalCheckpoint) -> str:
    """Write atomically (temp file beside it, fsync, rename); refuses to overwrite. Returns the sha256."""
    import torch

    if path.exists():
        raise CheckpointError(f"{path}: exists; refusing to overwrite")
    data = checkpoint.to_dict()
    check_finite(data, path, "checkpoint", CheckpointError)  # never publish a NaN to every site
    with atomic_file(path) as f:
        hashing = _Hashing(f)
        torch.save(data, hashing)  # type: ignore[arg-type]
    digest = hashing.digest.hexdigest()
    with contextlib.suppress(OSError):  # only a cache: a disk full after the checkpoint leaves it published
        atomic_write_json(_sidecar(path), {"sha256": digest, "stat": _stamp(path)})
    return digest


def publish_checkpoint(target: Path, checkpoint: GlobalCheckpoint, report: dict[str, Any]) -> str:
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
) -> GlobalCheckpoint:
    """A round-0 checkpoint with seeded fresh weights (the bank random orthonormal unless given)."""
    import torch

    from forgevla_cli.federated.bank import random_bank
    from forgevla_cli.models.policy import build_policy, stored_params, trainable_names

    torch.manual_seed(seed)
    model = build_policy(config)
    return GlobalCheckpoint(
        round=0,
        config=config,
        instructions=tuple(instructions),
        params=stored_params(model),
        trainable=tuple(trainable_names(model)),
        bank=random_bank(len(instructions), model.latent_dim, seed) if bank is None else bank,
        norm=norm,
        classifier_sha256=classifier_sha256,
    )
