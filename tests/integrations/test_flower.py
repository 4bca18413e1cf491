"""forgevla on Flower: the message records, the strategy against `forgevla aggregate`, client sampling,
dropped replies, `forgevla flower app`, and a real deployment (SuperLink + two SuperNodes on 127.0.0.1)
whose global models equal those of the file workflow."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any, cast

import numpy as np
import pytest
import torch

pytest.importorskip("flwr", reason="Flower is not installed (the forgevla[flower] extra; `make test` installs it)")

from flwr.app import Array, ConfigRecord, Error, Message, RecordDict

from forgevla_cli.errors import ConfigError
from forgevla_cli.federated.algebra import sample_weights
from forgevla_cli.federated.checkpoint import load_checkpoint
from forgevla_cli.integrations.flower.client_app import train_content
from forgevla_cli.integrations.flower.records import (
    DELTA,
    reply_content,
    update_from_content,
)
from forgevla_cli.integrations.flower.settings import RUN_DEFAULTS, NodeSettings, RunSettings
from forgevla_cli.integrations.flower.strategy import ForgevlaStrategy, sample_count
from tests.cli.test_cli import run

ROOT = Path(__file__).resolve().parents[2]
TASKS = ["touch the red cube", "touch the green cube", "touch the blue cube"]
STEPS, BATCH = 3, 8
QUICK = ("--max-steps", str(STEPS), "--batch-size", str(BATCH), "-j", "1")
SITES = {"a": "0,1", "b": "1,2"}
ROUNDS = 2
FLWR_ENV = {"FLWR_TELEMETRY_ENABLED": "0", "FLWR_DISABLE_UPDATE_CHECK": "1"}


@pytest.fixture(scope="module", autouse=True)
def flower_process() -> Iterator[None]:
    """One torch thread; and the task identity Flower's runtime gives a ServerApp process (the messages
    the strategy builds in-process need it)."""
    from flwr.supercore.task_identity import TaskIdentity

    torch.set_num_threads(1)
    TaskIdentity.task_id, TaskIdentity.run_id, TaskIdentity.node_id = 1, 1, 0
    yield
    TaskIdentity._task_id = TaskIdentity._run_id = TaskIdentity._node_id = None


@pytest.fixture(scope="module")
def fed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A seed set, two sites (tabletop-reach, annotated by the simulator) and a round-0 checkpoint."""
    root = tmp_path_factory.mktemp("flower")
    for name, tasks, seed in (("seed", "0,1", 7), ("site-a", SITES["a"], 200), ("site-b", SITES["b"], 300)):
        code, _, err = run("-q", "simulate", "--suite", "tabletop-reach", "--tasks", tasks, "-n", "3", "--annotated",
                           "--seed", str(seed), "--out", root / name, "-j", "1")  # fmt: skip
        assert code == 0, err
    (root / "tasks.txt").write_text("\n".join(TASKS) + "\n")
    code, _, err = run("init", "--instructions", root / "tasks.txt", "--seed-set", root / "seed", "--out",
                       root / "global" / "global-0000.pt", "-j", "1", "--pretrain-epochs", "0")  # fmt: skip
    assert code == 0, err
    return root


@pytest.fixture(scope="module")
def files(fed: Path) -> Path:
    """The file workflow for ROUNDS rounds: `forgevla local-round` at each site, `forgevla aggregate`."""
    glob = fed / "files" / "global"
    shutil.copytree(fed / "global", glob)
    for r in range(ROUNDS):
        updates = fed / "files" / f"updates-{r}"
        for site in SITES:
            code, _, err = run("-q", "local-round", fed / f"site-{site}", "--global", glob, "--out",
                               updates / f"{site}.pt", "--client", site, *QUICK)  # fmt: skip
            assert code == 0, err
        code, _, err = run("-q", "aggregate", *(updates / f"{s}.pt" for s in SITES), "--global", glob)
        assert code == 0, err
    return glob


