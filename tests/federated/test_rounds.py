"""A whole federated round through the command line on simulated triplets: init -> two local rounds ->
aggregate; determinism; every bad update refused with its message; the short forms with forgevla.toml."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from forgevla_cli.federated.checkpoint import load_checkpoint
from forgevla_cli.fsutil import file_sha256
from tests.cli.test_cli import run
from tests.fedfixture import FED_QUICK, FED_TASKS

TASKS, QUICK = FED_TASKS, FED_QUICK


def test_init_checkpoint(fed: Path) -> None:
    ckpt = load_checkpoint(fed / "global" / "global-0000.pt")
    assert ckpt.round == 0 and list(ckpt.instructions) == TASKS
    assert ckpt.bank.shape == (3, 128)
    assert torch.allclose(ckpt.bank.norm(dim=1), torch.ones(3), atol=1e-5)
    # the compact policy trains every parameter
    assert set(ckpt.trainable) == {k for k in ckpt.params}
    assert len(ckpt.norm["state_mean"]) == 16 and len(ckpt.norm["action_std"]) == 7


def test_a_whole_round(fed: Path, tmp_path: Path) -> None:
    glob = tmp_path / "global"
    shutil.copytree(fed / "global", glob)
    code, out, err = run("aggregate", fed / "updates" / "a.pt", fed / "updates" / "b.pt", "--global", glob, "--json")
    assert code == 0, err
    report = json.loads(out)
    nxt = load_checkpoint(glob / "global-0001.pt")
    assert nxt.round == 1 and nxt.parent_sha256 == file_sha256(glob / "global-0000.pt")
    assert torch.allclose(nxt.bank.norm(dim=1), torch.ones(3), atol=1e-5)
    assert report["bank_refreshed"] == [0, 1, 2]
    assert [c["client"] for c in report["clients"]] == ["a", "b"]
    assert abs(sum(c["weight"] for c in report["clients"]) - 1.0) < 1e-9
    assert json.loads((glob / "global-0001.json").read_text())["round"] == 1
    # the new weights are the old plus sum_j beta_j delta_j
    base = load_checkpoint(glob / "global-0000.pt")
    ups = [torch.load(fed / "updates" / f"{s}.pt", weights_only=True) for s in ("a", "b")]
    name = base.trainable[0]
    want = base.params[name] + sum(c["beta"] * u["delta"][name] for c, u in zip(report["clients"], ups, strict=True))
    assert torch.allclose(nxt.params[name], want, atol=1e-6)
    # a second aggregate never writes over the checkpoint
    code, _, err = run("aggregate", fed / "updates" / "a.pt", "--global", glob / "global-0000.pt")
    assert code == 2 and "exists; the server never writes over a checkpoint" in err
    # the next round's local-round starts from global-0001 (the folder's latest)
    code, out, err = run("local-round", fed / "site-a", "--global", glob, "--out", tmp_path / "u1.pt", "--client", "a",
                         *QUICK, "--json")  # fmt: skip
    assert code == 0, err
    assert json.loads(out)["round"] == 1


def test_local_round_is_deterministic(fed: Path, tmp_path: Path) -> None:
    code, _, err = run("local-round", fed / "site-a", "--global", fed / "global", "--out", tmp_path / "again.pt",
                       "--client", "a", *QUICK)  # fmt: skip
    assert code == 0, err
    assert file_sha256(tmp_path / "again.pt") == file_sha256(fed / "updates" / "a.pt")


def test_update_contents(fed: Path) -> None:
    u = torch.load(fed / "updates" / "b.pt", weights_only=True)
    assert u["client"] == "b" and u["round"] == 0 and u["num_samples"] > 0
    assert u["base_sha256"] == file_sha256(fed / "global" / "global-0000.pt")
    assert u["prototype_counts"][0] == 0 and u["prototype_counts"][1:].min() > 0  # site b has tasks 1 and 2
    assert torch.all(u["prototypes"][0] == 0)
    assert set(u["delta"]) == set(load_checkpoint(fed / "global" / "global-0000.pt").trainable)
    assert u["metrics"]["steps"] == 3.0 and u["config"]["alpha_cp"] == 0.2


def _variant(fed: Path, tmp_path: Path, name: str, change: Any) -> Path:
    data = torch.load(fed / "updates" / "b.pt", weights_only=True)
    change(data)
    path = tmp_path / f"{name}.pt"
    torch.save(data, path)
    return path


class Pickled:
    pass


def _first(d: dict[str, Any]) -> str:
    return sorted(d["delta"])[0]


BAD: dict[str, tuple[Any, str]] = {
    "format": (lambda d: d.update(format={"name": "other", "version": 1}), "is a 'other' file, not a forgevla update"),
    "base": (lambda d: d.update(base_sha256="0" * 64), "another global checkpoint (base_sha256 000000000000..."),
    "round": (lambda d: d.update(round=3), "is for round 3, the global checkpoint is round 0"),
    "missing": (lambda d: d["delta"].pop(_first(d)), "delta lacks 1 trainable tensor"),
    "extra": (lambda d: d["delta"].update(intruder=torch.zeros(2)), "not trainable, e.g. intruder"),
    "shape": (lambda d: d["delta"].update({_first(d): d["delta"][_first(d)][None]}), "has shape (1,"),
    "dtype": (lambda d: d["delta"].update({_first(d): d["delta"][_first(d)].double()}), "is torch.float64"),
    "nan": (lambda d: d["delta"][_first(d)].view(-1).__setitem__(0, float("nan")), "holds NaN or Inf"),
    "inf": (lambda d: d["delta"][sorted(d["delta"])[-1]].view(-1).__setitem__(-1, float("inf")), "holds NaN or Inf"),
    "inf-proto": (lambda d: d["prototypes"].__setitem__((1, 0), float("inf")), "prototypes hold NaN or Inf"),
    "zero-samples": (lambda d: d.update(num_samples=0), "num_samples must be a positive integer, not 0"),
    "float-samples": (lambda d: d.update(num_samples=3.0), "num_samples must be a positive integer, not 3.0"),
    "proto-shape": (lambda d: d.update(prototypes=torch.zeros(2, 128)), "prototypes must be a float (3, 128)"),
    "same-client": (lambda d: d.update(client="a"), "client 'a' already sent"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_updates_are_refused_with_one_line(fed: Path, tmp_path: Path, case: str) -> None:
    change, message = BAD[case]
    bad = _variant(fed, tmp_path, case, change)
    glob = fed / "global" / "global-0000.pt"
    code, _, err = run("aggregate", fed / "updates" / "a.pt", bad, "--global", glob, "--out", tmp_path / "next.pt")
    assert code == 1, err
    lines = [x for x in err.splitlines() if x.startswith("ERROR:")]
    assert len(lines) == 1 and str(bad) in lines[0] and message in lines[0], err
    assert not (tmp_path / "next.pt").exists()


def test_pickles_duplicates_and_skip_invalid(fed: Path, tmp_path: Path) -> None:
    glob = fed / "global" / "global-0000.pt"
    a = fed / "updates" / "a.pt"
    pickled = tmp_path / "pickled.pt"
    torch.save({"format": {"name": "forgevla-update", "version": 1}, "x": Pickled()}, pickled)
    copy = tmp_path / "copy.pt"
    shutil.copy(a, copy)
    relabelled = tmp_path / "relabelled.pt"
    data = torch.load(a, weights_only=True)
    data["client"] = "c"
    torch.save(data, relabelled)
    for args, message in (
        ((a, pickled), "pickled.pt: holds a pickled tests.federated.test_rounds.Pickled"),
        ((a, a), "a.pt: given twice"),
        ((a, copy), f"copy.pt: client 'a' already sent {a}"),
        ((a, relabelled), f"relabelled.pt: the same deltas as {a} (a copy)"),
    ):
        code, _, err = run("aggregate", *args, "--global", glob, "--out", tmp_path / "next.pt")
        assert code == 1 and message in err, err
        assert not (tmp_path / "next.pt").exists()
    # --skip-invalid aggregates the valid one, lists the other, exits 1
    code, out, err = run("aggregate", a, pickled, "--global", glob, "--out", tmp_path / "next.pt", "--skip-invalid",
                         "--json")  # fmt: skip
    assert code == 1 and (tmp_path / "next.pt").exists()
    report = json.loads(out)
    assert [c["client"] for c in report["clients"]] == ["a"] and report["rejected"][0]["file"] == str(pickled)
    # nothing valid at all
    code, _, err = run("aggregate", pickled, "--global", glob, "--out", tmp_path / "n2.pt", "--skip-invalid")
    assert code == 2 and "no valid update to aggregate" in err and not (tmp_path / "n2.pt").exists()
    # outsized updates: rejected, or clipped
    code, _, err = run("aggregate", a, "--global", glob, "--out", tmp_path / "n3.pt", "--max-update-norm", "1e-9")
    assert code == 1 and "exceeds --max-update-norm" in err and not (tmp_path / "n3.pt").exists()
    code, out, err = run("aggregate", a, "--global", glob, "--out", tmp_path / "n4.pt", "--clip-update-norm", "1e-3",
                         "--json")  # fmt: skip
    assert code == 0, err
    clipped = json.loads(out)["clients"][0]
    assert clipped["clip_scale"] < 1 and abs(clipped["update_norm"] * clipped["clip_scale"] - 1e-3) < 1e-9


def test_fedavg_strategy_is_the_weighted_mean(fed: Path, tmp_path: Path) -> None:
    glob = fed / "global" / "global-0000.pt"
    code, out, err = run("aggregate", fed / "updates" / "a.pt", fed / "updates" / "b.pt", "--global", glob, "--out",
                         tmp_path / "avg.pt", "--strategy", "fedavg", "--json")  # fmt: skip
    assert code == 0, err
    for c in json.loads(out)["clients"]:
        assert c["beta"] == pytest.approx(c["weight"])


def test_short_forms_with_forgevla_toml(fed: Path, tmp_path: Path) -> None:
    server, site = tmp_path / "server", tmp_path / "site"
    shutil.copytree(fed / "global", server / "global")
    (server / "forgevla.toml").write_text('[federation]\nglobal = "global"\n')
    site.mkdir()
    shutil.copytree(fed / "site-a", site / "triplets")
    (site / "forgevla.toml").write_text('[federation]\nglobal = "../server/global/global-0000.pt"\nclient = "lab-a"\n')
    code, _, err = run("local-round", "triplets/", "--out", "update.pt", "--max-steps", "2", "-j", "1", cwd=site)
    assert code == 0, err
    assert torch.load(site / "update.pt", weights_only=True)["client"] == "lab-a"
    (server / "updates").mkdir()
    shutil.copy(site / "update.pt", server / "updates" / "lab-a.pt")
    code, _, err = run("aggregate", "updates/lab-a.pt", cwd=server)
    assert code == 0, err
    assert (server / "global" / "global-0001.pt").is_file()


def test_init_warm_start_trains_on_the_seed_set(fed: Path, tmp_path: Path) -> None:
    from forgevla_cli.models.policy import policy_from_checkpoint
    from forgevla_cli.training.policy import action_error, site_data

    code, out, err = run("init", "--instructions", fed / "tasks.txt", "--seed-set", fed / "seed", "--out",
                         tmp_path / "warm.pt", "-j", "1", "--json", "--pretrain-epochs", "8")  # fmt: skip
    assert code == 0, err
    summary = json.loads(out)
    assert summary["pretrain"]["epochs"] == 8 and summary["pretrain"]["steps"] > 0
    cold, warm = load_checkpoint(fed / "global" / "global-0000.pt"), load_checkpoint(tmp_path / "warm.pt")
    errors = []
    for ckpt in (cold, warm):
        model = policy_from_checkpoint(ckpt)
        errors.append(action_error(model, site_data(ckpt, fed / "seed", model), TASKS))
    assert errors[1] < 0.85 * errors[0], errors
    assert not torch.equal(cold.bank, warm.bank)  # the bank comes from the trained model
    code, _, err = run("init", "--seed-set", fed / "seed", "--out", tmp_path / "x.pt", "--pretrain-lr", "nan")
    assert code == 2 and "pretrain-lr" in err and not (tmp_path / "x.pt").exists()
    # --patch 8: 64 image tokens at 64 x 64 (the default checkpoint above has 16), and a site can train it
    code, _, err = run("init", "--instructions", fed / "tasks.txt", "--seed-set", fed / "seed", "--out",
                       tmp_path / "fine.pt", "-j", "1", "--patch", "8")  # fmt: skip
    assert code == 0, err
    fine = load_checkpoint(tmp_path / "fine.pt")
    assert fine.config["backbone"]["patch"] == 8 and cold.config["backbone"]["patch"] == 16
    assert policy_from_checkpoint(fine).backbone.patch_pos.shape[1] == 64
    code, _, err = run("init", "--seed-set", fed / "seed", "--out", tmp_path / "y.pt", "--patch", "12")
    assert code == 2 and "--patch" in err and not (tmp_path / "y.pt").exists()


def test_a_state_delta_policy_through_the_commands(fed: Path, tmp_path: Path) -> None:
    """`init --state-delta` through a site's round (its data read by the dataset reader, each row with
    the state's change since execute steps back) and `evaluate --offline`, the same input as a rollout."""
    glob = tmp_path / "global"
    code, _, err = run("init", "--instructions", fed / "tasks.txt", "--seed-set", fed / "seed", "--out",
                       glob / "global-0000.pt", "-j", "1", "--state-delta", "--pretrain-epochs", "0")  # fmt: skip
    assert code == 0, err
    ckpt = load_checkpoint(glob / "global-0000.pt")
    assert ckpt.config["state_delta"] is True
    from forgevla_cli.models.policy import model_state_dim, policy_from_checkpoint
    from forgevla_cli.training.policy import site_data

    model = policy_from_checkpoint(ckpt)
    dim = int(ckpt.config["state_dim"])
    assert model_state_dim(ckpt.config) == 2 * dim and model.state_proj.in_features == 2 * dim
    data = site_data(ckpt, fed / "site-a", model)
    assert data.states.shape[1] == 2 * dim
    assert np.abs(data.states[0, dim:]).max() == 0  # the first look: no change yet
    assert np.abs(data.states[:, dim:]).max() > 0.01  # then the arm moves
    code, _, err = run("local-round", fed / "site-a", "--global", glob, "--out", tmp_path / "u.pt", "--client", "a",
                       *QUICK)  # fmt: skip
    assert code == 0, err
    code, out, err = run("-q", "evaluate", glob / "global-0000.pt", "--offline", fed / "site-a", "--out",
                         tmp_path / "e.json", "--json")  # fmt: skip
    assert code == 0 and json.loads(out)["predictions"] > 0, err


