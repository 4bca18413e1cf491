"""The two federated steps that touch a model: the initial global checkpoint (``forgevla init``) and a
site's local round (``forgevla local-round``). Library functions, so that the command line and the
Flower apps run the same code."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch
from torch.nn import functional as F

from forgevla_cli.dataset.reader import open_dataset
from forgevla_cli.errors import DatasetError, UsageError
from forgevla_cli.federated.checkpoint import FORMAT
from forgevla_cli.federated.update import FORMAT as UPDATE_FORMAT
from forgevla_cli.models.policy import (
    VLAPolicy,
    build_policy,
    load_params,
    policy_config,
    stored_params,
    trainable_names,
)
from forgevla_cli.training.policy import (
    PolicyData,
    RoundOptions,
    load_policy_data,
    mean_latents,
    norm_stats,
    train_round,
)

COMPACT_LR_ENCODER = 3e-4
HF_LR_ENCODER = 1e-5  # LoRA on a pretrained VLM


def default_lr_encoder(checkpoint: dict[str, Any]) -> float:
    """The encoder learning rate a local round uses unless told: lower for an hf backbone's LoRA."""
    return HF_LR_ENCODER if checkpoint["config"]["backbone"].get("kind") == "hf" else COMPACT_LR_ENCODER


def random_bank(m: int, d: int, seed: int) -> torch.Tensor:
    """M unit rows, orthonormal when M <= d (QR of a Gaussian matrix)."""
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(max(m, d), d, generator=g, dtype=torch.float64)
    if m <= d:
        q, _ = torch.linalg.qr(x.T)
        return q.T[:m].float().contiguous()
    return F.normalize(x[:m], dim=-1).float()


def bank_from_latents(protos: torch.Tensor, counts: torch.Tensor, fallback: torch.Tensor) -> torch.Tensor:
    """Normalised per-task mean latents; tasks without a sample keep the fallback row."""
    rows = F.normalize(protos.double(), dim=-1).float()
    return torch.where(counts[:, None] > 0, rows, fallback)


def fresh_checkpoint(
    instructions: list[str],
    config: dict[str, Any],
    norm: dict[str, Any],
    seed: int = 0,
    bank: torch.Tensor | None = None,
    classifier_sha256: str = "",
) -> dict[str, Any]:
    """A round-0 checkpoint with seeded fresh weights (the bank random orthonormal unless given)."""
    torch.manual_seed(seed)
    model = build_policy(config)
    return {
        "format": dict(FORMAT),
        "round": 0,
        "config": config,
        "instructions": list(instructions),
        "params": stored_params(model),
        "trainable": trainable_names(model),
        "bank": random_bank(len(instructions), model.latent_dim, seed) if bank is None else bank,
        "norm": norm,
        "classifier_sha256": classifier_sha256,
        "parent_sha256": "",
    }


def init_checkpoint(
    instructions: list[str],
    seed_set: Path,
    backbone: dict[str, Any],
    camera: str | None = None,
    classifier_sha256: str = "",
    random_bank_rows: bool = False,
    seed: int = 0,
    **policy_overrides: Any,
) -> dict[str, Any]:
    """Round 0: fresh weights (seeded), normalisation statistics and the bank U^0 from the seed set."""
    ds = open_dataset(seed_set)
    if len(ds) == 0:
        raise DatasetError(f"{seed_set}: no episodes")
    cam = camera or ds.cameras[0]
    if cam not in ds.cameras:
        raise DatasetError(f"{seed_set}: has no camera {cam!r} (it has {', '.join(ds.cameras)})")
    state_dim, action_dim = int(ds.info.get("state_dim") or 0), int(ds.info["action_dim"])
    if state_dim <= 0:
        raise DatasetError(f"{seed_set}: has no robot state; the policy needs proprioception")
    config = policy_config(backbone, state_dim, action_dim, cam, **policy_overrides)
    norm = norm_stats([seed_set])
    ckpt = fresh_checkpoint(instructions, config, norm, seed, classifier_sha256=classifier_sha256)
    if not random_bank_rows:
        model = policy_from_checkpoint(ckpt)
        data = load_policy_data(seed_set, instructions, config, norm, model.backbone.image_size)
        protos, counts = mean_latents(model, data, instructions)
        ckpt["bank"] = bank_from_latents(protos, counts, ckpt["bank"])
    return ckpt


def policy_from_checkpoint(checkpoint: dict[str, Any]) -> VLAPolicy:
    model = build_policy(checkpoint["config"])
    load_params(model, {k: v.clone() for k, v in checkpoint["params"].items()})
    names = set(trainable_names(model))
    if names != set(checkpoint["trainable"]):
        raise UsageError("the checkpoint's trainable list does not match its model")
    return model


def site_data(checkpoint: dict[str, Any], triplets: Path, model: VLAPolicy) -> PolicyData:
    """The site's samples; every task in them must be one of the checkpoint's instructions."""
    return load_policy_data(
        triplets, list(checkpoint["instructions"]), checkpoint["config"], checkpoint["norm"], model.backbone.image_size
    )


def local_round(
    checkpoint: dict[str, Any],
    base_sha256: str,
    data: PolicyData,
    options: RoundOptions,
    client: str,
    progress: Callable[[int, int, float], None] | None = None,
    model: VLAPolicy | None = None,
) -> tuple[dict[str, Any], dict[str, float]]:
    """Train from the global weights on the site's samples; the update file's content and the timing."""
    model = model or policy_from_checkpoint(checkpoint)
    instructions = list(checkpoint["instructions"])
    names = list(checkpoint["trainable"])
    start = {n: p.detach().clone() for n, p in model.named_parameters() if n in set(names)}
    metrics, timing = train_round(model, data, instructions, checkpoint["bank"], options, progress)
    protos, counts = mean_latents(model, data, instructions)
    own = dict(model.named_parameters())
    delta = {n: (own[n].detach() - start[n]).contiguous() for n in names}
    metrics.update({"episodes": float(data.episodes), "samples": float(len(data))})
    update = {
        "format": dict(UPDATE_FORMAT),
        "round": int(checkpoint["round"]),
        "base_sha256": base_sha256,
        "client": client,
        "num_samples": len(data),
        "delta": delta,
        "prototypes": protos,
        "prototype_counts": counts,
        "metrics": metrics,
        "config": {k: v for k, v in asdict(options).items() if v is not None},
    }
    return update, timing
