"""Runs one seed's grid: data once, one initial checkpoint, then per method E rounds and the evaluation.

Every artefact is a file written atomically (datasets, update files, checkpoints, per-method results),
and each step starts by looking for its output, so a killed run continues where it stopped. The rounds
go through the same library functions as `forgevla local-round` and `forgevla aggregate`, through real
update files."""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

from forgevla_cli.errors import UsageError
from forgevla_cli.experiment.config import LEGACY, ExperimentConfig, Method, seed_episodes, state_layout, task_list
from forgevla_cli.experiment.partition import client_plan, task_sequence
from forgevla_cli.experiment.runlog import round_seconds, started
from forgevla_cli.federated.checkpoint import GlobalCheckpoint, checkpoint_path
from forgevla_cli.fsutil import FolderBusy, atomic_write_json, folder_lock

LOCK = ".forgevla-experiment.lock"
ROUND_DIAGNOSTICS = ("fedavg_norm", "result_norm", "norm_ratio", "mean_pairwise_cosine", "server_step_norm")
"""What each federated round's report says about the aggregation, kept per round in result.json."""
RESULT_NEUTRAL = {"workers", "methods", "fedprox_mu", "server_lrs", "variants", "seeds"}
"""Config keys a resumed run may change: parallelism, which methods run (adding one to a finished
grid does not change the others' results) and which seeds (each seed's folder checks its own)."""


def data_seed(cfg: ExperimentConfig) -> int:
    """The seed of the data and the round-0 model (the first seed's under ``vary = "training"``)."""
    return cfg.seed if cfg.data_seed is None else cfg.data_seed


def _seeds(cfg: ExperimentConfig) -> dict[str, int]:
    """`forgevla simulate` seeds: disjoint episode seeds for the seed set, held-out set and each client."""
    base = 100 * data_seed(cfg)
    return {
        "seed-set": base + 1,
        "held-out": base + 2,
        **{f"client-{c:02d}": base + 10 + c for c in range(cfg.clients)},
    }


def run_locked(out: Path, body: Callable[[], dict[str, Any]]) -> dict[str, Any]:
    """``body()`` under the run folder's lock; a second run on the folder at once is refused."""
    out.mkdir(parents=True, exist_ok=True)
    try:
        with folder_lock(out, LOCK):
            return body()
    except FolderBusy as err:
        raise UsageError(str(err)) from err


def check_folder_config(out: Path, cfg: ExperimentConfig) -> None:
    """Refuse a folder that holds another experiment (keys a newer forgevla added compare at their
    defaults, so an older folder stays resumable); record the config in a new one."""
    path = out / "config.json"
    mine = json.loads(json.dumps(asdict(cfg)))
    if not path.exists():
        atomic_write_json(path, mine)
        return
    defaults = json.loads(json.dumps(asdict(ExperimentConfig(suite=cfg.suite))))
    theirs = {**{k: v for k, v in defaults.items() if k != "suite"}, **LEGACY, **json.loads(path.read_text())}
    # the state by the layout it names: "" (the suite's default) and the default's name are one choice
    theirs["state"] = state_layout({**theirs, "suite": cfg.suite})
    mine = {**mine, "state": state_layout(cfg)}
    if {k: v for k, v in theirs.items() if k not in RESULT_NEUTRAL} != {
        k: v for k, v in mine.items() if k not in RESULT_NEUTRAL
    }:
        diff = sorted(k for k in set(mine) | set(theirs) if mine.get(k) != theirs.get(k) and k not in RESULT_NEUTRAL)
        raise UsageError(f"{out}: holds an experiment with another config ({', '.join(diff)}); use another --out")


def simulate_failure(folder: Path, report: dict[str, Any]) -> str:
    """One line for a data folder whose simulation lost episodes: how many, and the first one's error
    (a worker timeout and a broken expert call for different fixes)."""
    first = next(e for e in report["episodes"] if e["status"] == "failed")
    return (
        f"{folder}: {report['episodes_failed']} simulated episode(s) failed, the first "
        f"(episode {first['index']}, task {first['task']}): {first['error']}; the same command resumes"
    )


