"""``forgevla local-round``: one site's round of training, written as an update file."""

from __future__ import annotations

import socket
from pathlib import Path

import click

from forgevla_cli.cli.common import echo_json, info, progress
from forgevla_cli.cli.options import SEED_TYPE, bounded, default_workers, json_option, workers_option
from forgevla_cli.config import load_config
from forgevla_cli.errors import UsageError
from forgevla_cli.training.options import BOUNDS, COMPACT_LR_ENCODER, DEFAULTS, HF_LR_ENCODER, SCHEDULES
from forgevla_cli.validate import check_name

EXAMPLE = """\b
Examples:
  forgevla local-round triplets/ --out updates/site-a.pt
  forgevla local-round triplets/ --global server/global/ --out u.pt --client site-a --epochs 2
  forgevla local-round triplets/ --out u.pt --alpha-cp 0            # plain FedAvg local training
  forgevla local-round triplets/ --out u.pt --alpha-cp 0 --prox-mu 0.01   # FedProx
  forgevla local-round triplets/ --out u.pt --max-steps 20          # a quick check
  forgevla local-round triplets/ --out 'outbox/round-{round}/{client}.pt' --skip-existing
  forgevla local-round triplets/ --out u.pt --optimizer-state .forgevla/optimizer.pt   # Adam state kept

Reads the global checkpoint from --global (a file, or a folder: its latest global-NNNN.pt) or from
[federation] global in forgevla.toml; the site id from --client, [federation] client, or the host name.
"""


