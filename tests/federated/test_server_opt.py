"""Server optimisers: the same rounds as Flower's own FedAvgM / FedAdam / FedYogi, resumed from the
checkpoint file each round, and their state validated like the rest of a checkpoint."""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from forgevla_cli.errors import UsageError
from forgevla_cli.federated.aggregate import aggregate
from forgevla_cli.federated.checkpoint import (
    CheckpointError,
    GlobalCheckpoint,
    checkpoint_sha256,
    load_checkpoint,
    save_checkpoint,
)
from forgevla_cli.federated.options import aggregate_options
from forgevla_cli.federated.update import FORMAT as UPDATE_FORMAT
from forgevla_cli.federated.update import gather, save_update

os.environ.setdefault("FLWR_TELEMETRY_ENABLED", "0")
os.environ.setdefault("FLWR_DISABLE_UPDATE_CHECK", "1")

SHAPES = {"enc.weight": (4, 3), "dec.bias": (5,)}
FORMAT = {"name": "forgevla-global", "version": 1}


def _checkpoint() -> GlobalCheckpoint:
    g = torch.Generator().manual_seed(0)
    params = {k: torch.randn(*s, generator=g) for k, s in SHAPES.items()}
    bank = torch.nn.functional.normalize(torch.randn(2, 3, generator=g), dim=1)
    return GlobalCheckpoint(round=0, config={}, instructions=("a", "b"), params=params,
                            trainable=tuple(sorted(SHAPES)), bank=bank, norm={})  # fmt: skip


def _round_updates(folder: Path, ckpt: GlobalCheckpoint, sha: str, r: int) -> tuple[list[Path], list[Any]]:
    """Two clients' update files for round r, and the same as (deltas, samples) for Flower."""
    g = torch.Generator().manual_seed(100 + r)
    paths, plain = [], []
    for i, n in enumerate((30, 10)):
        delta = {k: torch.randn(*s, generator=g) * 0.1 * (i + 1) for k, s in SHAPES.items()}
        update = {"format": dict(UPDATE_FORMAT), "round": r, "base_sha256": sha, "client": f"c{i}",
                  "num_samples": n, "delta": delta, "prototypes": torch.zeros(2, 3),
                  "prototype_counts": torch.zeros(2, dtype=torch.int64), "metrics": {}, "config": {}}  # fmt: skip
        paths.append(folder / f"r{r}-c{i}.pt")
        save_update(paths[-1], update)
        plain.append((delta, n))
    return paths, plain


def _flower(kind: str) -> Any:
    from flwr.serverapp.strategy import FedAdam, FedAvgM, FedYogi

    if kind == "fedavgm":
        return FedAvgM(server_learning_rate=0.7, server_momentum=0.8)
    if kind == "fedadam":
        return FedAdam(eta=0.05, beta_1=0.8, beta_2=0.95, tau=1e-2)
    return FedYogi(eta=0.05, beta_1=0.8, beta_2=0.95, tau=1e-2)


def _flower_round(strategy: Any, kind: str, current: dict[str, np.ndarray], plain: list[Any], r: int) -> Any:
    from flwr.app import Array, ArrayRecord, Message, MessageType, MetricRecord, RecordDict
    from flwr.supercore.task_identity import TaskIdentity

    TaskIdentity.run_id, TaskIdentity.node_id, TaskIdentity.task_id = 1, 0, 1
    if kind == "fedavgm":
        if strategy.current_arrays is None:
            strategy.current_arrays = ArrayRecord({k: Array(v) for k, v in current.items()})
    else:
        strategy.current_arrays = {k: v.copy() for k, v in current.items()}  # what configure_train sets
    replies = [
        Message(
            content=RecordDict(
                {
                    "arrays": ArrayRecord({k: Array((current[k] + d[k].numpy()).astype(np.float32)) for k in d}),
                    "metrics": MetricRecord({"num-examples": n}),
                }
            ),
            dst_node_id=1,
            message_type=MessageType.TRAIN,
        )
        for d, n in plain
    ]
    arrays, _ = strategy.aggregate_train(r + 1, replies)
    return {k: np.asarray(v.numpy(), dtype=np.float64) for k, v in arrays.items()}


