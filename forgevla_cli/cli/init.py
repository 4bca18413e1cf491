"""``forgevla init``: the round-0 global checkpoint."""

from __future__ import annotations

from pathlib import Path

import click

from forgevla_cli.cli.common import echo_json, info
from forgevla_cli.cli.options import SEED_TYPE, FiniteFloatRange, default_workers, json_option, workers_option
from forgevla_cli.config import load_config
from forgevla_cli.dataset.labels import read_instructions
from forgevla_cli.errors import UsageError
from forgevla_cli.models.backbones import check_instructions, parse_backbone

DEFAULT_PRETRAIN_EPOCHS = 20
"""The recipe's warm start on the seed set (the grids' pretrain_epochs; NAME-datafree-cold rows go without it)."""

EXAMPLE = """\b
Examples:
  forgevla init --instructions tasks.txt --seed-set seed/ --out global/global-0000.pt
  forgevla init --seed-set seed/ --out global-0000.pt --classifier classifier.pt
  forgevla init --seed-set seed/ --out global-0000.pt --pretrain-epochs 20   # start from shared features
  forgevla init --seed-set seed/ --out global-0000.pt --patch 8   # 8-pixel image tokens
  forgevla init --seed-set seed/ --out global-0000.pt --state-delta   # sees the state's motion too
  forgevla init --seed-set seed/ --out global-0000.pt --camera agentview --camera robot0_eye_in_hand
  forgevla init --seed-set seed/ --out global-0000.pt --backbone hf:models/smolvlm --lora-rank 16
"""


@click.command("init", epilog=EXAMPLE)
@click.option(
    "--instructions",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="The M instructions, one per line [default: the seed set's].",
)
@click.option(
    "--seed-set",
    required=True,
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    help="Annotated public seed set: normalisation statistics and the task bank U^0.",
)
@click.option("--out", "-o", required=True, type=click.Path(path_type=Path), help="Checkpoint to write.")
@click.option("--backbone", default="compact", show_default=True, metavar="compact|hf:PATH", help="Policy backbone.")
@click.option("--lora-rank", type=click.IntRange(min=1), help="LoRA rank of an hf backbone [default: 8].")
@click.option("--lora-targets", metavar="all-linear|NAME,...", help="Modules LoRA wraps [default: all-linear].")
@click.option(
    "--camera",
    "cameras",
    multiple=True,
    help="Camera the policy sees; repeat for more, in the order it sees them (a wrist camera after the "
    "scene's) [default: the seed set's first].",
)
@click.option("--chunk", type=click.IntRange(min=1), default=8, show_default=True, help="Actions predicted per step.")
@click.option(
    "--execute", type=click.IntRange(min=1), default=4, show_default=True, help="Of which a rollout executes."
)
@click.option(
    "--patch",
    type=click.Choice(["8", "16"]),
    help="Pixels per image token of the compact backbone [default: 16]; 8 gives 64 tokens at 64 x 64, finer "
    "placement for about twice the training time.",
)
@click.option(
    "--state-delta",
    is_flag=True,
    help="The policy also sees how the state moved since its previous look (--execute steps back): an arm "
    "blocked, or an object pressed onto its support, shows as no motion.",
)
@click.option(
    "--classifier",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="Classifier the sites annotate with (its sha256 goes in) [default: [annotate] classifier].",
)
@click.option("--random-bank", is_flag=True, help="Random orthonormal bank rows instead of the seed set's latents.")
@click.option("--seed", type=SEED_TYPE, default=0, show_default=True, help="Seeds the initial weights.")
@click.option(
    "--pretrain-epochs",
    type=click.IntRange(min=0),
    default=DEFAULT_PRETRAIN_EPOCHS,
    show_default=True,
    help="First train the policy on the seed set for this many epochs (a server-side warm start; 0: none).",
)
@click.option(
    "--pretrain-lr",
    type=FiniteFloatRange(min=0, min_open=True),
    default=1e-3,
    show_default=True,
    help="Learning rate of the warm start (encoder and decoder).",
)
@click.option("--force", is_flag=True, help="Replace OUT if it exists.")
@workers_option("Torch threads")
@json_option
def init_command(
    instructions: Path | None,
    seed_set: Path,
    out: Path,
    backbone: str,
    lora_rank: int | None,
    lora_targets: str | None,
    cameras: tuple[str, ...],
    chunk: int,
    execute: int,
    patch: str | None,
    state_delta: bool,
    classifier: Path | None,
    random_bank: bool,
    seed: int,
    pretrain_epochs: int,
    pretrain_lr: float,
    force: bool,
    workers: int | None,
    as_json: bool,
) -> None:
    """Write the initial global checkpoint (round 0) for a federation.

    Fresh policy weights (seeded), the list of parameters sites train and send, the normalisation
    statistics of the seed set, the task bank U^0 (each task's mean normalised latent on the seed set
    under the initial model) and the classifier's sha256. --pretrain-epochs first trains the policy on
    the public seed set, so that the sites start from shared features.
    """
    import torch

    from forgevla_cli.dataset.reader import open_dataset
    from forgevla_cli.federated.checkpoint import save_checkpoint
    from forgevla_cli.jobs.init import classifier_sha256, init_checkpoint
    from forgevla_cli.training.options import round_options

    if out.exists() and not force:
        raise UsageError(f"{out}: exists; use --force to replace it")
    torch.set_num_threads(default_workers(workers))
    names = read_instructions(instructions) if instructions else open_dataset(seed_set).instructions
    if not names:
        raise UsageError(f"{seed_set}: holds no instruction list; pass --instructions FILE")
    policy_backbone = parse_backbone(backbone, lora_rank, lora_targets)
    check_instructions(list(names), policy_backbone, str(instructions or seed_set))
    clf = classifier or load_config().get("annotate", "classifier")
    if clf is not None and not Path(clf).is_file():
        raise UsageError(f"{clf}: no such classifier file")
    clf_sha = classifier_sha256(Path(clf)) if clf else ""
    ckpt = init_checkpoint(
        list(names),
        seed_set,
        policy_backbone,
        list(cameras) or None,
        clf_sha,
        random_bank,
        seed,
        pretrain=round_options(
            {"epochs": pretrain_epochs, "lr_encoder": pretrain_lr, "lr_decoder": pretrain_lr, "seed": seed}
        )
        if pretrain_epochs
        else None,
        chunk=chunk,
        execute=execute,
        **({"patch": int(patch)} if patch else {}),
        **({"state_delta": True} if state_delta else {}),
    )
    if force:
        out.unlink(missing_ok=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(out, ckpt)
    summary = {
        "out": str(out),
        "round": 0,
        "instructions": len(names),
        "trainable_tensors": len(ckpt.trainable),
        "trainable_parameters": int(sum(t.numel() for t in ckpt.trainable_params().values())),
        "bank": list(ckpt.bank.shape),
        "bank_source": "random" if random_bank else "seed set",
        "classifier_sha256": ckpt.classifier_sha256,
        "pretrain": ckpt.pretrain,
    }
    if as_json:
        echo_json(summary)
        return
    if not clf:
        info("note: no classifier given; classifier_sha256 stays empty")
    if ckpt.pretrain:
        p = ckpt.pretrain
        info(
            f"warm start on the seed set: {p['epochs']} epochs, {int(p['steps'])} steps, task loss {p['task_loss']:.4f}"
        )
    info(
        f"round 0: {summary['trainable_parameters']:,} trainable parameters in {summary['trainable_tensors']} tensors, "
        f"bank {ckpt.bank.shape[0]} x {ckpt.bank.shape[1]} from the {summary['bank_source']} -> {out}"
    )