def test_local_round_keeps_the_sites_optimiser_state(fed: Path, tmp_path: Path) -> None:
    state = tmp_path / "site-a" / "optimizer.pt"
    for r in range(2):  # round 0 twice (the second time as after a lost update): the same start both times
        code, _, err = run("local-round", fed / "site-a", "--global", fed / "global", "--out", tmp_path / f"u{r}.pt",
                           "--client", "a", "--optimizer-state", state, *QUICK)  # fmt: skip
        assert code == 0, err
        data = torch.load(state, weights_only=True)
        assert data["round"] == 0 and {float(s["step"]) for s in data["after"]["state"].values()} == {3.0}
    update = torch.load(tmp_path / "u1.pt", weights_only=True)
    assert "exp_avg" not in str(update.keys()) and set(update) >= {"delta", "prototypes"}
    first = torch.load(tmp_path / "u0.pt", weights_only=True)
    assert all(torch.equal(first["delta"][k], update["delta"][k]) for k in update["delta"])
    code, _, err = run("local-round", fed / "site-a", "--global", fed / "global", "--out", tmp_path / "u9.pt",
                       "--client", "a", "--round-decay", "nan", *QUICK)  # fmt: skip
    assert code == 2 and "round-decay" in err and not (tmp_path / "u9.pt").exists()