@pytest.mark.parametrize("kind", ["fedavgm", "fedadam", "fedyogi"])
def test_rounds_equal_flowers_strategies_and_resume_from_the_file(tmp_path: Path, kind: str) -> None:
    pytest.importorskip("flwr")
    settings = {"strategy": "fedavg", "server_opt": kind}
    if kind == "fedavgm":
        settings.update(server_lr=0.7, server_momentum=0.8)
    else:
        settings.update(server_lr=0.05, server_beta1=0.8, server_beta2=0.95, server_tau=1e-2)
    options = aggregate_options(settings)
    path = tmp_path / "global-0000.pt"
    save_checkpoint(path, _checkpoint())
    strategy = _flower(kind)
    theirs = {k: v.numpy().astype(np.float64) for k, v in _checkpoint().params.items()}
    for r in range(3):
        ckpt, sha = load_checkpoint(path), checkpoint_sha256(path)  # a fresh server process each round
        files, plain = _round_updates(tmp_path, ckpt, sha, r)
        gathered = gather(files, ckpt, sha)
        result, report, rejected = aggregate(ckpt, sha, gathered.valid, options)
        assert not rejected and report["server_opt"] == kind and report["server_step"] == r + 1
        theirs = _flower_round(strategy, kind, {k: v.astype(np.float32) for k, v in theirs.items()}, plain, r)
        for k in SHAPES:
            assert np.allclose(result.params[k].double().numpy(), theirs[k], rtol=1e-5, atol=1e-6), (kind, r, k)
        path = tmp_path / f"global-{r + 1:04d}.pt"
        save_checkpoint(path, result)
    state = load_checkpoint(path).server_state
    assert state["optimizer"] == kind and state["step"] == 3


def test_sgd_server_lr_scales_the_step_and_keeps_no_state(tmp_path: Path) -> None:
    path = tmp_path / "global-0000.pt"
    save_checkpoint(path, _checkpoint())
    ckpt, sha = load_checkpoint(path), checkpoint_sha256(path)
    files, plain = _round_updates(tmp_path, ckpt, sha, 0)
    ups = gather(files, ckpt, sha).valid
    one, rep1, _ = aggregate(ckpt, sha, ups, aggregate_options({"strategy": "fedavg"}))
    two, rep2, _ = aggregate(ckpt, sha, ups, aggregate_options({"strategy": "fedavg", "server_lr": 2.0}))
    mean = {k: (30 * plain[0][0][k] + 10 * plain[1][0][k]) / 40 for k in SHAPES}
    for k in SHAPES:
        assert torch.allclose(one.params[k], ckpt.params[k] + mean[k], atol=1e-6)
        assert torch.allclose(two.params[k], ckpt.params[k] + 2 * mean[k], atol=1e-6)
    assert one.server_state is None and np.isclose(rep2["server_step_norm"], 2 * rep1["server_step_norm"])
    # switching optimiser starts its moments afresh, and says so
    state = {"optimizer": "fedadam", "step": 4, "m": {k: torch.ones(s) for k, s in SHAPES.items()},
             "v": {k: torch.ones(s) for k, s in SHAPES.items()}}  # fmt: skip
    _, rep, _ = aggregate(replace(ckpt, server_state=state), sha, ups, aggregate_options({"server_opt": "fedyogi"}))
    assert rep["server_state_reset"] and rep["server_step"] == 1


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda s: s.update(optimizer="lamb"), "no known server optimiser"),
        (lambda s: s.update(step=0), "step must be a positive integer"),
        (lambda s: s.pop("v"), "holds ['m'], not ['m', 'v']"),
        (lambda s: s["m"].pop("dec.bias"), "m does not cover the trainable parameters"),
        (lambda s: s["m"].update({"dec.bias": torch.zeros(3)}), "m dec.bias has shape (3,)"),
        (lambda s: s["v"].update({"dec.bias": torch.full((5,), float("nan"))}), "v dec.bias holds NaN or Inf"),
    ],
)
def test_a_damaged_server_state_is_one_clear_error(tmp_path: Path, change: Any, message: str) -> None:
    state = {"optimizer": "fedadam", "step": 2, "m": {k: torch.zeros(s) for k, s in SHAPES.items()},
             "v": {k: torch.zeros(s) for k, s in SHAPES.items()}}  # fmt: skip
    change(state)
    path = tmp_path / "global-0001.pt"
    torch.save({**_checkpoint().to_dict(), "round": 1, "server_state": state}, path)  # as another tool might: unchecked
    with pytest.raises(CheckpointError, match="server_state") as err:
        load_checkpoint(path)
    assert message in str(err.value) and str(path) in str(err.value)


