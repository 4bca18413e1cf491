"""A carried optimiser state: training never changes the state it started from, only its moments and
step counts are used (the round's options set every hyper-parameter), a malformed one is one error
naming its file, and its file says whose state it is."""

from __future__ import annotations

import copy
import hashlib
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import torch

from forgevla_cli.errors import UsageError
from forgevla_cli.federated.bank import random_bank
from forgevla_cli.federated.checkpoint import GlobalCheckpoint
from forgevla_cli.jobs.local_round import SITE_OPTIMIZER, load_carried, save_carried
from forgevla_cli.models.policy import policy_from_checkpoint
from forgevla_cli.training.options import RoundOptions
from forgevla_cli.training.policy import CarriedOptimizer, optimizer_state_problem, train_round
from tests.models.test_policy import _two_task_data
from tests.training.test_levers import _setup

ORIGIN = "ab" * 32
OPTIONS = RoundOptions(epochs=1, batch_size=8)


def _params_sha(model: torch.nn.Module) -> str:
    return hashlib.sha256(b"".join(p.detach().numpy().tobytes() for p in model.parameters())).hexdigest()


def _round(ckpt: Any, carried: CarriedOptimizer | None) -> str:
    """One short round from the checkpoint's weights; the sha256 of the trained weights."""
    instructions = list(ckpt.instructions)
    model = policy_from_checkpoint(ckpt)
    train_round(model, _two_task_data(16), instructions, random_bank(2, 32, 0), OPTIONS, None, carried)
    return _params_sha(model)


@pytest.fixture
def round0(tmp_path: Path) -> tuple[dict[str, Any], Path]:
    """A checkpoint and the state file of its round 0 (client ``a``)."""
    _, _, ckpt = _setup()
    path = tmp_path / "optimizer.pt"
    carried = load_carried(path, 0, "a", ORIGIN)
    _round(ckpt, carried)  # type: ignore[arg-type]
    save_carried(path, carried, 0)
    return ckpt, path  # type: ignore[return-value]


def _tampered(path: Path, change: Callable[[dict[str, Any]], None]) -> Path:
    data = torch.load(path, weights_only=True)
    change(data)
    out = path.with_name("tampered.pt")
    torch.save(data, out)
    return out


def test_a_round_run_again_from_its_file_trains_the_same_weights(round0: tuple[dict[str, Any], Path]) -> None:
    ckpt, path = round0
    after0 = copy.deepcopy(torch.load(path, weights_only=True)["after"])
    runs = []
    for _ in range(2):  # round 1, then round 1 again (its update was lost)
        carried = load_carried(path, 1, "a", ORIGIN)
        runs.append(_round(ckpt, carried))
        save_carried(path, carried, 1)
    assert runs[0] == runs[1]
    saved = torch.load(path, weights_only=True)
    assert saved["client"] == "a" and saved["origin_sha256"] == ORIGIN and saved["round"] == 1
    # `before` is the true state before: round 0's `after`, untouched by the training
    moved = 0
    for index, entry in after0["state"].items():
        assert all(torch.equal(entry[k], saved["before"]["state"][index][k]) for k in entry)
        assert float(saved["after"]["state"][index]["step"]) == float(entry["step"]) + 2
        moved += not torch.equal(entry["exp_avg"], saved["after"]["state"][index]["exp_avg"])
    assert moved > len(after0["state"]) // 2  # and `after` is where the round took it


def test_training_leaves_the_carried_state_as_it_was(round0: tuple[dict[str, Any], Path]) -> None:
    ckpt, path = round0
    carried = load_carried(path, 1, "a", ORIGIN)
    kept = copy.deepcopy(carried.state)
    _round(ckpt, carried)
    assert carried.start is not None and kept is not None
    for index, entry in kept["state"].items():
        assert all(torch.equal(v, carried.start["state"][index][k]) for k, v in entry.items())