def settings(glob: Path, **values: Any) -> RunSettings:
    config = {"global": str(glob), "max-steps": STEPS, "batch-size": BATCH, **values}
    return RunSettings.from_config(config)


def node(fed: Path, site: str) -> NodeSettings:
    return NodeSettings.from_config(
        {"triplets": str(fed / f"site-{site}"), "global": str(fed / "global"), "client": site, "threads": 1}
    )


class FakeGrid:
    """The part of a Flower Grid the strategy's configure_train uses."""

    def __init__(self, nodes: list[int]) -> None:
        self.nodes = nodes

    def get_node_ids(self) -> list[int]:
        return self.nodes


def configure(strategy: ForgevlaStrategy, server_round: int, nodes: list[int]) -> list[Message]:
    grid = cast(Any, FakeGrid(nodes))
    return list(strategy.configure_train(server_round, strategy.global_arrays(), ConfigRecord(), grid))


def site_replies(fed: Path, messages: list[Message], sites: list[str]) -> list[Message]:
    """What the ClientApp answers (its train step, called in-process)."""
    return [Message(train_content(m.content, node(fed, s)), reply_to=m) for m, s in zip(messages, sites, strict=True)]


def max_abs_diff(a: dict[str, Any], b: dict[str, Any]) -> float:
    diffs = [float((a.params[n].double() - b.params[n].double()).abs().max()) for n in a.trainable]
    return max([*diffs, float((a.bank - b.bank).abs().max())])


def assert_same_global(flower_ckpt: Path, file_ckpt: Path) -> float:
    a, b = load_checkpoint(flower_ckpt), load_checkpoint(file_ckpt)
    assert a.round == b.round and a.trainable == b.trainable and a.instructions == b.instructions
    for name in a.trainable:
        assert torch.allclose(a.params[name], b.params[name], atol=1e-6, rtol=0), name
    assert torch.allclose(a.bank, b.bank, atol=1e-6, rtol=0)
    return max_abs_diff(a, b)


def test_reply_records_hold_the_update_file(fed: Path) -> None:
    from forgevla_cli.jobs.local_round import local_round
    from forgevla_cli.models.policy import policy_from_checkpoint
    from forgevla_cli.training.policy import RoundOptions, site_data

    ckpt = load_checkpoint(fed / "global" / "global-0000.pt")
    model = policy_from_checkpoint(ckpt)
    data = site_data(ckpt, fed / "site-a", model)
    update, timing = local_round(ckpt, "f" * 64, data, RoundOptions(max_steps=2, batch_size=8), "a", None, model)
    back = update_from_content(reply_content(update, timing), "reply")
    assert set(back) == set(update)
    for key in ("format", "round", "base_sha256", "client", "num_samples", "metrics", "config"):
        assert back[key] == update[key], key
    for name, t in update["delta"].items():
        assert back["delta"][name].dtype == t.dtype and torch.equal(back["delta"][name], t)
    assert torch.equal(back["prototypes"], update["prototypes"])
    assert torch.equal(back["prototype_counts"], update["prototype_counts"])


def test_strategy_round_equals_forgevla_aggregate(fed: Path, files: Path, tmp_path: Path) -> None:
    glob = tmp_path / "global"
    shutil.copytree(fed / "global", glob)
    strategy = ForgevlaStrategy(settings(glob), run_id=1)
    messages = configure(strategy, 1, [22, 11])
    assert [m.metadata.dst_node_id for m in messages] == [11, 22]
    # only the trainable parameters, the bank and the metadata travel
    assert set(messages[0].content) == {"arrays", "bank", "config"}
    assert strategy.participation[1] is None
    arrays, metrics = strategy.aggregate_train(1, site_replies(fed, messages, ["b", "a"]))
    assert arrays is not None and metrics is not None and metrics["updates"] == 2
    assert strategy.path == glob / "global-0001.pt" and (glob / "global-0001.json").is_file()
    assert_same_global(glob / "global-0001.pt", files / "global-0001.pt")
    report = json.loads((glob / "global-0001.json").read_text())
    assert [c["client"] for c in report["clients"]] == ["a", "b"] and report["rejected"] == []
    # the replies were kept as update files that `forgevla aggregate` reads
    kept = sorted((glob / "flower-updates" / "run-1" / "round-0001").glob("*.pt"))
    code, _, err = run("-q", "aggregate", *kept, "--global", glob / "global-0000.pt", "--out", tmp_path / "again.pt")
    assert code == 0, err
    assert max_abs_diff(load_checkpoint(tmp_path / "again.pt"), load_checkpoint(glob / "global-0001.pt")) == 0.0


