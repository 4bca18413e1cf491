"""The fuzz harness's LeRobot-dataset and site optimiser-state inputs: each kind fuzzed a little on its own
(every outcome a success or one error line, never a traceback, hang or stray write), and the hostile values
the harness aims at, given one at a time, each answered by a refusal in one line or a run that succeeds."""

from __future__ import annotations

import io
import json
import random
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch

from tests.cli.test_cli import run
from tests.fuzz import corpus, harness

NEW_KINDS = ("lerobot-info", "lerobot-data", "lerobot-episodes", "lerobot-tasks", "optimizer-state")


@pytest.fixture(scope="session")
def seeds(tmp_path_factory: pytest.TempPathFactory) -> Path:
    harness.preload()
    return corpus.build(tmp_path_factory.getbasetemp() / "fuzz-corpus", run)


def case_of(kind: str) -> harness.Case:
    return next(c for c in harness.CASES if c.kind == kind)


def outcome(seeds: Path, tmp_path: Path, case: harness.Case, data: bytes | None) -> tuple[str, str]:
    """The outcome class and stderr of ``case`` run on ``data`` (None: the target left out)."""
    work = tmp_path / "work"
    harness.prepare(seeds, work, case, data)
    before = harness.snapshot(work)
    got, _, err = harness.run_command(case.args, work, 60)
    if got in harness.GOOD and harness.stray(before, harness.snapshot(work), (case.target, *case.outs)):
        got = "stray-write"
    return got, err


@pytest.mark.parametrize("kind", NEW_KINDS)
def test_each_new_kind_fuzzed_gives_success_or_one_error_line(seeds: Path, tmp_path: Path, kind: str) -> None:
    cases = [c for c in harness.CASES if c.kind == kind]
    stats = harness.fuzz(seeds, tmp_path, seed=40, inputs=6 * len(cases), cases=cases)
    assert set(stats.by_kind) == {kind} and stats.inputs == 6 * len(cases)
    assert stats.by_class["clean-error"] >= 2  # the mutations do reach the checks
    assert [(f.mutator, f.outcome, f.detail[-500:]) for f in stats.findings if f.outcome != "known"] == []


def edited_json(data: bytes, edit: Callable[[dict[str, Any]], None]) -> bytes:
    info = json.loads(data)
    edit(info)
    return json.dumps(info).encode()


@pytest.mark.parametrize(
    ("edit", "said"),
    [
        (lambda i: i.update(fps=0), "'fps' must be"),
        (lambda i: i.update(fps=1e300), "'fps' must be"),
        (lambda i: i["features"]["observation.images.front"].update(shape=[64, 64, 3]), "frame 0 is 32x32"),
        (lambda i: i["features"]["observation.state"].update(shape=[20]), "holds 2-D vectors"),
        (lambda i: i["features"].update(extra={"dtype": "float32", "shape": [1]}), "lacks column 'extra'"),
    ],
)
def test_lerobot_metadata_against_its_data_is_one_line(
    seeds: Path, tmp_path: Path, edit: Callable[[dict[str, Any]], None], said: str
) -> None:
    case = case_of("lerobot-info")
    got, err = outcome(seeds, tmp_path, case, edited_json((seeds / case.target).read_bytes(), edit))
    assert got == "clean-error" and said in err, err
    assert not (tmp_path / "work" / "out").exists()


def test_a_missing_tasks_table_or_data_file_is_one_line(seeds: Path, tmp_path: Path) -> None:
    for kind, said in (("lerobot-tasks", "tasks.parquet: missing"), ("lerobot-data", "file-000.parquet")):
        got, err = outcome(seeds, tmp_path, case_of(kind), None)
        assert got == "clean-error" and said in err, err


def test_parquet_mutations_keep_the_file_readable_and_change_it() -> None:
    table = pa.table({"timestamp": pa.array([0.0, 0.1, 0.2], pa.float32()), "n": pa.array([1, 2, 3])})
    out = io.BytesIO()
    pq.write_table(table, out)
    rng = random.Random(0)
    changed = 0
    for _ in range(30):
        mutated = harness.parquet_fields(out.getvalue(), rng)
        changed += not pq.read_table(io.BytesIO(mutated)).equals(table)
    assert changed >= 20


