"""The Flower strategy: sites sampled per round, replies aggregated by ``forgevla aggregate``'s steps.

``aggregate_train`` writes each reply as the update file ``forgevla local-round`` would have written, then
calls :func:`~forgevla_cli.federated.aggregate.gather` (metadata and layout checks) and
:func:`~forgevla_cli.federated.aggregate.aggregate` (value checks, adaptive aggregation or FedAvg, bank
refresh) on those files, and saves the result as the next ``global-NNNN.pt`` with its report. The update
files are memory-mapped by the aggregation, as in the file workflow. A reply that fails any check is
dropped with a log line; a round left with no valid update keeps the global model.

Client sampling: each round ``K = max(floor(fraction_train * N), min_train_nodes)`` of the N connected
sites are drawn uniformly (seeded by the run's seed and the round). Each site then takes part with
probability ``p = K / N``, and the aggregation uses the weights ``w_i / p`` of the paper's appendix
(:func:`~forgevla_cli.federated.algebra.sample_weights`), with ``w_i = n_i / population-samples``: unbiased.
Without ``population-samples`` the total is estimated as ``sum n_i / p`` (a ratio estimator, biased when
the sites' sizes differ).
"""

from __future__ import annotations

import random
import re
import time
from collections.abc import Iterable
from dataclasses import asdict
from logging import ERROR, INFO, WARNING
from pathlib import Path
from typing import Any

from flwr.app import ArrayRecord, ConfigRecord, Message, MessageType, MetricRecord, MetricRecordValues
from flwr.serverapp import Grid
from flwr.serverapp.strategy import FedAvg
from flwr.supercore import log

from forgevla_cli.errors import ForgevlaError, UsageError
from forgevla_cli.federated.aggregate import NothingValid
from forgevla_cli.federated.checkpoint import checkpoint_sha256, load_checkpoint, next_checkpoint_path, resolve_global
from forgevla_cli.federated.options import AggregateOptions, aggregate_options
from forgevla_cli.federated.update import save_update
from forgevla_cli.integrations.flower.records import (
    round_content,
    static_sha256,
    update_from_content,
)
from forgevla_cli.integrations.flower.settings import RunSettings
from forgevla_cli.jobs.aggregate import REFINE_STATE, NoValidUpdate, seed_set_refine, server_step
from forgevla_cli.training.options import round_options

NODE_POLL_S = 1.0


def sample_count(connected: int, fraction: float, minimum: int) -> int:
    """How many of the connected sites a round trains on (Flower's FedAvg rule, at least one)."""
    return min(connected, max(int(connected * fraction), minimum, 1))


def _file_name(client: str, node_id: int) -> str:
    return f"{re.sub(r'[^A-Za-z0-9._-]+', '_', client)[:64]}-{node_id}.pt"