@click.command("local-round", epilog=EXAMPLE)
@click.argument("triplets", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option(
    "--out",
    "-o",
    required=True,
    type=click.Path(path_type=Path),
    help="Update file to write; {round} (the global round, 4 digits) and {client} are filled in.",
)
@click.option("--global", "global_path", type=click.Path(path_type=Path), help="Global checkpoint (file or folder).")
@click.option("--client", help="This site's id [default: [federation] client, else the host name].")
@click.option(
    "--epochs", type=bounded(BOUNDS["epochs"]), default=DEFAULTS.epochs, show_default=True, help="Local epochs P."
)
@click.option("--max-steps", type=bounded(BOUNDS["max_steps"]), help="Stop after this many optimizer steps.")
@click.option("--batch-size", type=bounded(BOUNDS["batch_size"]), default=DEFAULTS.batch_size, show_default=True)
@click.option(
    "--lr-encoder",
    type=bounded(BOUNDS["lr_encoder"]),
    help=f"Encoder learning rate [default: {COMPACT_LR_ENCODER:g} compact, {HF_LR_ENCODER:g} hf (LoRA)].",
)
@click.option("--lr-decoder", type=bounded(BOUNDS["lr_decoder"]), default=DEFAULTS.lr_decoder, show_default=True)
@click.option(
    "--warmup-steps",
    type=bounded(BOUNDS["warmup_steps"]),
    default=DEFAULTS.warmup_steps,
    show_default=True,
    help="Linear warmup.",
)
@click.option(
    "--alpha-cp", type=bounded(BOUNDS["alpha_cp"]), default=DEFAULTS.alpha_cp, show_default=True, help="CP loss weight."
)
@click.option("--tau", type=bounded(BOUNDS["tau"]), default=DEFAULTS.tau, show_default=True)
@click.option(
    "--prox-mu", type=bounded(BOUNDS["prox_mu"]), default=DEFAULTS.prox_mu, show_default=True, help="FedProx term."
)
@click.option(
    "--seed", type=SEED_TYPE, default=DEFAULTS.seed, show_default=True, help="Seeds batches and augmentation."
)
@click.option(
    "--lr-schedule",
    type=click.Choice(SCHEDULES),
    default=DEFAULTS.schedule,
    show_default=True,
    help="Within the round, after the warmup: constant, or a cosine towards 0.",
)
@click.option(
    "--round-decay",
    type=bounded(BOUNDS["round_decay"]),
    default=DEFAULTS.round_decay,
    show_default=True,
    help="Across rounds: the learning rates are multiplied by this to the power of the global round.",
)
@click.option(
    "--optimizer-state",
    type=click.Path(dir_okay=False, path_type=Path),
    help="Keep this site's optimiser state here between rounds (its moments and step counts; read if present, "
    "then rewritten; never sent).",
)
@click.option("--force", is_flag=True, help="Replace OUT if it exists.")
@click.option("--skip-existing", is_flag=True, help="Do nothing (exit 0) if OUT exists: this round is done.")
@workers_option("Torch threads")
@json_option
def local_round_command(
    triplets: Path,
    out: Path,
    global_path: Path | None,
    client: str | None,
    epochs: int,
    max_steps: int | None,
    batch_size: int,
    lr_encoder: float | None,
    lr_decoder: float,
    warmup_steps: int,
    alpha_cp: float,
    tau: float,
    prox_mu: float,
    seed: int,
    lr_schedule: str,
    round_decay: float,
    optimizer_state: Path | None,
    force: bool,
    skip_existing: bool,
    workers: int | None,
    as_json: bool,
) -> None:
    """Train the global policy on this site's TRIPLETS for P epochs; write only the deltas.

    loss = task loss (L1 on the normalised action chunk) + alpha_CP * contrastive planning loss against
    the checkpoint's task bank [+ prox_mu/2 ||theta - theta_global||^2]. The update holds the deltas of
    the trainable parameters, the per-task mean latents and their counts, never raw data.
    """
    import torch

    from forgevla_cli.federated.update import save_update
    from forgevla_cli.jobs.checkpoints import global_checkpoint
    from forgevla_cli.jobs.local_round import load_carried, local_round, save_carried, update_path
    from forgevla_cli.models.policy import policy_from_checkpoint
    from forgevla_cli.training.options import round_options
    from forgevla_cli.training.policy import site_data, steps_for

    torch.set_num_threads(default_workers(workers))
    path, ckpt, sha = global_checkpoint(global_path)
    site = check_name(
        client if client is not None else load_config().get("federation", "client") or socket.gethostname(),
        "--client" if client is not None else "client id (from [federation] client or the host name)",
    )
    out = update_path(out, ckpt.round, site)
    if out.exists() and skip_existing and not force:
        info(f"{out}: exists; round {ckpt.round} of {site} is done")
        if as_json:
            echo_json({"out": str(out), "global": str(path), "round": ckpt.round, "client": site, "skipped": True})
        return
    if out.exists() and not force:
        raise UsageError(f"{out}: exists; use --force to replace it")
    out.parent.mkdir(parents=True, exist_ok=True)  # an --out that cannot be written fails before the training
    settings = {"epochs": epochs, "max_steps": max_steps, "batch_size": batch_size, "lr_encoder": lr_encoder,
                "lr_decoder": lr_decoder, "warmup_steps": warmup_steps, "alpha_cp": alpha_cp, "tau": tau,
                "prox_mu": prox_mu, "seed": seed, "schedule": lr_schedule, "round_decay": round_decay}  # fmt: skip
    options = round_options(settings, ckpt.config)
    carried = None
    if optimizer_state is not None:
        carried = load_carried(optimizer_state, ckpt.round, site, ckpt.federation_origin(sha))
    model = policy_from_checkpoint(ckpt)
    data = site_data(ckpt, triplets, model)
    info(f"round {ckpt.round} from {path}: {data.episodes} episodes, {len(data)} samples, client {site}")
    with progress("local round", "steps") as bar:
        bar.start(steps_for(len(data), options))

        def on_step(step: int, total: int, loss: float) -> None:
            bar.advance(1, f"loss {loss:.4f}")

        update, timing = local_round(ckpt, sha, data, options, site, on_step, model, carried)
    if carried is not None and optimizer_state is not None:
        for note in carried.notes():
            info(f"note: {optimizer_state}: {note}")
        save_carried(optimizer_state, carried, ckpt.round)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_update(out, update, force=force)
    m = update["metrics"]
    summary = {"out": str(out), "global": str(path), "round": update["round"], "client": site,
               "num_samples": update["num_samples"], "metrics": m, "timing": timing}  # fmt: skip
    if as_json:
        echo_json(summary)
        return
    info(
        f"{int(m['steps'])} steps in {timing['wall_s']:.0f} s ({timing['samples_per_s']:.0f} samples/s): "
        f"loss {m['loss']:.4f} "
        f"(task {m['task_loss']:.4f}, cp {m['cp_loss']:.4f}) -> {out}"
    )