def test_invalid_replies_are_dropped_not_fatal(fed: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    glob = tmp_path / "global"
    shutil.copytree(fed / "global", glob)
    strategy = ForgevlaStrategy(settings(glob, **{"min-nodes": 1}), run_id=2)
    good, nan, broken, failed = configure(strategy, 1, [1, 2, 3, 4])
    replies = site_replies(fed, [good, nan], ["a", "b"])
    deltas = replies[1].content[DELTA]
    first = sorted(deltas)[0]
    deltas[first] = Array(np.full(deltas[first].shape, np.nan, dtype=np.float32))
    replies.append(Message(RecordDict({"delta": replies[0].content[DELTA]}), reply_to=broken))
    replies.append(Message(Error(code=1, reason="the site ran out of memory"), reply_to=failed))
    caplog.set_level("WARNING", logger="flwr")
    arrays, _ = strategy.aggregate_train(1, replies)
    assert arrays is not None and strategy.path == glob / "global-0001.pt"
    report = json.loads((glob / "global-0001.json").read_text())
    assert [c["client"] for c in report["clients"]] == ["a"]
    reasons = [r["reason"] for r in report["rejected"]]
    assert len(reasons) == 3
    assert any("holds nan or inf" in r.lower() for r in reasons)
    assert any("reply of node 3: has no ConfigRecord 'update'" in r for r in reasons)
    assert any("reply of node 4: the site failed: the site ran out of memory" in r for r in reasons)
    assert sum("round 1: dropped" in rec.getMessage() for rec in caplog.records) == 3
    # a round with nothing valid keeps the global model and writes nothing
    messages = configure(strategy, 2, [5])
    nothing = [Message(Error(code=1, reason="boom"), reply_to=messages[0])]
    assert strategy.aggregate_train(2, nothing) == (None, None)
    assert not (glob / "global-0002.pt").exists() and strategy.path == glob / "global-0001.pt"


def test_client_sampling_uses_the_unbiased_weights(fed: Path, tmp_path: Path) -> None:
    assert sample_count(10, 0.3, 1) == 3 and sample_count(3, 0.1, 1) == 1 and sample_count(3, 0.5, 4) == 3
    glob = tmp_path / "global"
    shutil.copytree(fed / "global", glob)
    strategy = ForgevlaStrategy(settings(glob, **{"fraction-train": 0.5, "population-samples": 1000}), run_id=3)
    messages = configure(strategy, 1, [1, 2, 3, 4])
    assert len(messages) == 2 and strategy.participation[1] == 0.5
    again = ForgevlaStrategy(settings(glob, **{"fraction-train": 0.5}), run_id=4)
    chosen = [m.metadata.dst_node_id for m in configure(again, 1, [4, 3, 2, 1])]
    assert chosen == [m.metadata.dst_node_id for m in messages]  # seeded by the run's seed and the round
    strategy.aggregate_train(1, site_replies(fed, messages, ["a", "b"]))
    report = json.loads((glob / "global-0001.json").read_text())
    n = [c["num_samples"] for c in report["clients"]]
    want = sample_weights(n, 0.5, 1000)
    assert [c["weight"] for c in report["clients"]] == pytest.approx(list(want))
    assert report["participation_prob"] == 0.5 and sum(want) != pytest.approx(1.0)


def test_run_and_node_config_are_checked(fed: Path) -> None:
    assert RunSettings.from_config({"global": "/g"}).max_steps is None  # 0: no step limit
    for bad, message in (
        ({}, "global must name the global checkpoint"),
        ({"global": "/g", "fraction-train": 0.0}, "fraction-train must be a finite number in (0, 1]"),
        ({"global": "/g", "strategy": "krum"}, "run config: strategy: unknown strategy 'krum'"),
        ({"global": "/g", "epochs": "5"}, "epochs must be int"),
        ({"global": "/g", "alpah-ag": 0.1}, "unknown key 'alpah-ag'"),
    ):
        with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace("]", r"\]")):
            RunSettings.from_config(bad)
    with pytest.raises(ConfigError, match="triplets must be set"):
        NodeSettings.from_config({"global": "/g"})
    assert NodeSettings.from_config({"triplets": "t", "global": "g", "client": "x"}).threads >= 1