@pytest.mark.parametrize(
    "settings",
    [
        {"server_opt": "adagrad"},
        {"server_lr": float("nan")},
        {"server_lr": float("inf")},
        {"server_lr": -1.0},
        {"server_momentum": 1.0},
        {"server_beta2": float("nan")},
        {"server_tau": 0.0},
    ],
)
def test_bad_server_options_are_refused(settings: dict[str, Any]) -> None:
    with pytest.raises(UsageError):
        aggregate_options(settings)


@pytest.mark.parametrize(
    ("kind", "highest"), [("sgd", 10.0), ("fedavgm", 10.0), ("fedadam", 1.0), ("fedyogi", 1.0)]
)  # fmt: skip
def test_server_learning_rates_are_bounded_per_optimiser(kind: str, highest: float) -> None:
    """Up to ``highest`` is accepted; beyond it (``fedadam --server-lr 1e30`` moved every weight by 1e30)
    is one line naming the flag and the optimiser."""
    assert aggregate_options({"server_opt": kind, "server_lr": highest}).server_lr == highest
    for lr in (highest * 1.01, 1e30):
        with pytest.raises(UsageError, match=rf"--server-lr of {kind} must be a finite number in \(0, {highest:g}\]"):
            aggregate_options({"server_opt": kind, "server_lr": lr})


def test_a_first_fedadam_step_moves_each_weight_by_about_the_learning_rate(tmp_path: Path) -> None:
    """Why FedAdam's bound is 1: its first step moves every coordinate by a good part of lr (0.74 lr at
    the defaults' bias correction, less where an update is near tau), whatever the updates' scale."""
    ckpt = _checkpoint()
    path = tmp_path / "global-0000.pt"
    sha = save_checkpoint(path, ckpt)
    files, _ = _round_updates(tmp_path, ckpt, sha, 0)
    ups = gather(files, ckpt, sha).valid
    lr = 0.5
    result, _, _ = aggregate(ckpt, sha, ups, aggregate_options({"server_opt": "fedadam", "server_lr": lr}))
    for name in SHAPES:
        step = (result.params[name].double() - ckpt.params[name].double()).abs()
        assert bool((step > 0.4 * lr).all()) and bool((step <= lr).all()), step


def test_fedavgm_momentum_cannot_multiply_the_step_past_100() -> None:
    """FedAvgM's steady step is lr / (1 - momentum) aggregates: lr 1 at momentum 0.99 (100) is accepted,
    at 0.999 (1000) refused, as lr 10 at 0.95 (200) is."""
    assert aggregate_options({"server_opt": "fedavgm", "server_momentum": 0.99}).server_momentum == 0.99
    for settings in ({"server_momentum": 0.999}, {"server_lr": 10.0, "server_momentum": 0.95}):
        with pytest.raises(UsageError, match=r"--server-lr / \(1 - --server-momentum\) of fedavgm, its steady step"):
            aggregate_options({"server_opt": "fedavgm", **settings})
