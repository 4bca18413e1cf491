"""``forgevla init``: the round-0 global checkpoint from the public seed set."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from forgevla_cli.dataset.reader import open_dataset
from forgevla_cli.errors import DatasetError
from forgevla_cli.federated.bank import bank_from_latents
from forgevla_cli.federated.checkpoint import GlobalCheckpoint, fresh_checkpoint
from forgevla_cli.fsutil import file_sha256
from forgevla_cli.models.classifier import load_classifier
from forgevla_cli.models.policy import policy_config, policy_from_checkpoint, stored_params
from forgevla_cli.training.options import RoundOptions
from forgevla_cli.training.policy import load_policy_data, mean_latents, norm_stats, train_round


def classifier_sha256(path: Path) -> str:
    """The checksum the checkpoint records for the sites' classifier, taken only once the file loads as a
    forgevla classifier (weights only): a checksum of any other file would pass here and fail every site's
    annotate and local round later, far from the mistake."""
    load_classifier(path)
    return file_sha256(path)


def init_checkpoint(
    instructions: list[str],
    seed_set: Path,
    backbone: dict[str, Any],
    camera: str | Sequence[str] | None = None,
    classifier_sha256: str = "",
    random_bank_rows: bool = False,
    seed: int = 0,
    pretrain: RoundOptions | None = None,
    **policy_overrides: Any,
) -> GlobalCheckpoint:
    """Round 0: fresh weights (seeded), normalisation statistics and the bank U^0 from the seed set (each
    task's mean normalised latent under the initial model, unless ``random_bank_rows``). ``camera``: the
    camera(s) the policy sees, in order (the seed set's first by default).

    With ``pretrain``, the server first trains the policy on the seed set (task loss only): the seed set is
    public and already on the server, and a federation that starts from shared features drifts less (the
    paper starts from a pretrained VLA). The bank then comes from the trained model; the training's
    losses are kept in the checkpoint's ``pretrain``."""
    ds = open_dataset(seed_set)
    if len(ds) == 0:
        raise DatasetError(f"{seed_set}: no episodes")
    cams = [camera] if isinstance(camera, str) else list(camera or ds.cameras[:1])
    for cam in cams:
        if cam not in ds.cameras:
            raise DatasetError(f"{seed_set}: has no camera {cam!r} (it has {', '.join(ds.cameras)})")
    state_dim, action_dim = int(ds.info.get("state_dim") or 0), int(ds.info["action_dim"])
    if state_dim <= 0:
        raise DatasetError(f"{seed_set}: has no robot state; the policy needs proprioception")
    config = policy_config(backbone, state_dim, action_dim, cams, **policy_overrides)
    norm = norm_stats([seed_set])
    ckpt = fresh_checkpoint(instructions, config, norm, seed, classifier_sha256=classifier_sha256)
    if random_bank_rows and pretrain is None:
        return ckpt
    model = policy_from_checkpoint(ckpt)
    data = load_policy_data(seed_set, instructions, config, norm, model.backbone.image_size)
    if pretrain is not None:
        metrics, _ = train_round(model, data, instructions, ckpt.bank, replace(pretrain, alpha_cp=0.0, prox_mu=0.0))
        ckpt = replace(ckpt, params=stored_params(model), pretrain={"epochs": pretrain.epochs, **metrics})
    if not random_bank_rows:
        protos, counts = mean_latents(model, data, instructions)
        ckpt = replace(ckpt, bank=bank_from_latents(protos, counts, ckpt.bank))
    return ckpt