def test_flower_app_command(fed: Path, tmp_path: Path) -> None:
    from flwr.common.config import validate_config

    app = tmp_path / "app"
    code, out, err = run("flower", "app", app, "--global", fed / "global", "--rounds", "4", "--set", "max-steps=7",
                         "--set", "strategy=fedavg", "--set", "lr-encoder=1", "--json")  # fmt: skip
    assert code == 0, err
    assert {Path(p).name for p in json.loads(out)["files"]} >= {"pyproject.toml", "config.toml", "env.sh"}
    project = tomllib.loads((app / "pyproject.toml").read_text())
    config = project["tool"]["flwr"]["app"]["config"]
    assert set(config) == set(RUN_DEFAULTS)
    assert config["num-server-rounds"] == 4 and config["max-steps"] == 7 and config["strategy"] == "fedavg"
    assert config["lr-encoder"] == 1.0 and config["global"] == str((fed / "global").resolve())
    ok, errors, _ = validate_config(project, check_module=True, project_dir=app)
    assert ok, errors
    assert tomllib.loads((app / ".flwr" / "config.toml").read_text())["superlink"]["default"] == "forgevla"
    assert "FLWR_TELEMETRY_ENABLED=0" in (app / "env.sh").read_text()
    code, _, err = run("flower", "app", app, "--global", fed / "global")
    assert code == 2 and "exists; use --force" in err
    code, _, err = run("flower", "app", app, "--global", fed / "global", "--set", "epochs=0", "--force")
    assert code == 2 and "epochs must be an integer >= 1, not 0" in err
    code, out, _ = run("flower", "app", "--help")
    assert code == 0 and "Examples:" in out and "forgevla flower app " in out


# --- a real deployment ------------------------------------------------------------------------------


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_for_port(port: int, proc: subprocess.Popen[bytes], log: Path, limit_s: float = 60) -> None:
    deadline = time.monotonic() + limit_s
    while time.monotonic() < deadline:
        assert proc.poll() is None, f"flower-superlink exited:\n{log.read_text()[-3000:]}"
        with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), timeout=1):
            return
        time.sleep(0.3)
    raise AssertionError(f"flower-superlink did not listen on {port}:\n{log.read_text()[-3000:]}")


def stop(procs: list[subprocess.Popen[bytes]]) -> None:
    """SIGTERM each process group (by its leader's PID: the apps Flower spawned go with it), then SIGKILL."""
    for proc in procs:
        if proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGTERM)
    for proc in procs:
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=15)
        with contextlib.suppress(ProcessLookupError):  # children left in a group whose leader is gone
            os.killpg(proc.pid, signal.SIGKILL)


@contextlib.contextmanager
def processes() -> Iterator[list[subprocess.Popen[bytes]]]:
    procs: list[subprocess.Popen[bytes]] = []
    try:
        yield procs
    finally:
        stop(procs)