def test_the_states_hyper_parameters_are_never_used(round0: tuple[dict[str, Any], Path]) -> None:
    """maximize would train by gradient ascent, amsgrad would need a moment the state does not hold:
    the round's options win and the difference is one line."""
    ckpt, path = round0
    clean = _round(ckpt, load_carried(path, 1, "a", ORIGIN))
    settings = {"maximize": True, "amsgrad": True, "betas": (0.5, 0.6), "eps": 1.0, "weight_decay": 0.5,
                "foreach": True, "capturable": True, "differentiable": True, "fused": True}  # fmt: skip

    def change(data: dict[str, Any]) -> None:
        for group in data["after"]["param_groups"]:
            group.update(settings)
        for entry in data["after"]["state"].values():
            entry["max_exp_avg_sq"] = torch.full_like(entry["exp_avg_sq"], 0.5)

    carried = load_carried(_tampered(path, change), 1, "a", ORIGIN)
    assert _round(ckpt, carried) == clean
    assert len(carried.notes()) == 1 and "\n" not in carried.note
    for key in settings:
        assert key in carried.note
    assert "max_exp_avg_sq" in carried.note
    assert not load_carried(path, 1, "a", ORIGIN).notes()  # an untouched file: nothing to say
    saved = CarriedOptimizer(client="a")
    _round(ckpt, saved)
    assert all(not g["maximize"] and not g["amsgrad"] for g in saved.state["param_groups"])  # type: ignore[index]


def _first(data: dict[str, Any]) -> dict[str, Any]:
    return next(iter(data["after"]["state"].values()))  # type: ignore[no-any-return]


@pytest.mark.parametrize(
    ("change", "problem"),
    [
        (lambda d: _first(d).update(step=torch.tensor(-1.0)), "step must be a non-negative whole number"),
        (lambda d: _first(d).update(step=torch.tensor(1.5)), "step must be a non-negative whole number"),
        (lambda d: _first(d).update(step=torch.tensor(math.inf)), "step must be a non-negative whole number"),
        (lambda d: _first(d).update(step=torch.tensor(math.nan)), "step must be a non-negative whole number"),
        (lambda d: _first(d).update(step=True), "step must be a non-negative whole number"),
        (lambda d: _first(d).update(step=torch.ones(2)), "step must be a non-negative whole number"),
        (lambda d: _first(d).pop("step"), "step must be a non-negative whole number"),
        (lambda d: _first(d)["exp_avg"].view(-1).__setitem__(0, math.nan), "exp_avg holds NaN or infinity"),
        (lambda d: _first(d)["exp_avg_sq"].view(-1).__setitem__(0, -1e-3), "moments outside"),
        (lambda d: _first(d)["exp_avg"].view(-1).__setitem__(0, 1e30), "moments outside"),
        (lambda d: _first(d).update(exp_avg=_first(d)["exp_avg"].long()), "exp_avg is not a floating-point"),
        (lambda d: _first(d).update(exp_avg_sq=torch.zeros(3, 3)), "exp_avg is"),
        (lambda d: d["after"]["state"].update({999: _first(d)}), "which its groups do not list"),
        (lambda d: d["after"]["param_groups"][0].update(betas=torch.ones(2)), "not a plain value"),
        (lambda d: d["after"]["param_groups"][0].update(params=[0, 0]), "must number the parameters"),
        (lambda d: d.update(after=[1, 2]), "after is not an optimiser state"),
        (lambda d: d.update(round=-1), "round must be a non-negative integer"),
        (lambda d: d.update(client=7), "client and origin_sha256 must be strings"),
    ],
)
def test_a_malformed_state_is_one_error_naming_its_file(
    round0: tuple[dict[str, Any], Path], change: Callable[[dict[str, Any]], Any], problem: str
) -> None:
    _, path = round0
    bad = _tampered(path, change)
    with pytest.raises(UsageError, match=r"tampered\.pt: site optimiser state") as err:
        load_carried(bad, 1, "a", ORIGIN)
    assert problem in str(err.value) and "\n" not in str(err.value)