def test_the_server_trains_the_aggregate_on_its_seed_set(fed: Path, tmp_path: Path) -> None:
    from forgevla_cli.jobs.aggregate import REFINE_STATE
    from forgevla_cli.models.policy import policy_from_checkpoint
    from forgevla_cli.training.policy import action_error, site_data

    glob = tmp_path / "global"
    shutil.copytree(fed / "global", glob)
    updates = [fed / "updates" / "a.pt", fed / "updates" / "b.pt"]
    plain, refined = tmp_path / "plain.pt", glob / "global-0001.pt"
    assert run("aggregate", *updates, "--global", glob / "global-0000.pt", "--out", plain)[0] == 0
    code, out, err = run("aggregate", *updates, "--global", glob, "--seed-set", fed / "seed", "--server-epochs", "8",
                         "--json")  # fmt: skip
    assert code == 0, err
    report = json.loads(out)["server_refine"]
    assert report["episodes"] == 4 and report["steps"] > 0 and report["seed_set"] == str(fed / "seed")
    errors = []
    for path in (plain, refined):
        ckpt = load_checkpoint(path)
        model = policy_from_checkpoint(ckpt)
        errors.append(action_error(model, site_data(ckpt, fed / "seed", model), TASKS))
    assert errors[1] < 0.9 * errors[0], errors  # epochs on the seed set fit it better than the average
    state = torch.load(glob / REFINE_STATE, weights_only=True)
    assert state["round"] == 0 and state["after"] is not None
    # the same round again (its checkpoint lost): the same start state, the same result
    first = load_checkpoint(refined).params
    refined.unlink()
    code, _, err = run("aggregate", *updates, "--global", glob / "global-0000.pt", "--seed-set", fed / "seed",
                       "--server-epochs", "8")  # fmt: skip
    assert code == 0, err
    again = load_checkpoint(refined).params
    assert all(torch.equal(first[k], again[k]) for k in first)
    # --server-epochs 0 is the plain aggregate; without a seed set it is a usage error
    code, _, err = run("aggregate", *updates, "--global", glob / "global-0000.pt", "--out", tmp_path / "zero.pt",
                       "--seed-set", fed / "seed", "--server-epochs", "0")  # fmt: skip
    assert code == 0, err
    zero, flat = load_checkpoint(tmp_path / "zero.pt").params, load_checkpoint(plain).params
    assert all(torch.equal(zero[k], flat[k]) for k in zero)
    code, _, err = run("aggregate", *updates, "--global", glob / "global-0000.pt", "--out", tmp_path / "x.pt",
                       "--server-epochs", "2")  # fmt: skip
    assert code == 2 and err.count("ERROR") == 1 and "--seed-set" in err and not (tmp_path / "x.pt").exists()


