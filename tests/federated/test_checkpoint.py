"""The global checkpoint as a typed record: one ``from_dict`` that checks, one ``to_dict`` that gives the
file's dict back key for key (the bytes every writer wrote before the record existed)."""

from __future__ import annotations

import io
from dataclasses import FrozenInstanceError
from pathlib import Path

import pytest
import torch

from forgevla_cli.federated.checkpoint import (
    CheckpointError,
    GlobalCheckpoint,
    checkpoint_sha256,
    load_checkpoint,
    save_checkpoint,
)


def _record() -> GlobalCheckpoint:
    g = torch.Generator().manual_seed(0)
    params = {"enc.w": torch.randn(3, 2, generator=g), "dec.b": torch.randn(4, generator=g)}
    bank = torch.nn.functional.normalize(torch.randn(2, 3, generator=g), dim=1)
    norm = {"state_mean": [0.0], "state_std": [1.0]}
    return GlobalCheckpoint(0, {"chunk": 4}, ("go left", "go right"), params, ("enc.w", "dec.b"), bank, norm)


def _bytes(data: dict[str, object]) -> bytes:
    buf = io.BytesIO()
    torch.save(data, buf)
    return buf.getvalue()


def test_the_file_is_the_dict_every_writer_wrote(tmp_path: Path) -> None:
    """Round 0 as ``init`` wrote it (with its warm start), then round 1 as ``aggregate`` did: the same
    keys in the same order, so the same bytes."""
    r0 = _record()
    pretrain = {"epochs": 2, "task_loss": 0.5}
    warm = GlobalCheckpoint(**{**r0.__dict__, "pretrain": pretrain})
    by_hand = {"format": {"name": "forgevla-global", "version": 1}, "round": 0, "config": {"chunk": 4},
               "instructions": ["go left", "go right"], "params": r0.params, "trainable": ["enc.w", "dec.b"],
               "bank": r0.bank, "norm": r0.norm, "classifier_sha256": "", "parent_sha256": "",
               "pretrain": pretrain}  # fmt: skip
    assert list(warm.to_dict()) == list(by_hand) and _bytes(warm.to_dict()) == _bytes(by_hand)
    sha = save_checkpoint(tmp_path / "global-0000.pt", warm)
    moments = {n: torch.zeros_like(warm.params[n]) for n in warm.trainable}
    state = {"optimizer": "fedavgm", "step": 1, "m": moments}
    nxt = warm.next_round(sha, server_state=state)
    legacy = {**by_hand, "round": 1, "parent_sha256": sha, "origin_sha256": sha, "server_state": state}
    assert list(nxt.to_dict()) == list(legacy) and _bytes(nxt.to_dict()) == _bytes(legacy)
    # a file read back gives its own bytes again
    save_checkpoint(tmp_path / "global-0001.pt", nxt)
    again = tmp_path / "again.pt"
    save_checkpoint(again, load_checkpoint(tmp_path / "global-0001.pt"))
    assert checkpoint_sha256(again) == checkpoint_sha256(tmp_path / "global-0001.pt")


def test_keys_of_another_writer_are_kept_and_the_record_is_frozen(tmp_path: Path) -> None:
    data = {**_record().to_dict(), "their_note": "kept"}
    torch.save(data, tmp_path / "g.pt")
    ckpt = load_checkpoint(tmp_path / "g.pt")
    assert ckpt.extra == {"their_note": "kept"} and ckpt.to_dict()["their_note"] == "kept"
    assert ckpt.next_round("ab" * 32).extra == {"their_note": "kept"}
    with pytest.raises(FrozenInstanceError):
        ckpt.round = 5  # type: ignore[misc]


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"parent_sha256": "../etc"}, "parent_sha256 must be a sha256 in hex"),
        ({"classifier_sha256": 7}, "classifier_sha256 must be a sha256 in hex"),
        ({"origin_sha256": "A" * 64}, "origin_sha256 must be a sha256 in hex"),
        ({"pretrain": [1, 2]}, "pretrain must be a table"),
        ({"round": True}, "round must be a non-negative integer"),
    ],
)
def test_from_dict_checks_each_field_in_one_line(change: dict[str, object], message: str) -> None:
    with pytest.raises(CheckpointError, match=message) as err:
        GlobalCheckpoint.from_dict({**_record().to_dict(), **change}, "their.pt")
    assert str(err.value).startswith("their.pt: ") and "\n" not in str(err.value)


def test_a_missing_field_is_named() -> None:
    data = _record().to_dict()
    del data["bank"]
    with pytest.raises(CheckpointError, match=r"their\.pt: global checkpoint lacks bank"):
        GlobalCheckpoint.from_dict(data, "their.pt")
