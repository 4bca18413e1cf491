"""What travels in Flower messages, and its conversion from and to forgevla's checkpoint and update dicts.

Server -> site, each round: the trainable parameters (``arrays``), the task bank (``bank``), and the
round's metadata and training options (``config``). The rest of a checkpoint (model config, instructions,
normalisation, tensors nobody trains) never changes across rounds; each site reads it from its own copy of
a global checkpoint of the federation and checks it against ``static-sha256``.

Site -> server: exactly the content of the update file ``forgevla local-round`` writes: the deltas
(``delta``), the per-task mean latents and counts (``latents``), the metrics (``metrics``, with
``num-examples``) and the metadata (``update``). Tensors go through numpy unchanged (same dtype and bytes).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict
from typing import Any

import torch
from flwr.app import Array, ArrayRecord, ConfigRecord, MetricRecord, MetricRecordValues, RecordDict

from forgevla_cli.federated.checkpoint import CheckpointError, GlobalCheckpoint
from forgevla_cli.federated.update import FORMAT as UPDATE_FORMAT
from forgevla_cli.federated.update import UpdateError
from forgevla_cli.training.options import RoundOptions

ARRAYS, BANK, CONFIG = "arrays", "bank", "config"
DELTA, LATENTS, METRICS, UPDATE = "delta", "latents", "metrics", "update"


def static_sha256(checkpoint: GlobalCheckpoint) -> str:
    """sha256 of what a round's message does not carry: model config, instructions, normalisation, the
    trainable list and the tensors outside it. Equal on the server and a site iff they build one model."""
    h = hashlib.sha256()
    trainable = list(checkpoint.trainable)
    head = {"config": checkpoint.config, "instructions": list(checkpoint.instructions), "norm": checkpoint.norm}
    head["trainable"] = trainable
    h.update(json.dumps(head, sort_keys=True, default=str).encode())
    skip = set(trainable)
    for name in sorted(checkpoint.params):
        if name in skip:
            continue
        t = checkpoint.params[name].detach().contiguous()
        h.update(f"\n{name} {t.dtype} {tuple(t.shape)}\n".encode())
        h.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def _arrays(tensors: dict[str, torch.Tensor]) -> ArrayRecord:
    record = ArrayRecord()
    for name, t in tensors.items():
        record[name] = Array.from_numpy_ndarray(t.detach().cpu().numpy())
    return record


def _tensors(record: ArrayRecord) -> dict[str, torch.Tensor]:
    return {k: torch.from_numpy(v.numpy().copy()) for k, v in record.items()}


def round_content(
    checkpoint: GlobalCheckpoint, base_sha256: str, static: str, options: RoundOptions, server_round: int
) -> RecordDict:
    """The message a site trains from: the global trainable parameters, the bank and the round's metadata."""
    config = ConfigRecord(
        {
            "server-round": server_round,
            "round": checkpoint.round,
            "base-sha256": base_sha256,
            "static-sha256": static,
            "options": json.dumps(asdict(options)),
        }
    )
    return RecordDict(
        {
            ARRAYS: _arrays(checkpoint.trainable_params()),
            BANK: _arrays({"bank": checkpoint.bank}),
            CONFIG: config,
        }
    )


def _need(content: RecordDict, key: str, kind: type, what: str) -> Any:
    record = content.get(key)
    if not isinstance(record, kind):
        raise UpdateError(f"{what}: has no {kind.__name__} {key!r}")
    return record


def checkpoint_from_content(
    content: RecordDict, local: GlobalCheckpoint, local_static: str
) -> tuple[GlobalCheckpoint, str, RoundOptions]:
    """A site's round checkpoint: its own copy of the static parts plus the message's parameters and
    bank, checked as a checkpoint file is (the bank's shape, the round, no NaN); with the base
    checkpoint's sha256 and the round's training options."""
    config = _need(content, CONFIG, ConfigRecord, "round message")
    if config.get("static-sha256") != local_static:
        raise UpdateError(
            "round message: this site's global checkpoint is not of this federation (model config, "
            "instructions, normalisation or frozen tensors differ)"
        )
    arrays = _tensors(_need(content, ARRAYS, ArrayRecord, "round message"))
    if set(arrays) != set(local.trainable):
        raise UpdateError("round message: its parameters are not the checkpoint's trainable ones")
    bank = _tensors(_need(content, BANK, ArrayRecord, "round message"))["bank"]
    changed = {"params": {**local.params, **arrays}, "bank": bank, "round": config.get("round")}
    try:
        ckpt = GlobalCheckpoint.from_dict({**local.to_dict(), **changed}, "round message")
    except CheckpointError as err:
        raise UpdateError(str(err)) from err
    options = RoundOptions(**json.loads(str(config["options"])))
    return ckpt, str(config["base-sha256"]), options


def reply_content(update: dict[str, Any], timing: dict[str, float]) -> RecordDict:
    """A site's reply: the update dict of :func:`~forgevla_cli.jobs.local_round.local_round`."""
    metrics: dict[str, MetricRecordValues] = {
        str(k): float(v) for k, v in update["metrics"].items() if isinstance(v, int | float)
    }
    metrics.update({"num-examples": int(update["num_samples"]), "wall-s": float(timing.get("wall_s", 0.0))})
    meta = ConfigRecord(
        {
            "format": json.dumps(update["format"]),
            "round": int(update["round"]),
            "base-sha256": str(update["base_sha256"]),
            "client": str(update["client"]),
            "num-samples": int(update["num_samples"]),
            "metrics": json.dumps(update["metrics"]),
            "config": json.dumps(update["config"]),
        }
    )
    latents = _arrays({"prototypes": update["prototypes"], "prototype-counts": update["prototype_counts"]})
    return RecordDict({DELTA: _arrays(update["delta"]), LATENTS: latents, METRICS: MetricRecord(metrics), UPDATE: meta})


def update_from_content(content: RecordDict, what: str) -> dict[str, Any]:
    """The update dict a reply holds, as ``forgevla local-round`` would have saved it (``what`` names the
    reply in errors). Its content is checked afterwards by :func:`~forgevla_cli.federated.aggregate.gather`."""
    meta = _need(content, UPDATE, ConfigRecord, what)
    latents = _tensors(_need(content, LATENTS, ArrayRecord, what))
    keys = ("format", "round", "base-sha256", "client", "num-samples", "metrics", "config")
    missing = [k for k in keys if k not in meta]
    if missing or set(latents) != {"prototypes", "prototype-counts"}:
        raise UpdateError(f"{what}: its update record is incomplete ({', '.join(missing) or 'latents'})")
    try:
        fmt, metrics, config = (json.loads(str(meta[k])) for k in ("format", "metrics", "config"))
    except ValueError as err:
        raise UpdateError(f"{what}: its update record is malformed ({err})") from None
    if fmt != UPDATE_FORMAT:
        raise UpdateError(f"{what}: is a {fmt!r} update, expected {UPDATE_FORMAT}")
    return {
        "format": fmt,
        "round": meta["round"],
        "base_sha256": meta["base-sha256"],
        "client": meta["client"],
        "num_samples": meta["num-samples"],
        "delta": _tensors(_need(content, DELTA, ArrayRecord, what)),
        "prototypes": latents["prototypes"],
        "prototype_counts": latents["prototype-counts"],
        "metrics": metrics,
        "config": config,
    }