def test_a_state_that_does_not_fit_the_model_is_an_error(round0: tuple[dict[str, Any], Path]) -> None:
    ckpt, path = round0

    def other_shape(data: dict[str, Any]) -> None:
        entry = _first(data)
        entry["exp_avg"] = torch.zeros(3, 3)
        entry["exp_avg_sq"] = torch.zeros(3, 3)

    carried = load_carried(_tampered(path, other_shape), 1, "a", ORIGIN)  # well-formed: its shapes need the model
    with pytest.raises(UsageError, match=r"tampered\.pt: optimiser state of parameter 0 is \[3, 3\]"):
        _round(ckpt, carried)

    def one_group(data: dict[str, Any]) -> None:
        groups = data["after"]["param_groups"]
        groups[0]["params"] += groups.pop()["params"]

    carried = load_carried(_tampered(path, one_group), 1, "a", ORIGIN)
    with pytest.raises(UsageError, match=r"tampered\.pt: optimiser state has parameter groups of"):
        _round(ckpt, carried)


def test_a_state_of_another_client_or_federation_is_refused(round0: tuple[dict[str, Any], Path]) -> None:
    _, path = round0
    with pytest.raises(UsageError, match=r"optimizer\.pt: site optimiser state of client 'a', not 'b'"):
        load_carried(path, 1, "b", ORIGIN)
    with pytest.raises(UsageError, match=r"optimizer\.pt: site optimiser state of another federation"):
        load_carried(path, 1, "a", "cd" * 32)
    with pytest.raises(UsageError, match=r"of client 'a', not 'b'"):  # whatever its round
        load_carried(path, 7, "b", ORIGIN)
    # a checkpoint that does not name its round 0 (an older server): used, and said so
    unknown = load_carried(path, 1, "a", "")
    assert unknown.state is not None and "federation is not checked" in unknown.unchecked


def test_a_version_1_file_starts_afresh_with_a_note(round0: tuple[dict[str, Any], Path]) -> None:
    _, path = round0

    def old(data: dict[str, Any]) -> None:
        data["format"] = {**SITE_OPTIMIZER, "version": 1}
        del data["client"], data["origin_sha256"]

    carried = load_carried(_tampered(path, old), 1, "a", ORIGIN)
    assert carried.state is None and "older forgevla" in carried.reset and carried.notes() == [carried.reset]


def test_the_federation_is_named_by_its_round_0_checkpoint() -> None:
    _, _, ckpt = _setup()
    assert ckpt.federation_origin(ORIGIN) == ORIGIN  # round 0: its own file's sha256
    child = ckpt.next_round(ORIGIN)
    assert child.round == 1 and child.parent_sha256 == ORIGIN and child.origin_sha256 == ORIGIN
    grandchild = child.next_round("cd" * 32)
    assert grandchild.parent_sha256 == "cd" * 32 and grandchild.federation_origin("ef" * 32) == ORIGIN
    legacy = {k: v for k, v in child.to_dict().items() if k != "origin_sha256"}  # written before the field
    old = GlobalCheckpoint.from_dict(legacy)
    assert old.federation_origin("cd" * 32) == "" and "origin_sha256" not in old.next_round("cd" * 32).to_dict()


def test_optimizer_state_problem_accepts_what_adamw_writes() -> None:
    p = torch.nn.Parameter(torch.randn(4, 3))
    opt = torch.optim.AdamW([p], weight_decay=0.0)
    assert optimizer_state_problem(opt.state_dict()) is None  # no step yet: no per-parameter state
    p.grad = torch.ones_like(p) * 0.1
    opt.step()
    assert optimizer_state_problem(opt.state_dict()) is None
    assert optimizer_state_problem({"state": {}}) == "is not an optimiser state (no parameter groups)"