class Experiment:
    """One seed's grid in ``out``; ``shared`` is the folder whose data and round-0 model it uses (the
    first seed's under ``vary = "training"``; default: its own)."""

    def __init__(
        self,
        cfg: ExperimentConfig,
        out: Path,
        log: Callable[[str], None] | None = None,
        shared: Path | None = None,
        alone: bool = False,
    ) -> None:
        self.cfg = cfg
        self.out = out
        self.base = shared or out
        self.alone = alone  # beside the process that writes ``shared``: wait for it, never write it too
        self._log = log
        self._t0 = time.perf_counter()
        self._data: dict[str, Any] = {}

    # -- plumbing -------------------------------------------------------------------------------------
    def log(self, message: str) -> None:
        line = f"[{time.perf_counter() - self._t0:7.0f}s] {message}"
        if self._log is not None:
            self._log(line)
        with (self.out / "experiment.log").open("a") as f:
            f.write(time.strftime("%Y-%m-%d %H:%M:%S ") + message + "\n")

    @property
    def clients(self) -> list[str]:
        return [f"client-{c:02d}" for c in range(self.cfg.clients)]

    def run(self, only: tuple[str, ...] = ()) -> dict[str, Any]:
        return run_locked(self.out, lambda: self._run(only))

    def _run(self, only: tuple[str, ...]) -> dict[str, Any]:
        check_folder_config(self.out, self.cfg)
        self.log(started(f"seed {self.cfg.seed}, data and round 0 from seed {data_seed(self.cfg)}"))
        known = {m.name for m in self.cfg.grid()} | set(self.cfg.methods)
        unknown = sorted(set(only) - known)
        if unknown:
            raise UsageError(f"--only {', '.join(unknown)}: not in this experiment (it has {', '.join(sorted(known))})")
        grid = [
            m
            for m in self.cfg.grid()
            if not only or m.name in only or (m.name.startswith("fedprox-") and "fedprox" in only)
        ]
        if all((self.method_dir(m) / "result.json").exists() for m in grid):
            # a finished seed needs neither its data nor its round-0 model (both gitignored: a fresh
            # checkout of committed results would otherwise simulate and train them again for nothing)
            for method in grid:
                self.log(f"{method.name}: done earlier")
        else:
            if self.alone and self.base != self.out and not checkpoint_path(self.base / "init", 0).exists():
                raise UsageError(
                    f'{self.out}: reads {self.base.name}\'s data and round-0 model (vary = "training"), not '
                    f"written yet: run that seed first, until {self.base / 'init'} holds its round-0 model"
                )
            # a grid left with only server-alone rows to run needs no site's data (a committed grid's
            # control added to it simulates the seed set and held-out set alone)
            sites = any(m.control != "server-alone" for m in grid if not (self.method_dir(m) / "result.json").exists())
            self.make_data(sites)
            if sites:
                self.make_labels()
            init = self.make_init()
            for method in grid:
                self.run_method(method, init)
        from forgevla_cli.experiment.report import finished_rows, write_report

        results = finished_rows(self.cfg, self.out)
        summary = write_report(self.cfg, self.out, {self.cfg.seed: results}, run_info(self.out))
        self.log(f"done: {self.out / 'results.json'}, {self.out / 'RESULTS.md'}")
        return summary

    # -- data -----------------------------------------------------------------------------------------
    def make_data(self, sites: bool = True) -> None:
        """The seed set, the held-out set and (``sites``) every client's episodes, each simulated once."""
        from forgevla_cli.dataset.format import EPISODES
        from forgevla_cli.jobs.simulate import SimulateOptions, simulate

        cfg = self.cfg
        tasks = task_list(cfg)
        seeds = _seeds(cfg)
        per_client_task = cfg.episodes_per_task - seed_episodes(cfg)
        # the partition runs over positions in the task list; simulate wants the suite's indices
        plans = [
            {tasks[i]: n for i, n in plan.items()}
            for plan in client_plan(len(tasks), cfg.clients, cfg.tasks_per_client, per_client_task)
        ]
        jobs: list[tuple[str, tuple[int, ...]]] = [
            ("seed-set", tuple(tasks) * seed_episodes(cfg)),
            ("held-out", tuple(tasks) * cfg.held_out_per_task),
        ]
        if sites:
            jobs += [(name, task_sequence(plan)) for name, plan in zip(self.clients, plans, strict=True)]
        partition = {
            name: {str(t): n for t, n in sorted(plan.items())} for name, plan in zip(self.clients, plans, strict=True)
        }
        atomic_write_json(self.base / "partition.json", partition)
        for name, seq in jobs:
            folder = self.base / "data" / name
            if (folder / EPISODES).exists() and _episodes(folder) >= len(seq):
                continue
            self.log(f"simulate {name}: {len(seq)} expert episodes of tasks {sorted(set(seq))}")
            report = simulate(
                SimulateOptions(
                    cfg.suite, seq, len(seq), folder, seed=seeds[name], annotated=True, state=cfg.state or None
                ),
                cfg.workers,
            ).to_dict()
            if report["episodes_failed"]:
                raise UsageError(simulate_failure(folder, report))

    def client_folder(self, name: str) -> Path:
        """A client's triplets: the simulator's labels, or under ``labels = "classifier"`` what
        ``forgevla annotate`` accepted of them (the seed and held-out sets keep their true labels)."""
        if self.cfg.labels == "classifier" and name in self.clients:
            return self.base / "annotated" / name
        return self.base / "data" / name

    def make_labels(self) -> None:
        """``labels = "classifier"``: train the classifier on the seed set and annotate every client's
        episodes with it, as the sites would (low-confidence episodes rejected); each client's accuracy
        against the simulator's labels goes to ``annotation.json``."""
        from forgevla_cli.dataset.reader import is_dataset, open_dataset
        from forgevla_cli.jobs.annotate import AnnotateOptions, annotate
        from forgevla_cli.logs.extract import ExtractOptions
        from forgevla_cli.models.classifier import load_classifier

        if self.cfg.labels != "classifier":
            return
        clf = self.base / "classifier.pt"
        if not clf.exists():
            self.train_label_classifier(clf)
        classifier = load_classifier(clf)
        record_path = self.base / "annotation.json"
        record: dict[str, Any] = json.loads(record_path.read_text()) if record_path.exists() else {}
        for name in self.clients:
            if name in record:
                continue
            source = self.base / "data" / name
            ds = open_dataset(source)
            truth = {row["source"]: (ds.instructions or [])[int(row["task_index"])] for row in ds.rows}
            labels = self.base / "annotated" / f"{name}.labels.json"
            atomic_write_json(labels, truth)
            out = self.client_folder(name)
            options = AnnotateOptions(min_confidence=self.cfg.min_confidence, workers=1)
            _, summary = annotate([source], out, classifier, clf, ExtractOptions(), options, labels)
            record[name] = {
                k: summary.get(k) for k in ("episodes", "accepted", "rejected", "accuracy", "accuracy_accepted")
            }
            record[name]["has_data"] = is_dataset(out) and len(open_dataset(out)) > 0
            atomic_write_json(record_path, record)
            acc = summary.get("accuracy")
            self.log(
                f"annotate {name}: {summary['accepted']}/{summary['episodes']} accepted"
                + (f", accuracy {acc:.2f}" if acc is not None else "")
            )

    def train_label_classifier(self, path: Path) -> None:
        from forgevla_cli.jobs.train_classifier import load_seed
        from forgevla_cli.logs.extract import ExtractOptions
        from forgevla_cli.models.backbones import parse_backbone
        from forgevla_cli.models.classifier import save_classifier
        from forgevla_cli.sim.suites import get_suite
        from forgevla_cli.training.classifier import TrainOptions, train_classifier

        suite = get_suite(self.cfg.suite)
        names = [suite.task(t).instruction for t in task_list(self.cfg)]
        seed_set = load_seed([self.base / "data" / "seed-set"], names, None, ExtractOptions())
        options = TrainOptions(parse_backbone("compact"), epochs=self.cfg.classifier_epochs, seed=data_seed(self.cfg))
        result = train_classifier(seed_set, options)
        save_classifier(path, result.payload)
        atomic_write_json(path.with_suffix(".json"), result.report)
        self.log(f"classifier: {path} (validation accuracy {result.report.get('val_accuracy')})")

    @property
    def active_clients(self) -> list[str]:
        """The clients with training data (under ``labels = "classifier"`` one whose every episode was
        rejected sits the rounds out, as a site with nothing accepted would)."""
        path = self.base / "annotation.json"
        if self.cfg.labels != "classifier" or not path.exists():
            return self.clients
        record = json.loads(path.read_text())
        return [c for c in self.clients if record.get(c, {}).get("has_data", True)]

    def make_init(self, warm: bool = True) -> Path:
        """The round-0 model every row starts from: warm-started on the seed set (``pretrain_epochs``),
        or (``warm=False``, the data-free twins' cold row) the same initial model untrained."""
        from forgevla_cli.federated.checkpoint import save_checkpoint
        from forgevla_cli.jobs.init import init_checkpoint
        from forgevla_cli.models.backbones import parse_backbone
        from forgevla_cli.sim.suites import get_suite

        path = checkpoint_path(self.base / ("init" if warm else "init-cold"), 0)
        if not path.exists():
            instructions = [t.instruction for t in get_suite(self.cfg.suite).tasks]
            overrides = {k: v for k, v in self.cfg.policy.items() if k != "cameras"}
            ckpt = init_checkpoint(
                instructions,
                self.base / "data" / "seed-set",
                parse_backbone("compact"),
                camera=self.cfg.policy.get("cameras"),
                seed=data_seed(self.cfg),
                pretrain=self._pretrain() if warm else None,
                **overrides,
            )
            save_checkpoint(path, ckpt)
            self.log(f"init: {path}")
        return path

    def _pretrain(self) -> Any:
        """The warm start of round 0 on the seed set (``pretrain_epochs``), or None."""
        from forgevla_cli.training.options import round_options

        c = self.cfg
        if not c.pretrain_epochs:
            return None
        return round_options(
            {
                "epochs": c.pretrain_epochs,
                "lr_encoder": c.pretrain_lr,
                "lr_decoder": c.pretrain_lr,
                "seed": data_seed(c),
            }
        )

    def carried(self, folder: Path, client: str, r: int, ckpt: GlobalCheckpoint, sha: str) -> Any:
        """A site's optimiser state for round ``r`` (``carry_optimizer``) of the federation of ``ckpt``
        (of sha256 ``sha``), from its file (so that a resumed run continues it exactly); None when the
        config does not carry it."""
        from forgevla_cli.jobs.local_round import load_carried

        if not self.cfg.carry_optimizer:
            return None
        return load_carried(folder / "sites" / f"{client}.optimizer.pt", r, client, ckpt.federation_origin(sha))

    def data(self, name: str, ckpt: GlobalCheckpoint) -> Any:
        """A dataset's samples, decoded once per run (every method starts from the same normalisation)."""
        from forgevla_cli.models.policy import policy_from_checkpoint
        from forgevla_cli.training.policy import site_data

        if name not in self._data:
            self._data[name] = site_data(ckpt, self.client_folder(name), policy_from_checkpoint(ckpt))
        return self._data[name]

    # -- methods --------------------------------------------------------------------------------------
    def method_dir(self, method: Method) -> Path:
        return self.out / "methods" / method.name

    def run_method(self, method: Method, init: Path) -> None:
        from forgevla_cli.federated.checkpoint import load_checkpoint, save_checkpoint

        folder = self.method_dir(method)
        if (folder / "result.json").exists():
            self.log(f"{method.name}: done earlier")
            return
        if method.ratio_of:
            method = self.with_measured_lr(method)
        if not method.warm_start:
            init = self.make_init(warm=False)
        if method.control == "local-only":
            self.local_only(method, folder, init)
            return
        start = checkpoint_path(folder / "global", 0)
        if not start.exists():
            save_checkpoint(start, load_checkpoint(init))
        t0 = time.perf_counter()
        for r in range(self.final_round(method)):
            nxt = checkpoint_path(folder / "global", r + 1)
            if nxt.exists():
                continue
            if method.centralized:
                self.central_round(method, folder, r)
            elif method.control == "server-alone":
                self.server_alone_round(method, folder, r)
            else:
                self.federated_round(method, folder, r)
        train_s = time.perf_counter() - t0
        logged = round_seconds((self.out / "experiment.log").read_text(), method.name, self.cfg.rounds)
        self.evaluate(method, folder, train_s if logged is None else logged)

    def final_round(self, method: Method) -> int:
        """The round a row's evaluated checkpoint is from: the last, or 0 for a server-alone row without a
        seed step (the warm start is all the server has)."""
        return 0 if method.control == "server-alone" and not method.server_epochs else self.cfg.rounds

    def with_measured_lr(self, method: Method) -> Method:
        """``method`` at a server learning rate of its ``ratio_of`` row's mean norm ratio in this seed
        (the aggregation's step over FedAvg's, before the server's seed step)."""
        from dataclasses import replace

        source = self.out / "methods" / method.ratio_of / "result.json"
        if not source.exists():
            raise UsageError(
                f"{method.name}: takes {method.ratio_of}'s measured norm ratio; run {method.ratio_of} first"
            )
        ratios = [r["norm_ratio"] for r in json.loads(source.read_text())["rounds"] if r.get("norm_ratio") is not None]
        if not ratios:
            raise UsageError(f"{source}: no round reports a norm ratio")
        lr = sum(ratios) / len(ratios)
        self.log(f"{method.name}: server lr {lr:.4g}, {method.ratio_of}'s mean norm ratio over {len(ratios)} rounds")
        return replace(method, server_lr=float(lr))

    def _options(self, method: Method, seed: int, r: int) -> Any:
        """The local training options of global round ``r`` (0-based) for ``method``."""
        from forgevla_cli.training.options import round_options
        from forgevla_cli.validate import seed64

        c = self.cfg
        return round_options(
            {
                **asdict(c),
                "lr_encoder": c.lr_encoder * method.lr_scale,
                "lr_decoder": c.lr_decoder * method.lr_scale,
                "epochs": c.local_epochs,
                "alpha_cp": method.alpha_cp,
                "prox_mu": method.prox_mu,
                "seed": seed64(seed),  # derived from the config's seed: folded into torch's range
                **c.round_schedule(r),
            }
        )

    def federated_round(self, method: Method, folder: Path, r: int, only: str | None = None) -> None:
        """Round ``r`` of ``method`` in ``folder``: every active site's local round, then the server step;
        ``only``: that one site, alone (a local-only row's own chain: FedAvg of one update at server lr 1
        is the site's own model)."""
        from forgevla_cli.federated.aggregate import NothingValid
        from forgevla_cli.federated.checkpoint import checkpoint_sha256, load_checkpoint
        from forgevla_cli.federated.options import aggregate_options
        from forgevla_cli.federated.update import save_update
        from forgevla_cli.jobs.aggregate import NoValidUpdate, server_step
        from forgevla_cli.jobs.local_round import local_round, save_carried

        path = checkpoint_path(folder / "global", r)
        ckpt, sha = load_checkpoint(path), checkpoint_sha256(path, verify=True)
        updates = folder / "updates" / f"{r:04d}"
        t0 = time.perf_counter()
        files = []
        for c, name in enumerate(self.clients):
            if name not in self.active_clients or (only is not None and name != only):
                continue
            file = updates / f"{name}.pt"
            files.append(file)
            if file.exists():
                continue
            seed = self.cfg.seed * 100_000 + 1000 * r + c
            carried = self.carried(folder, name, r, ckpt, sha)
            options = self._options(method, seed, r)
            update, _ = local_round(ckpt, sha, self.data(name, ckpt), options, name, None, None, carried)
            if carried is not None:
                save_carried(folder / "sites" / f"{name}.optimizer.pt", carried, r)
                for note in carried.notes():
                    self.log(f"{method.name} round {r + 1}: note: {name}'s optimiser state: {note}")
            save_update(file, update)

        def left_out(rejected: list[tuple[str, str]]) -> None:
            for bad, reason in rejected:
                self.log(f"{method.name} round {r + 1}: left out {bad}: {reason}")

        lr = self.cfg.server_lr if method.server_lr is None else method.server_lr
        options = aggregate_options(
            {**asdict(self.cfg), "strategy": method.strategy, "server_opt": method.server_opt, "server_lr": lr}
        )
        refine = self._server_refine(method, folder, r) if method.server_epochs else None
        try:
            done = server_step(path, ckpt, sha, files, options, skip_invalid=True, on_rejected=left_out, refine=refine)
        except (NothingValid, NoValidUpdate) as err:
            raise UsageError(f"{method.name} round {r + 1}: no valid update") from err
        for note in done.report.get("server_refine", {}).get("state_notes", []):
            self.log(f"{method.name} round {r + 1}: note: {note}")
        loss = _mean_metric(done.report, "task_loss")
        who = method.name if only is None else f"{method.name} {only}"
        self.log(f"{who} round {r + 1}/{self.cfg.rounds}: task loss {loss:.4f} ({time.perf_counter() - t0:.0f} s)")

    def server_alone_round(self, method: Method, folder: Path, r: int) -> None:
        """Round ``r`` of the server-alone control: no site update, the server's seed step alone, through
        the same function as ``forgevla aggregate --seed-set`` without update files."""
        from forgevla_cli.federated.checkpoint import checkpoint_sha256, load_checkpoint
        from forgevla_cli.federated.options import aggregate_options
        from forgevla_cli.jobs.aggregate import server_step

        path = checkpoint_path(folder / "global", r)
        ckpt, sha = load_checkpoint(path), checkpoint_sha256(path, verify=True)
        t0 = time.perf_counter()
        options = aggregate_options({**asdict(self.cfg), "strategy": "fedavg", "server_opt": "sgd", "server_lr": 1.0})
        done = server_step(path, ckpt, sha, [], options, refine=self._server_refine(method, folder, r))
        loss = done.report["server_refine"]["task_loss"]
        self.log(
            f"{method.name} round {r + 1}/{self.cfg.rounds}: task loss {loss:.4f} ({time.perf_counter() - t0:.0f} s)"
        )

    def local_only(self, method: Method, folder: Path, init: Path) -> None:
        """Each active site alone from round 0: the same rounds of the same local epochs (its optimiser
        state carried as in the federation), no other site and no server step; every site's final model
        rolled out on all tasks."""
        from forgevla_cli.federated.checkpoint import load_checkpoint, save_checkpoint

        t0 = time.perf_counter()
        for name in self.active_clients:
            site = folder / "sites-alone" / name
            start = checkpoint_path(site / "global", 0)
            if not start.exists():
                save_checkpoint(start, load_checkpoint(init))
            for r in range(self.cfg.rounds):
                if not checkpoint_path(site / "global", r + 1).exists():
                    self.federated_round(method, site, r, only=name)
        self.evaluate_local_only(method, folder, time.perf_counter() - t0)

    def _server_refine(self, method: Method, folder: Path, r: int) -> Any:
        """The server's training of the aggregate on the public seed set (``server_epochs``), through
        the same function as ``forgevla aggregate --seed-set``."""
        from forgevla_cli.jobs.aggregate import seed_set_refine

        state = folder / "sites" / "server.optimizer.pt" if self.cfg.carry_optimizer else None
        options = self._options(method, self.cfg.seed * 100_000 + 1000 * r + 999, r)
        return seed_set_refine(self.base / "data" / "seed-set", method.server_epochs, state, r, options)

    def central_round(self, method: Method, folder: Path, r: int) -> None:
        from forgevla_cli.federated.checkpoint import (
            checkpoint_sha256,
            load_checkpoint,
            next_checkpoint_path,
            publish_checkpoint,
        )
        from forgevla_cli.jobs.local_round import save_carried
        from forgevla_cli.models.policy import policy_from_checkpoint, stored_params
        from forgevla_cli.training.options import for_round
        from forgevla_cli.training.policy import concat_data, train_round

        path = checkpoint_path(folder / "global", r)
        ckpt, sha = load_checkpoint(path), checkpoint_sha256(path)
        if "union" not in self._data:
            # the pool of every site's data; with a server seed step, the public seed set too (the
            # federated methods train on it, so the centralized reference does)
            names = self.active_clients + (["seed-set"] if self.cfg.server_epochs else [])
            self._data["union"] = concat_data([self.data(n, ckpt) for n in names])
        data = self._data["union"]
        t0 = time.perf_counter()
        model = policy_from_checkpoint(ckpt)
        options = for_round(self._options(method, self.cfg.seed * 100_000 + 1000 * r, r), r)
        carried = self.carried(folder, "all", r, ckpt, sha)  # the same recipe as the sites'
        metrics, _ = train_round(model, data, list(ckpt.instructions), ckpt.bank, options, None, carried)
        if carried is not None:
            save_carried(folder / "sites" / "all.optimizer.pt", carried, r)
            for note in carried.notes():
                self.log(f"{method.name} round {r + 1}: note: the optimiser state: {note}")
        result = ckpt.next_round(sha, params=stored_params(model))
        target = next_checkpoint_path(path, r)
        report = {
            "round": r + 1,
            "strategy": "centralized",
            "clients": [{"client": "all", "num_samples": len(data), "metrics": metrics}],
        }
        publish_checkpoint(target, result, report)
        self.log(
            f"{method.name} round {r + 1}/{self.cfg.rounds}: task loss {metrics['task_loss']:.4f} "
            f"({time.perf_counter() - t0:.0f} s)"
        )

    # -- evaluation -----------------------------------------------------------------------------------
    def describe(self, method: Method, train_s: float, model: Any) -> dict[str, Any]:
        """The row's settings in its result.json."""
        return {
            "method": method.name,
            "cp": method.cp,
            "ag": method.ag,
            "prox_mu": method.prox_mu,
            "centralized": method.centralized,
            "server_opt": method.server_opt,
            "server_lr": self.cfg.server_lr if method.server_lr is None else method.server_lr,
            "base": method.base or method.name,
            "lr_scale": method.lr_scale,
            "server_epochs": method.server_epochs,
            "warm_start": method.warm_start,
            **({"control": method.control} if method.control else {}),
            **({"server_lr_from": f"{method.ratio_of}'s mean norm ratio"} if method.ratio_of else {}),
            "rollout_seed": self.cfg.rollout_seed(),
            "train_s": round(train_s, 1),
            "params": sum(p.numel() for p in model.parameters()),
            "trainable_params": sum(p.numel() for p in model.parameters() if p.requires_grad),
        }

    def rollouts(self, checkpoint: Path, out: Path) -> dict[str, Any]:
        """``forgevla evaluate`` of ``checkpoint`` on the grid's tasks from this seed's starting
        conditions, kept in ``out`` (a resumed run reads it back)."""
        from forgevla_cli.jobs.evaluate import EvalOptions, evaluate

        if out.exists():
            return dict(json.loads(out.read_text()))
        cfg = self.cfg
        options = EvalOptions(
            cfg.suite,
            tuple(task_list(cfg)),
            cfg.eval_episodes_per_task,
            cfg.rollout_seed(),
            cfg.ks,
            init_states=cfg.init_states or None,
        )
        ev = evaluate(str(checkpoint), options, cfg.workers)
        atomic_write_json(out, ev)
        return ev

    def evaluate(self, method: Method, folder: Path, train_s: float) -> None:
        from forgevla_cli.federated.checkpoint import load_checkpoint
        from forgevla_cli.jobs.diagnose import diagnose
        from forgevla_cli.models.policy import policy_from_checkpoint
        from forgevla_cli.training.policy import action_error

        cfg = self.cfg
        final = checkpoint_path(folder / "global", self.final_round(method))
        ckpt = load_checkpoint(final)
        model = policy_from_checkpoint(ckpt)
        result = {**self.describe(method, train_s, model), "checkpoint": str(final.relative_to(self.out))}
        if cfg.labels == "classifier":  # the data this row trained on: what the classifier labelled
            result["annotation"] = json.loads((self.base / "annotation.json").read_text())
        held = self.data("held-out", ckpt)
        result["action_error"] = action_error(model, held, list(ckpt.instructions))
        result["rounds"] = [
            _round_row(r, json.loads(checkpoint_path(folder / "global", r).with_suffix(".json").read_text()))
            for r in range(1, self.final_round(method) + 1)
        ]
        if cfg.diagnose:
            self.log(f"{method.name}: diagnostics on the held-out set")
            report = diagnose(
                ckpt,
                self.base / "data" / "held-out",
                folder / "diagnose",
                cfg.tsne_points,
                cfg.tsne,
                method.name,
                cfg.seed,
            )
            result["margin"] = report["margin"]
            result["mean_nearest_distance"] = report["mean_nearest_distance"]
            result["mean_spread"] = report["mean_spread"]
        if cfg.rollouts:
            self.log(f"{method.name}: rollouts, {cfg.eval_episodes_per_task} per task")
            ev = self.rollouts(final, folder / "eval.json")
            result["success_rate"] = ev["success_rate"]
            result["pass_at_k"] = ev["pass_at_k"]
            result["per_task_success"] = [t["successes"] / t["episodes"] for t in ev["per_task"]]
            result["per_task"] = [{k: t[k] for k in ("task", "successes", "episodes")} for t in ev["per_task"]]
        self.finish(method, folder, result)

    def finish(self, method: Method, folder: Path, result: dict[str, Any]) -> None:
        atomic_write_json(folder / "result.json", result)
        sr = f", success {result['success_rate']:.2f}" if "success_rate" in result else ""
        mg = f", margin {result['margin']:.2f}" if "margin" in result else ""
        self.log(f"{method.name}: action error {result['action_error']:.4f}{mg}{sr}")

    def evaluate_local_only(self, method: Method, folder: Path, train_s: float) -> None:
        """The local-only row: every site's final model on the held-out set and rolled out on all tasks;
        the row's figures are the means over sites (success on all tasks and on the site's own tasks),
        ``per_site`` keeps each site's, ``per_task`` the rollouts summed over sites."""
        from forgevla_cli.federated.checkpoint import load_checkpoint
        from forgevla_cli.models.policy import policy_from_checkpoint
        from forgevla_cli.training.policy import action_error

        cfg = self.cfg
        partition = json.loads((self.base / "partition.json").read_text())
        per_site: list[dict[str, Any]] = []
        model: Any = None
        for name in self.active_clients:
            site = folder / "sites-alone" / name
            final = checkpoint_path(site / "global", cfg.rounds)
            ckpt = load_checkpoint(final)
            model = policy_from_checkpoint(ckpt)
            own = sorted(int(t) for t in partition[name])
            row: dict[str, Any] = {
                "client": name,
                "tasks": own,
                "checkpoint": str(final.relative_to(self.out)),
                "action_error": action_error(model, self.data("held-out", ckpt), list(ckpt.instructions)),
            }
            if cfg.rollouts:
                self.log(f"{method.name} {name}: rollouts, {cfg.eval_episodes_per_task} per task")
                ev = self.rollouts(final, site / "eval.json")
                row["success_rate"] = ev["success_rate"]
                row["own_success_rate"] = sum(
                    t["successes"] / t["episodes"] for t in ev["per_task"] if t["task"] in own
                ) / max(1, sum(1 for t in ev["per_task"] if t["task"] in own))
                row["pass_at_k"] = ev["pass_at_k"]
                row["per_task"] = [{k: t[k] for k in ("task", "successes", "episodes")} for t in ev["per_task"]]
            per_site.append(row)
        n = len(per_site)
        result = {**self.describe(method, train_s, model), "sites": n, "per_site": per_site}
        result["action_error"] = sum(r["action_error"] for r in per_site) / n
        if cfg.rollouts:
            result["success_rate"] = sum(r["success_rate"] for r in per_site) / n
            result["own_success_rate"] = sum(r["own_success_rate"] for r in per_site) / n
            result["pass_at_k"] = {k: sum(r["pass_at_k"][k] for r in per_site) / n for k in per_site[0]["pass_at_k"]}
            tasks = [t["task"] for t in per_site[0]["per_task"]]
            result["per_task"] = [
                {
                    "task": task,
                    "successes": sum(r["per_task"][i]["successes"] for r in per_site),
                    "episodes": sum(r["per_task"][i]["episodes"] for r in per_site),
                }
                for i, task in enumerate(tasks)
            ]
            result["per_task_success"] = [t["successes"] / t["episodes"] for t in result["per_task"]]
        self.finish(method, folder, result)


