"""The streaming aggregator equals the in-memory closed form, block size and strategy aside."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from forgevla_cli.federated import aggregate as agg
from forgevla_cli.federated import algebra as fm
from forgevla_cli.federated.checkpoint import GlobalCheckpoint
from forgevla_cli.federated.memory import release_pages
from forgevla_cli.federated.update import FORMAT, gather, save_update
from forgevla_cli.fsutil import file_sha256

SHAPES = {"a.weight": (5, 3), "a.bias": (5,), "b": (7,)}


def _checkpoint() -> GlobalCheckpoint:
    g = torch.Generator().manual_seed(0)
    params = {k: torch.randn(*s, generator=g) for k, s in SHAPES.items()}
    bank = torch.nn.functional.normalize(torch.randn(3, 4, generator=g), dim=1)
    return GlobalCheckpoint(2, {}, ("a", "b", "c"), params, tuple(sorted(SHAPES)), bank, {})


def _updates(tmp_path: Path, ckpt: GlobalCheckpoint, n: int, seed: int = 1) -> list[agg.ValidUpdate]:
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
    got = _flat(result.params) - _flat(ckpt.params)
    assert np.allclose(got, x, rtol=1e-5, atol=1e-6)
    assert np.allclose([c["beta"] for c in report["clients"]] @ g, x, atol=1e-8)
    assert result.round == 3 and report["bank_refreshed"] == [0, 2]
    assert torch.equal(result.bank[1], ckpt.bank[1])


def test_clipping_scales_the_updates(tmp_path: Path) -> None:
    ckpt = _checkpoint()
    ups = _updates(tmp_path, ckpt, 3)
    g = np.stack([_flat(torch.load(u.path, weights_only=True)["delta"]) for u in ups])
    clip = float(np.linalg.norm(g, axis=1).min())
    result, _, _ = agg.aggregate(ckpt, "x" * 64, ups, agg.AggregateOptions("fedavg", clip_update_norm=clip))
    scaled = g * np.minimum(1.0, clip / np.linalg.norm(g, axis=1))[:, None]
    w = fm.sample_weights([u.num_samples for u in ups])
    assert np.allclose(_flat(result.params) - _flat(ckpt.params), w @ scaled, atol=1e-6)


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
    digest = save_checkpoint(path, _checkpoint())
    assert digest == file_sha256(path) == checkpoint_sha256(path)
    assert (tmp_path / "global-0000.pt.sha256").is_file()
    torch.save({"x": torch.arange(6)}, path)  # replaced behind our back: other size and mtime
    os.utime(path, ns=(1, 1))
    assert checkpoint_sha256(path) == file_sha256(path) != digest


# -- publishing the round: a write that cannot finish leaves nothing a later run trusts ---------------


def _server_copy(fed: Path, tmp_path: Path) -> Path:
    import shutil

    glob = tmp_path / "global"
    shutil.copytree(fed / "global", glob)
    return glob


def _aggregate(fed: Path, glob: Path, *extra: str, fsize: int | None = None) -> Any:
    """``forgevla aggregate`` in a real process, its files limited to ``fsize`` bytes (RLIMIT_FSIZE: a
    write past it fails with EFBIG, as a full disk fails one with ENOSPC)."""
    import os
    import resource
    import subprocess
    import sys

    def limit() -> None:
        if fsize is not None:
            resource.setrlimit(resource.RLIMIT_FSIZE, (fsize, fsize))

    cmd = [sys.executable, "-m", "forgevla_cli", "aggregate", str(fed / "updates" / "a.pt"),
           str(fed / "updates" / "b.pt"), "--global", str(glob), *extra]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": "1", "FORGEVLA_TORCH_THREADS": "1"}
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300, preexec_fn=limit)


def test_a_full_disk_while_publishing_is_one_line_and_leaves_no_report(fed: Path, tmp_path: Path) -> None:
    """The checkpoint cannot be written (its size past the file-size limit): one line naming it, neither
    the checkpoint nor its report nor a temp file stays, and the same command without the limit then
    publishes both."""
    glob = _server_copy(fed, tmp_path)
    size = (glob / "global-0000.pt").stat().st_size
    assert size > 256 * 1024  # the report (a few kB) fits under half of it; the checkpoint does not
    before = sorted(p.name for p in glob.iterdir())
    done = _aggregate(fed, glob, fsize=size // 2)
    assert done.returncode == 1, done.stderr
    target = glob / "global-0001.pt"
    assert done.stderr.strip() == f"ERROR: {target}: cannot write (File too large); nothing written"
    assert sorted(p.name for p in glob.iterdir()) == before
    again = _aggregate(fed, glob)
    assert again.returncode == 0, again.stderr
    assert target.is_file() and target.with_suffix(".json").is_file()


def test_a_killed_step_is_repaired_by_a_rerun(fed: Path, tmp_path: Path) -> None:
    """A kill between the report and the checkpoint leaves the report alone (and a kill during the
    checkpoint its temp file): the re-run removes the temp file, rewrites the report and publishes."""
    import json

    glob = _server_copy(fed, tmp_path)
    (glob / "global-0001.json").write_text('{"round": 1, "stale": true}\n')
    (glob / ".global-0001.pt.k1ll3d00.tmp").write_bytes(b"PK\x03\x04 half a checkpoint")
    done = _aggregate(fed, glob, "--json")
    assert done.returncode == 0, done.stderr
    report = json.loads((glob / "global-0001.json").read_text())
    assert "stale" not in report and report["round"] == 1 and report["out"] == str(glob / "global-0001.pt")
    assert sorted(p.name for p in glob.iterdir()) == [
        "global-0000.pt", "global-0000.pt.sha256", "global-0001.json", "global-0001.pt", "global-0001.pt.sha256"
    ]  # fmt: skip


def test_a_refused_result_leaves_neither_report_nor_checkpoint(fed: Path, tmp_path: Path) -> None:
    """A server step whose result holds a NaN (here its seed-set training diverged) is refused: the
    report written before the checkpoint goes with it, a stale report of a killed run too."""
    from forgevla_cli.federated.checkpoint import CheckpointError, checkpoint_sha256, load_checkpoint
    from forgevla_cli.federated.options import aggregate_options
    from forgevla_cli.jobs.aggregate import server_step

    glob = _server_copy(fed, tmp_path)
    path = glob / "global-0000.pt"
    (glob / "global-0001.json").write_text("{}\n")

    def diverged(result: GlobalCheckpoint, report: dict[str, Any]) -> GlobalCheckpoint:
        name = result.trainable[0]
        return replace(result, params={**result.params, name: torch.full_like(result.params[name], float("nan"))})

    updates = [fed / "updates" / "a.pt", fed / "updates" / "b.pt"]
    with pytest.raises(CheckpointError, match="holds NaN or infinity"):
        server_step(path, load_checkpoint(path), checkpoint_sha256(path), updates, aggregate_options({}),
                    refine=diverged)  # fmt: skip
    assert sorted(p.name for p in glob.iterdir()) == ["global-0000.pt", "global-0000.pt.sha256"]


def test_out_must_name_the_next_round(fed: Path, tmp_path: Path) -> None:
    """``--out global-0005.pt`` after round 0 would hold round 1 under the number 5 (the next plain step
    would then write global-0005's successor as 0002 and stall): refused; the right name and any other
    name are accepted."""
    glob = _server_copy(fed, tmp_path)
    done = _aggregate(fed, glob, "--out", str(glob / "global-0005.pt"))
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip() == (
        f"ERROR: {glob / 'global-0005.pt'}: this step writes round 1, so a global-NNNN.pt name must be "
        "global-0001.pt (sites and the next step read the round from the name)"
    )
    assert sorted(p.name for p in glob.iterdir()) == ["global-0000.pt", "global-0000.pt.sha256"]
    assert _aggregate(fed, glob, "--out", str(tmp_path / "trial.pt")).returncode == 0
    assert _aggregate(fed, glob, "--out", str(glob / "global-0001.pt")).returncode == 0


def test_a_sidecar_that_cannot_be_written_leaves_the_round_published(fed: Path, tmp_path: Path) -> None:
    """The sha256 sidecar is a cache written after the checkpoint: when it cannot be written (here a
    folder holds its name) the round stays published, report and all, and the hash is computed on use."""
    from forgevla_cli.federated.checkpoint import checkpoint_sha256

    glob = _server_copy(fed, tmp_path)
    (glob / "global-0001.pt.sha256").mkdir()
    done = _aggregate(fed, glob)
    assert done.returncode == 0, done.stderr
    target = glob / "global-0001.pt"
    assert target.with_suffix(".json").is_file()
    assert checkpoint_sha256(target) == file_sha256(target)