def _site_round(fed: Path, glob: Path, out: Path, client: str, state: Path, *extra: str | Path) -> tuple[int, str]:
    code, _, err = run("local-round", fed / f"site-{client}", "--global", glob, "--out", out, "--client", client,
                       "--optimizer-state", state, *QUICK, *extra)  # fmt: skip
    return code, err


@pytest.fixture(scope="module")
def round1(fed: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Round 0 of site a with its optimiser state kept, aggregated with site b's into round 1."""
    root = tmp_path_factory.mktemp("round1")
    shutil.copytree(fed / "global", root / "global")
    code, err = _site_round(fed, root / "global", root / "a0.pt", "a", root / "site-a" / "optimizer.pt")
    assert code == 0, err
    code, _, err = run("aggregate", root / "a0.pt", fed / "updates" / "b.pt", "--global", root / "global")
    assert code == 0, err
    return root


def _copy_round1(round1: Path, tmp_path: Path) -> tuple[Path, Path]:
    shutil.copytree(round1 / "global", tmp_path / "global")
    shutil.copytree(round1 / "site-a", tmp_path / "site-a")
    return tmp_path / "global", tmp_path / "site-a" / "optimizer.pt"


def test_a_site_round_run_again_publishes_the_same_bytes(fed: Path, round1: Path, tmp_path: Path) -> None:
    glob, state = _copy_round1(round1, tmp_path)
    origin = file_sha256(glob / "global-0000.pt")
    assert load_checkpoint(glob / "global-0001.pt").origin_sha256 == origin
    after0 = torch.load(state, weights_only=True)["after"]
    code, err = _site_round(fed, glob, tmp_path / "a1.pt", "a", state)
    assert code == 0 and "note:" not in err, err
    first = file_sha256(tmp_path / "a1.pt")
    saved = torch.load(state, weights_only=True)
    assert (saved["round"], saved["client"], saved["origin_sha256"]) == (1, "a", origin)
    for index, entry in after0["state"].items():  # `before` is the state before: round 0's `after`
        assert all(torch.equal(v, saved["before"]["state"][index][k]) for k, v in entry.items())
        assert float(saved["after"]["state"][index]["step"]) == float(entry["step"]) + 3
    # the update was lost: the round again from the state file, twice, publishes the same bytes
    for _ in range(2):
        code, err = _site_round(fed, glob, tmp_path / "a1.pt", "a", state, "--force")
        assert code == 0, err
        assert file_sha256(tmp_path / "a1.pt") == first


def test_a_site_states_settings_are_not_used_and_a_bad_step_is_refused(fed: Path, round1: Path, tmp_path: Path) -> None:
    glob, state = _copy_round1(round1, tmp_path)
    code, err = _site_round(fed, glob, tmp_path / "clean.pt", "a", state)
    assert code == 0, err
    clean = file_sha256(tmp_path / "clean.pt")
    data = torch.load(state, weights_only=True)  # now of round 1: a re-run starts from `before`
    for group in data["before"]["param_groups"]:
        group.update(maximize=True, amsgrad=True, weight_decay=0.5)
    torch.save(data, state)
    code, err = _site_round(fed, glob, tmp_path / "tampered.pt", "a", state)
    assert code == 0, err
    assert file_sha256(tmp_path / "tampered.pt") == clean  # no gradient ascent, no amsgrad traceback
    notes = [line for line in err.splitlines() if line.startswith("note:")]
    assert len(notes) == 1 and str(state) in notes[0] and all(k in notes[0] for k in ("maximize", "amsgrad"))
    data = torch.load(state, weights_only=True)
    next(iter(data["before"]["state"].values()))["step"] = torch.tensor(-1.0)
    torch.save(data, state)
    code, err = _site_round(fed, glob, tmp_path / "bad.pt", "a", state)
    assert code == 2 and err.count("ERROR") == 1 and str(state) in err and "step must be" in err, err
    assert "Traceback" not in err and not (tmp_path / "bad.pt").exists()


def test_a_state_file_of_another_client_or_federation_is_refused(fed: Path, round1: Path, tmp_path: Path) -> None:
    glob, state = _copy_round1(round1, tmp_path)
    before = state.read_bytes()
    code, err = _site_round(fed, glob, tmp_path / "b.pt", "b", state)
    assert code == 2 and err.count("ERROR") == 1 and f"{state}: site optimiser state of client 'a', not 'b'" in err
    # another federation: a round-0 checkpoint of other initial weights from the same seed set
    other = tmp_path / "other"
    code, _, err = run("init", "--instructions", fed / "tasks.txt", "--seed-set", fed / "seed", "--seed", "1",
                       "--out", other / "global-0000.pt", "-j", "1", "--pretrain-epochs", "0")  # fmt: skip
    assert code == 0, err
    code, err = _site_round(fed, other, tmp_path / "x.pt", "a", state)
    assert code == 2 and err.count("ERROR") == 1 and f"{state}: site optimiser state of another federation" in err
    assert state.read_bytes() == before and not (tmp_path / "x.pt").exists() and not (tmp_path / "b.pt").exists()
    # the server's seed-step state of one federation is refused by another's aggregate, nothing written
    from forgevla_cli.jobs.aggregate import REFINE_STATE

    seed_step = ("--seed-set", fed / "seed", "--server-epochs", "1")
    code, _, err = run("aggregate", fed / "updates" / "a.pt", fed / "updates" / "b.pt", "--global",
                       glob / "global-0000.pt", "--out", tmp_path / "trial" / "global-0001.pt", *seed_step)  # fmt: skip
    assert code == 0, err
    code, err = _site_round(fed, other, tmp_path / "o.pt", "a", tmp_path / "other-a.pt")
    assert code == 0, err
    shutil.copyfile(tmp_path / "trial" / REFINE_STATE, other / REFINE_STATE)
    code, _, err = run("aggregate", tmp_path / "o.pt", "--global", other, *seed_step)
    assert code == 2 and err.count("ERROR") == 1 and "of another federation" in err, err
    assert str(other / REFINE_STATE) in err and sorted(p.name for p in other.iterdir() if "0001" in p.name) == []


def test_a_server_seed_step_run_again_publishes_the_same_bytes(fed: Path, tmp_path: Path) -> None:
    from forgevla_cli.jobs.aggregate import REFINE_STATE, SERVER_CLIENT

    glob = tmp_path / "global"
    shutil.copytree(fed / "global", glob)
    # with FedAdam's moments too (kept in the checkpoint): both server states start the rerun where they were
    seed_step = ("--seed-set", fed / "seed", "--server-epochs", "1", "--server-opt", "fedadam")
    code, _, err = run("aggregate", fed / "updates" / "a.pt", fed / "updates" / "b.pt", "--global", glob, *seed_step)
    assert code == 0, err
    updates = []
    for site in ("a", "b"):  # round 1's updates
        updates.append(tmp_path / f"{site}1.pt")
        code, _, err = run("local-round", fed / f"site-{site}", "--global", glob, "--out", updates[-1], "--client",
                           site, *QUICK)  # fmt: skip
        assert code == 0, err
    after0 = torch.load(glob / REFINE_STATE, weights_only=True)["after"]
    code, _, err = run("aggregate", *updates, "--global", glob, *seed_step)
    assert code == 0 and "note:" not in err, err
    first = file_sha256(glob / "global-0002.pt")
    assert load_checkpoint(glob / "global-0002.pt").server_state["step"] == 2
    saved = torch.load(glob / REFINE_STATE, weights_only=True)
    assert (saved["round"], saved["client"], saved["origin_sha256"]) == (
        1,
        SERVER_CLIENT,
        file_sha256(glob / "global-0000.pt"),
    )
    for index, entry in after0["state"].items():  # the seed step of round 1 started from round 0's end
        assert all(torch.equal(v, saved["before"]["state"][index][k]) for k, v in entry.items())
    # the checkpoint was lost (or the step killed before it): the step again, twice, gives the same bytes
    for _ in range(2):
        for lost in glob.glob("global-0002*"):
            lost.unlink()
        code, _, err = run("aggregate", *updates, "--global", glob, *seed_step)
        assert code == 0, err
        assert file_sha256(glob / "global-0002.pt") == first


@pytest.mark.parametrize(
    "case",
    ["format version an empty tensor", "format name a tensor", "config without state_dim", "chunk a float"],
)
def test_tampered_checkpoint_fields_are_one_line(fed: Path, tmp_path: Path, case: str) -> None:
    """A checkpoint whose format record or model config another tool (or a bit flip) changed is refused in
    one line by the command that reads it, never a traceback."""
    glob = tmp_path / "global"
    glob.mkdir()
    ckpt = torch.load(fed / "global" / "global-0000.pt", weights_only=True)
    if case == "format version an empty tensor":
        ckpt["format"]["version"] = torch.zeros(0)
    elif case == "format name a tensor":
        ckpt["format"]["name"] = torch.zeros(2)
    elif case == "config without state_dim":
        del ckpt["config"]["state_dim"]
    else:
        ckpt["config"]["chunk"] = 8.5
    torch.save(ckpt, glob / "global-0000.pt")
    code, _, err = run(
        "local-round", fed / "site-a", "--global", glob, "--out", tmp_path / "u.pt", "--client", "a", *QUICK,
    )  # fmt: skip
    lines = err.strip().splitlines()
    assert code != 0 and lines and lines[-1].startswith("ERROR:") and "Traceback" not in err, err
    assert not (tmp_path / "u.pt").exists()


def test_a_round_without_sites_is_the_server_alone(fed: Path, tmp_path: Path) -> None:
    """No UPDATE with --seed-set: the next checkpoint is the current one after the seed step alone; the
    bank is not moved; a federated round's report gives the step ratio before and after the seed step."""
    from forgevla_cli.models.policy import policy_from_checkpoint
    from forgevla_cli.training.policy import action_error, site_data

    glob = tmp_path / "global"
    shutil.copytree(fed / "global", glob)
    code, out, err = run("aggregate", "--global", glob, "--seed-set", fed / "seed", "--server-epochs", "4", "--json")
    assert code == 0, err
    report = json.loads(out)
    assert report["strategy"] == "server-alone" and report["clients"] == [] and report["round"] == 1
    assert report["server_refine"]["episodes"] == 4 and report["server_refine"]["round_step_norm"] > 0
    before, after = load_checkpoint(glob / "global-0000.pt"), load_checkpoint(glob / "global-0001.pt")
    assert torch.equal(before.bank, after.bank) and after.round == 1
    errors = []
    for ckpt in (before, after):
        model = policy_from_checkpoint(ckpt)
        errors.append(action_error(model, site_data(ckpt, fed / "seed", model), TASKS))
    assert errors[1] < errors[0], errors
    # no update and no seed set, or a seed step of 0 epochs: nothing to do, said in one line
    code, _, err = run("aggregate", "--global", glob)
    assert code == 2 and "needs --seed-set" in err and len(err.strip().splitlines()) == 1
    code, _, err = run("aggregate", "--global", glob, "--seed-set", fed / "seed", "--server-epochs", "0")
    assert code == 2 and "change nothing" in err and not (glob / "global-0002.pt").exists()
    # a federated round: the ratio after the seed step is ||new - old|| / ||FedAvg's step||
    updates = [fed / "updates" / "a.pt", fed / "updates" / "b.pt"]
    code, out, err = run("aggregate", *updates, "--global", glob / "global-0000.pt", "--out", tmp_path / "r.pt",
                         "--seed-set", fed / "seed", "--json")  # fmt: skip
    assert code == 0, err
    rep = json.loads(out)
    refine = rep["server_refine"]
    assert refine["norm_ratio_after_seed_step"] == pytest.approx(refine["round_step_norm"] / rep["fedavg_norm"])
    new = load_checkpoint(tmp_path / "r.pt").params
    names = list(before.trainable)
    total = sum(float(((new[k].double() - before.params[k].double()) ** 2).sum()) for k in names) ** 0.5
    assert refine["round_step_norm"] == pytest.approx(total, rel=1e-9)