def optimizer_payload(seeds: Path) -> dict[str, Any]:
    return dict(torch.load(seeds / "optimizer.pt", weights_only=True))


def saved(payload: dict[str, Any]) -> bytes:
    out = io.BytesIO()
    torch.save(payload, out)
    return out.getvalue()


def each(payload: Any, has: str) -> list[dict[str, Any]]:
    """Every dict inside ``payload`` holding the key ``has`` (found by name, whatever the file's layout)."""
    found = []
    for path in harness._paths(payload):
        value = harness._get(payload, path)
        if isinstance(value, dict) and has in value:
            found.append(value)
    return found


def _set_groups(key: str, value: Any) -> Callable[[dict[str, Any]], None]:
    def edit(payload: dict[str, Any]) -> None:
        for group in each(payload, "lr"):
            group[key] = value

    return edit


def _set_entries(key: str, value: Callable[[torch.Tensor], Any]) -> Callable[[dict[str, Any]], None]:
    def edit(payload: dict[str, Any]) -> None:
        for entry in each(payload, "exp_avg"):
            entry[key] = value(entry["exp_avg"])

    return edit


def _set_top(key: str, value: Callable[[Any], Any]) -> Callable[[dict[str, Any]], None]:
    def edit(payload: dict[str, Any]) -> None:
        found = [k for k in payload if key in k]
        assert found or key == "client", sorted(payload)
        for k in found:
            payload[k] = value(payload[k])

    return edit


HOSTILE: dict[str, Callable[[dict[str, Any]], None]] = {
    "maximize": _set_groups("maximize", True),
    "amsgrad": _set_groups("amsgrad", True),
    "lr-1e30": _set_groups("lr", 1e30),
    "betas": _set_groups("betas", (1.5, 0.9)),
    "step-1": _set_entries("step", lambda _: torch.tensor(-1.0)),
    "step-nan": _set_entries("step", lambda _: torch.tensor(float("nan"))),
    "moment-shape": _set_entries("exp_avg", lambda t: t.flatten()[:-1] if t.numel() > 1 else torch.zeros(2, 2)),
    "moment-nan": _set_entries("exp_avg", lambda t: t * float("nan")),
    "moment-sq-negative": _set_entries("exp_avg_sq", lambda t: -t.abs() - 1),
    "round+5": _set_top("round", lambda r: r + 5 if isinstance(r, int) else r),
    "round-1": _set_top("round", lambda r: r - 1 if isinstance(r, int) else r),
    "other-client": _set_top("client", lambda _: "b"),
}
"""What a site's optimiser-state file may be made to say: AdamW hyper-parameters that change what training
does, step counts and moments that break it, another round, another client."""


@pytest.mark.parametrize("name", sorted(HOSTILE))
def test_a_hostile_optimizer_state_is_refused_in_one_line_or_trains(seeds: Path, tmp_path: Path, name: str) -> None:
    payload = optimizer_payload(seeds)
    assert each(payload, "lr") and each(payload, "exp_avg")  # the file holds what the edits aim at
    HOSTILE[name](payload)
    got, err = outcome(seeds, tmp_path, case_of("optimizer-state"), saved(payload))
    assert got in harness.GOOD, err
    if got == "ok":  # a run that used the file published a finite update
        update = torch.load(tmp_path / "work" / "out" / "u.pt", weights_only=True)
        assert all(bool(torch.isfinite(t).all()) for t in update["delta"].values())


def test_torch_mutations_handle_0d_tensors_and_any_layout() -> None:
    rng = random.Random(1)
    data = saved({"format": {"name": "x"}, "step": torch.tensor(3.0), "state": {"0": {"exp_avg": torch.ones(2)}}})
    for _ in range(40):
        for mutate in (harness.torch_fields, harness.optimizer_fields):
            torch.load(io.BytesIO(mutate(data, rng)), weights_only=True)  # always a loadable file