class ForgevlaStrategy(FedAvg):
    """Holds the current global checkpoint (path, content, sha256) and advances it one file per round."""

    def __init__(self, settings: RunSettings, run_id: int = 0) -> None:
        super().__init__(
            fraction_train=settings.fraction_train,
            fraction_evaluate=0.0,
            min_train_nodes=settings.min_train_nodes,
            min_available_nodes=settings.min_nodes,
        )
        self.settings = settings
        self.path = resolve_global(settings.global_path)
        self.checkpoint = load_checkpoint(self.path)
        self.sha256 = checkpoint_sha256(self.path, verify=True)
        self.static = static_sha256(self.checkpoint)
        upcoming = next_checkpoint_path(self.path, self.checkpoint.round)
        if upcoming.exists():
            raise UsageError(f"{upcoming}: exists; start from the latest checkpoint (pass its folder as global)")
        self.updates_root = (settings.updates or self.path.parent / "flower-updates") / f"run-{run_id}"
        self.round_options = round_options(asdict(settings), self.checkpoint.config)
        self.participation: dict[int, float | None] = {}
        self.written: list[Path] = []

    def summary(self) -> None:
        s = self.settings
        log(INFO, "\t├──> forgevla: %s (alpha_ag %g), from %s (round %d)", s.strategy, s.alpha_ag, self.path,
            self.checkpoint.round)  # fmt: skip
        log(INFO, "\t├──> local rounds: %s", self.round_options)
        log(INFO, "\t└──> sampling: fraction-train %.2f, at least %d site(s) of at least %d connected",
            s.fraction_train, s.min_train_nodes, s.min_nodes)  # fmt: skip

    def global_arrays(self) -> ArrayRecord:
        """The current trainable parameters (what a round sends)."""
        return ArrayRecord(self.checkpoint.trainable_params())

    def _connected(self, grid: Grid) -> list[int]:
        """The connected sites, once at least ``min-nodes`` are (or what there is after the round timeout)."""
        deadline = time.monotonic() + self.settings.round_timeout
        nodes = sorted(grid.get_node_ids())
        while len(nodes) < self.settings.min_nodes and time.monotonic() < deadline:
            time.sleep(NODE_POLL_S)
            nodes = sorted(grid.get_node_ids())
        if len(nodes) < self.settings.min_nodes:
            log(WARNING, "only %d of min-nodes %d site(s) connected; going on with them", len(nodes),
                self.settings.min_nodes)  # fmt: skip
        return nodes

    def configure_train(
        self, server_round: int, arrays: ArrayRecord, config: ConfigRecord, grid: Grid
    ) -> Iterable[Message]:
        """Sample the sites and send each the global trainable parameters, the bank and the round's metadata."""
        nodes = self._connected(grid)
        if not nodes:
            return []
        k = sample_count(len(nodes), self.settings.fraction_train, self.settings.min_train_nodes)
        chosen = sorted(random.Random(f"{self.settings.seed}:{server_round}").sample(nodes, k))
        self.participation[server_round] = k / len(nodes) if k < len(nodes) else None
        log(INFO, "configure_train: %d of %d site(s) (participation probability %.3f)", k, len(nodes),
            k / len(nodes))  # fmt: skip
        content = round_content(self.checkpoint, self.sha256, self.static, self.round_options, server_round)
        return [
            Message(content=content, dst_node_id=node, message_type=MessageType.TRAIN, group_id=str(server_round))
            for node in chosen
        ]

    def aggregate_options(self, server_round: int) -> AggregateOptions:
        p = self.participation.get(server_round)
        settings = asdict(self.settings)
        return aggregate_options(
            {
                **settings,
                "participation_prob": p,
                "population_samples": settings["population_samples"] if p is not None else None,
            }
        )

    def _write_updates(self, server_round: int, replies: Iterable[Message]) -> tuple[list[Path], list[str]]:
        """Each reply as an update file; the files, and a reason for each reply that could not be one."""
        folder = self.updates_root / f"round-{server_round:04d}"
        paths: list[Path] = []
        dropped: list[str] = []
        for msg in replies:
            node = msg.metadata.src_node_id
            what = f"reply of node {node}"
            if msg.has_error():
                dropped.append(f"{what}: the site failed: {msg.error.reason}")
                continue
            try:
                update = update_from_content(msg.content, what)
                path = folder / _file_name(str(update["client"]), node)
                folder.mkdir(parents=True, exist_ok=True)
                save_update(path, update)
            except (ForgevlaError, TypeError, ValueError, KeyError) as err:
                dropped.append(str(err) if isinstance(err, ForgevlaError) else f"{what}: malformed ({err})")
                continue
            paths.append(path)
        # in the order of the site ids, as `forgevla aggregate updates/*.pt` takes them: the same float sums
        return sorted(paths, key=lambda p: p.name), dropped

    def aggregate_train(
        self, server_round: int, replies: Iterable[Message]
    ) -> tuple[ArrayRecord | None, MetricRecord | None]:
        """``forgevla aggregate`` on the replies: the next global checkpoint, or None (round dropped)."""
        paths, dropped = self._write_updates(server_round, replies)
        rejected: list[tuple[str, str]] = []
        done = None
        refine = None
        if self.settings.seed_set is not None and self.settings.server_epochs:
            state = self.path.parent / REFINE_STATE
            round_index = self.checkpoint.round
            refine = seed_set_refine(self.settings.seed_set, self.settings.server_epochs, state, round_index)
        try:
            done = server_step(
                self.path,
                self.checkpoint,
                self.sha256,
                paths,
                self.aggregate_options(server_round),
                skip_invalid=True,
                on_rejected=rejected.extend,
                report_extra={"server_round": server_round},
                unread=[("", r) for r in dropped],
                refine=refine,
            )
        except (NothingValid, NoValidUpdate):
            pass
        except (UsageError, ValueError) as err:  # e.g. population-samples below the participants' samples
            log(ERROR, "round %d: not aggregated: %s", server_round, err)
        for reason in dropped + [r for _, r in rejected]:
            log(WARNING, "round %d: dropped %s", server_round, reason)
        if done is None:
            log(WARNING, "round %d: no valid update; the global model stays %s", server_round, self.path)
            return None, None
        self.path, self.checkpoint, self.sha256 = done.path, load_checkpoint(done.path), done.sha256
        self.written.append(done.path)
        report = done.report
        log(INFO, "round %d: %d update(s), %d dropped, bank rows refreshed %d -> %s", server_round,
            len(report["clients"]), len(done.rejected), len(report["bank_refreshed"]), done.path)  # fmt: skip
        return self.global_arrays(), MetricRecord(_round_metrics(report, len(done.rejected)))


def _round_metrics(report: dict[str, Any], dropped: int) -> dict[str, MetricRecordValues]:
    """The sample-weighted mean of the sites' losses, and the round's counts and norms."""
    clients = report["clients"]
    n = sum(c["num_samples"] for c in clients)
    out: dict[str, MetricRecordValues] = {
        "updates": len(clients),
        "dropped": dropped,
        "num-examples": n,
        "result-norm": float(report["result_norm"]),
        "fedavg-norm": float(report["fedavg_norm"]),
        "server-step-norm": float(report["server_step_norm"]),
    }
    for key in ("norm_ratio", "mean_pairwise_cosine"):
        if report.get(key) is not None:
            out[key.replace("_", "-")] = float(report[key])
    for key in ("loss", "task_loss", "cp_loss"):
        values = [(c["num_samples"], c["metrics"].get(key)) for c in clients]
        if all(isinstance(v, int | float) for _, v in values):
            out[key] = sum(k * float(v) for k, v in values) / n
    return out