def _round_row(r: int, report: dict[str, Any]) -> dict[str, Any]:
    """One round's losses and aggregation diagnostics for result.json (a server-alone round's losses are
    its seed step's; the step ratio after the seed step beside the aggregation's)."""
    refine = report.get("server_refine", {})
    if report["clients"]:
        row: dict[str, Any] = {"round": r, **{k: _mean_metric(report, k) for k in ("loss", "task_loss", "cp_loss")}}
    else:
        row = {"round": r, **{k: refine[k] for k in ("loss", "task_loss", "cp_loss") if k in refine}}
    row.update({k: report[k] for k in ROUND_DIAGNOSTICS if k in report})
    for key in ("norm_ratio_after_seed_step", "seed_step_norm", "round_step_norm"):
        if refine.get(key) is not None:
            row[key] = refine[key]
    return row


def run_info(out: Path) -> dict[str, Any]:
    """The wall time (from ``out/experiment.log``) and the machine, for the report."""
    from forgevla_cli.experiment.runlog import machine, wall_time

    log = out / "experiment.log"
    return {**wall_time(log.read_text() if log.exists() else ""), "machine": machine()}


def _episodes(folder: Path) -> int:
    from forgevla_cli.dataset.reader import open_dataset

    return len(open_dataset(folder))


def _mean_metric(report: dict[str, Any], key: str) -> float:
    """Sample-weighted mean of a metric over the round's clients."""
    rows = [(c["num_samples"], c["metrics"].get(key)) for c in report["clients"] if c["metrics"].get(key) is not None]
    n = sum(w for w, _ in rows)
    return sum(w * v for w, v in rows) / n if n else float("nan")


def stderr_log(line: str) -> None:
    print(line, file=sys.stderr, flush=True)
