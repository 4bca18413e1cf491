"""Levers against client drift: the learning-rate schedule, a site's optimiser state carried between
rounds (and refused or reset when it does not fit), the round decay, and their checks."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

from forgevla_cli.errors import UsageError
from forgevla_cli.federated.bank import random_bank
from forgevla_cli.federated.checkpoint import fresh_checkpoint
from forgevla_cli.jobs.local_round import load_carried, save_carried
from forgevla_cli.models.policy import policy_config, policy_from_checkpoint
from forgevla_cli.training.options import RoundOptions, for_round, round_options
from forgevla_cli.training.policy import CarriedOptimizer, lr_factor, train_round
from tests.models.test_policy import NORM, SMALL, _two_task_data


def test_lr_factor_closed_forms() -> None:
    assert [lr_factor(s, 100, 4, "constant") for s in range(6)] == [0.25, 0.5, 0.75, 1.0, 1.0, 1.0]
    assert lr_factor(0, 10, 0, "constant") == 1.0
    assert lr_factor(50, 100, 0, "cosine") == pytest.approx(0.5)
    assert lr_factor(0, 100, 0, "cosine") == 1.0
    assert lr_factor(99, 100, 0, "cosine") == pytest.approx(0.5 * (1 + math.cos(math.pi * 0.99)))
    assert lr_factor(1, 100, 4, "cosine") == pytest.approx(0.5 * 0.5 * (1 + math.cos(math.pi / 100)))


def test_cosine_span_closed_forms() -> None:
    """A cooldown over two rounds: the first runs the cosine's first half, the second its end."""
    assert lr_factor(0, 100, 0, "cosine", (0.0, 0.5)) == 1.0
    assert lr_factor(50, 100, 0, "cosine", (0.0, 0.5)) == pytest.approx(0.5 * (1 + math.cos(math.pi / 4)))
    assert lr_factor(0, 100, 0, "cosine", (0.5, 1.0)) == pytest.approx(0.5)
    assert lr_factor(99, 100, 0, "cosine", (0.5, 1.0)) == pytest.approx(0.5 * (1 + math.cos(math.pi * 0.995)))
    assert lr_factor(10, 100, 0, "constant", (0.5, 1.0)) == 1.0  # the span only shapes a cosine


def test_cooldown_rounds_share_one_cosine() -> None:
    from forgevla_cli.experiment.config import ExperimentConfig

    cfg = ExperimentConfig(suite="tabletop-reach", rounds=5, cooldown_rounds=2)
    assert [cfg.round_schedule(r) for r in range(5)] == [
        {"schedule": "constant"},
        {"schedule": "constant"},
        {"schedule": "constant"},
        {"schedule": "cosine", "cosine_start": 0.0, "cosine_end": 0.5},
        {"schedule": "cosine", "cosine_start": 0.5, "cosine_end": 1.0},
    ]
    assert ExperimentConfig(suite="tabletop-reach", lr_schedule="cosine").round_schedule(4) == {"schedule": "cosine"}
    spans = [round_options(cfg.round_schedule(r)) for r in (3, 4)]
    assert [(o.cosine_start, o.cosine_end) for o in spans] == [(0.0, 0.5), (0.5, 1.0)]


def test_round_decay_scales_both_rates() -> None:
    base = RoundOptions(lr_encoder=1e-3, lr_decoder=2e-3, round_decay=0.5)
    third = for_round(base, 3)
    assert third.lr_encoder == pytest.approx(1e-3 / 8) and third.lr_decoder == pytest.approx(2e-3 / 8)
    assert for_round(RoundOptions(), 7) == RoundOptions()


@pytest.mark.parametrize(
    "settings",
    [
        {"schedule": "linear"},
        {"round_decay": 0.0},
        {"round_decay": 1.5},
        {"round_decay": float("nan")},
        {"lr_encoder": float("nan")},
        {"tau": float("inf")},
        {"alpha_cp": float("nan")},
        {"cosine_start": 0.5, "cosine_end": 0.5},
        {"cosine_end": 1.5},
    ],
)
def test_bad_round_options_are_refused(settings: dict[str, object]) -> None:
    with pytest.raises(UsageError):
        round_options(settings)


def _setup() -> tuple[list[str], torch.nn.Module, object]:
    torch.manual_seed(0)
    instructions = ["move left", "move right"]
    ckpt = fresh_checkpoint(instructions, policy_config(SMALL, 4, 3, "cam", chunk=4), NORM)
    return instructions, policy_from_checkpoint(ckpt), ckpt


def test_carried_state_continues_the_optimiser_and_skips_the_warmup(tmp_path: Path) -> None:
    instructions, model, _ = _setup()
    data = _two_task_data(32)
    options = RoundOptions(epochs=1, batch_size=16, lr_encoder=1e-3, lr_decoder=1e-3, warmup_steps=20)
    bank = random_bank(2, 32, 0)
    carried = CarriedOptimizer()
    train_round(model, data, instructions, bank, options, None, carried)
    assert carried.state is not None
    steps = [float(s["step"]) for s in carried.state["state"].values()]
    assert set(steps) == {2.0}
    # through the site's file (weights_only) and a second round: the step counts go on
    path = tmp_path / "site" / "optimizer.pt"
    path.parent.mkdir()
    carried.client = "a"
    save_carried(path, carried, 0)
    again = load_carried(path, 1, "a", "")
    seen: list[float] = []
    train_round(model, data, instructions, bank, options, lambda s, t, loss: seen.append(s), again)
    assert {float(s["step"]) for s in again.state["state"].values()} == {4.0} and not again.reset
    # a fresh round warms up over 20 steps; a carried one starts at the full rate
    fresh, _ = train_round(model, data, instructions, bank, options)
    carried_metrics, _ = train_round(model, data, instructions, bank, options, None, load_carried(path, 1, "a", ""))
    assert fresh["lr_start"] == pytest.approx(1e-3 / 20) and carried_metrics["lr_start"] == pytest.approx(1e-3)
    assert len(seen) == 2


def test_a_damaged_file_is_an_error_and_an_absent_one_starts_afresh(tmp_path: Path) -> None:
    bad = tmp_path / "optimizer.pt"
    bad.write_bytes(b"not a torch file")
    with pytest.raises(UsageError, match=r"optimizer\.pt: not a torch file, not a forgevla site optimiser state"):
        load_carried(bad, 0, "a", "")
    assert load_carried(tmp_path / "absent.pt", 3, "a", "").state is None


def test_a_round_run_again_starts_from_the_same_state(tmp_path: Path) -> None:
    instructions, model, _ = _setup()
    data = _two_task_data(16)
    options = RoundOptions(epochs=1, batch_size=16)
    path = tmp_path / "optimizer.pt"
    first = load_carried(path, 0, "a", "")
    train_round(model, data, instructions, random_bank(2, 32, 0), options, None, first)
    save_carried(path, first, 0)
    again = load_carried(path, 0, "a", "")  # round 0 once more (its update was lost): from the start again
    assert again.state is None and not again.reset
    nxt = load_carried(path, 1, "a", "")
    assert nxt.state is not None and {float(s["step"]) for s in nxt.state["state"].values()} == {1.0}
    stale = load_carried(path, 5, "a", "")
    assert stale.state is None and "round 0, not 4" in stale.reset
