"""The streaming aggregator equals the in-memory closed form, block size and strategy aside."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from forgevla_cli.federated import aggregate as agg
from forgevla_cli.federated import algebra as fm
from forgevla_cli.federated.memory import release_pages
from forgevla_cli.federated.update import FORMAT, gather, save_update
from forgevla_cli.fsutil import file_sha256

SHAPES = {"a.weight": (5, 3), "a.bias": (5,), "b": (7,)}


def _checkpoint() -> dict[str, Any]:
    g = torch.Generator().manual_seed(0)
    params = {k: torch.randn(*s, generator=g) for k, s in SHAPES.items()}
    bank = torch.nn.functional.normalize(torch.randn(3, 4, generator=g), dim=1)
    return {"round": 2, "params": params, "trainable": sorted(SHAPES), "bank": bank}


def _updates(tmp_path: Path, ckpt: dict[str, Any], n: int, seed: int = 1) -> list[agg.ValidUpdate]:
    g = torch.Generator().manual_seed(seed)
    paths = []
    for i in range(n):
        delta = {k: torch.randn(*s, generator=g) * (i + 1) for k, s in SHAPES.items()}
        if i == 1:  # nearly anti-parallel to client 0
            delta = {k: -v * 0.5 + 1e-3 for k, v in torch.load(paths[0], weights_only=True)["delta"].items()}
        counts = torch.tensor([i + 1, 0, 2], dtype=torch.int64)
        protos = torch.randn(3, 4, generator=g)
        update = {"format": dict(FORMAT), "round": 2, "base_sha256": "x" * 64, "client": f"c{i}",
                  "num_samples": 10 * (i + 1), "delta": delta, "prototypes": protos, "prototype_counts": counts,
                  "metrics": {}, "config": {}}  # fmt: skip
        paths.append(tmp_path / f"u{i}.pt")
        save_update(paths[-1], update)
    found = gather(paths, ckpt, "x" * 64)
    assert not found.rejected
    return found.valid


def _flat(delta: dict[str, torch.Tensor]) -> np.ndarray:
    return np.concatenate([delta[k].double().reshape(-1).numpy() for k in sorted(SHAPES)])


@pytest.mark.parametrize("block", [1, 4, 7, 1 << 22])
@pytest.mark.parametrize("strategy", ["forgevla", "fedavg"])
def test_streaming_equals_in_memory(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, block: int, strategy: str) -> None:
    monkeypatch.setattr(agg, "BLOCK_ELEMENTS", block)
    ckpt = _checkpoint()
    ups = _updates(tmp_path, ckpt, 4)
    result, report, rejected = agg.aggregate(ckpt, "x" * 64, ups, agg.AggregateOptions(strategy=strategy))
    assert not rejected
    g = np.stack([_flat(torch.load(u.path, weights_only=True)["delta"]) for u in ups])
    w = fm.sample_weights([u.num_samples for u in ups])
    eps = fm.scaled_eps(g @ g.T, 1e-8)
    x = fm.direct_solution(g, w, 0.1, eps) if strategy == "forgevla" else w @ g
    got = _flat(result["params"]) - _flat(ckpt["params"])
    assert np.allclose(got, x, rtol=1e-5, atol=1e-6)
    assert np.allclose([c["beta"] for c in report["clients"]] @ g, x, atol=1e-8)
    assert result["round"] == 3 and report["bank_refreshed"] == [0, 2]
    assert torch.equal(result["bank"][1], ckpt["bank"][1])


def test_clipping_scales_the_updates(tmp_path: Path) -> None:
    ckpt = _checkpoint()
    ups = _updates(tmp_path, ckpt, 3)
    g = np.stack([_flat(torch.load(u.path, weights_only=True)["delta"]) for u in ups])
    clip = float(np.linalg.norm(g, axis=1).min())
    result, _, _ = agg.aggregate(ckpt, "x" * 64, ups, agg.AggregateOptions("fedavg", clip_update_norm=clip))
    scaled = g * np.minimum(1.0, clip / np.linalg.norm(g, axis=1))[:, None]
    w = fm.sample_weights([u.num_samples for u in ups])
    assert np.allclose(_flat(result["params"]) - _flat(ckpt["params"]), w @ scaled, atol=1e-6)


def test_released_pages_read_back_the_same(tmp_path: Path) -> None:
    t = torch.arange(1 << 16, dtype=torch.float32)
    torch.save({"t": t}, tmp_path / "t.pt")
    mapped = torch.load(tmp_path / "t.pt", weights_only=True, mmap=True)["t"]
    assert float(mapped.sum()) == float(t.sum())
    release_pages(mapped)
    assert torch.equal(mapped, t)


def test_checkpoint_hash_is_kept_beside_it_and_redone_when_the_file_changes(tmp_path: Path) -> None:
    import os

    from forgevla_cli.federated.checkpoint import checkpoint_sha256, save_checkpoint

    path = tmp_path / "global-0000.pt"
    digest = save_checkpoint(path, {"x": torch.arange(5)})
    assert digest == file_sha256(path) == checkpoint_sha256(path)
    assert (tmp_path / "global-0000.pt.sha256").is_file()
    torch.save({"x": torch.arange(6)}, path)  # replaced behind our back: other size and mtime
    os.utime(path, ns=(1, 1))
    assert checkpoint_sha256(path) == file_sha256(path) != digest