def flower_env(home: Path) -> dict[str, str]:
    home.mkdir(parents=True, exist_ok=True)
    env = {k: v for k, v in os.environ.items() if not k.startswith("FLWR_")}
    path = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH", "")) if p)
    # the SuperLink and SuperNodes start flower-superexec, flwr-serverapp and flwr-clientapp from PATH
    bins = os.pathsep.join([str(Path(sys.executable).parent), env.get("PATH", "")])
    env.update(FLWR_ENV, FLWR_HOME=str(home), PYTHONPATH=path, PATH=bins, OMP_NUM_THREADS="1")
    return env


def test_deployment_equals_the_file_workflow(fed: Path, files: Path, tmp_path: Path) -> None:
    """flower-superlink + two flower-supernode (--insecure, 127.0.0.1) + flwr run, ROUNDS rounds."""
    bin_dir = Path(sys.executable).parent
    for exe in ("flower-superlink", "flower-supernode", "flwr"):
        if not (bin_dir / exe).is_file():
            pytest.skip(f"{exe} is not installed beside {sys.executable}")
    glob = tmp_path / "global"
    shutil.copytree(fed / "global", glob)
    port = free_port()
    app = tmp_path / "app"
    code, _, err = run("-q", "flower", "app", app, "--global", glob, "--rounds", str(ROUNDS), "--superlink",
                       f"127.0.0.1:{port}", "--set", f"max-steps={STEPS}", "--set", f"batch-size={BATCH}",
                       "--set", "round-timeout=120")  # fmt: skip
    assert code == 0, err
    logs = {name: tmp_path / f"{name}.log" for name in ("superlink", "site-a", "site-b", "run")}
    with processes() as procs:

        def start(name: str, *args: str, home: Path | None = None) -> subprocess.Popen[bytes]:
            proc = subprocess.Popen(
                [str(bin_dir / args[0]), *args[1:]],
                cwd=tmp_path,
                env=flower_env(home or tmp_path / f"home-{name}"),
                stdout=logs[name].open("wb"),
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
            procs.append(proc)
            return proc

        superlink = start("superlink", "flower-superlink", "--insecure", "--host", "127.0.0.1", "--port", str(port),
                          "--disable-runtime-dependency-installation")  # fmt: skip
        wait_for_port(port, superlink, logs["superlink"])
        for site in SITES:
            node_config = f"triplets='{fed / f'site-{site}'}' global='{fed / 'global'}' client='{site}' threads=1"
            start(f"site-{site}", "flower-supernode", "--insecure", "--superlink", f"127.0.0.1:{port}", "--port",
                  str(free_port()), "--node-config", node_config)  # fmt: skip
        # the flwr CLI reads the connection `forgevla flower app` wrote into the app's .flwr/
        flwr = start("run", "flwr", "run", str(app), "forgevla", "--stream", home=app / ".flwr")
        deadline = time.monotonic() + 240
        target = glob / f"global-{ROUNDS:04d}.pt"
        while time.monotonic() < deadline and flwr.poll() is None:
            time.sleep(0.5)

        def tails() -> str:
            return "\n".join(f"--- {n}\n{p.read_text(errors='replace')[-2500:]}" for n, p in logs.items())

        assert flwr.poll() is not None, f"flwr run did not finish in time\n{tails()}"
        assert target.is_file(), f"no {target.name}\n{tails()}"
    for r in range(1, ROUNDS + 1):
        diff = assert_same_global(glob / f"global-{r:04d}.pt", files / f"global-{r:04d}.pt")
        print(f"round {r}: max |flower - files| = {diff:.3g}")
    assert load_checkpoint(target).parent_sha256 == load_checkpoint(files / target.name).parent_sha256
    # a checkpoint like any other: `forgevla evaluate` reads it
    code, out, err = run("-q", "evaluate", target, "--offline", fed / "site-a", "--out", tmp_path / "e.json", "--json")
    assert code == 0 and json.loads(out), err
    for site in SITES:
        text = logs[f"site-{site}"].read_text(errors="replace")
        assert "Traceback" not in text, text[-3000:]
