"""``forgevla train-classifier``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from forgevla_cli.cli.common import echo_json, format_confusion, info, progress
from forgevla_cli.cli.options import (
    SEED_TYPE,
    FiniteFloatRange,
    config_extract_options,
    default_workers,
    json_option,
    workers_option,
)
from forgevla_cli.dataset.labels import read_instructions
from forgevla_cli.errors import UsageError
from forgevla_cli.fsutil import atomic_write_json
from forgevla_cli.models.backbones import check_instructions, parse_backbone

EXAMPLE = """\b
Examples:
  forgevla train-classifier seed/ --out classifier.pt
  forgevla train-classifier seed/ --out c.pt --fraction 0.2 --plot plots/
  forgevla train-classifier seed/ --out c.pt --one-per-task --epochs 60
  forgevla train-classifier seed-logs/ --labels seed-logs/labels.json --instructions tasks.txt --out c.pt
  forgevla train-classifier seed/ --out c.pt --backbone hf:models/smolvlm --lora-rank 16 --lora-targets q_proj,v_proj

Writes OUT (load it with forgevla annotate --classifier OUT) and OUT with .json: the report.
"""


@click.command("train-classifier", epilog=EXAMPLE)
@click.argument("seed_paths", metavar="SEED...", nargs=-1, required=True, type=click.Path(exists=True, path_type=Path))
@click.option("--out", "-o", required=True, type=click.Path(path_type=Path), help="Classifier file to write.")
@click.option(
    "--instructions",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="The M instructions, one per line [default: the seed set's, in order of appearance].",
)
@click.option("--labels", type=click.Path(path_type=Path), help="Labels of seed logs (labels.json of simulate).")
@click.option("--backbone", default="compact", show_default=True, metavar="compact|hf:PATH", help="Backbone.")
@click.option("--lora-rank", type=click.IntRange(min=1), help="LoRA rank of an hf backbone [default: 8].")
@click.option("--lora-targets", metavar="all-linear|NAME,...", help="Modules LoRA wraps [default: all-linear].")
@click.option(
    "--fraction",
    "-p",
    type=FiniteFloatRange(0, 1, min_open=True),
    default=1.0,
    show_default=True,
    help="Use this fraction of the seed episodes (stratified per task, at least one each).",
)
@click.option("--one-per-task", is_flag=True, help="One seed episode per task (the ODPT setting).")
@click.option("--epochs", type=click.IntRange(min=1), default=40, show_default=True, help="Most epochs to train.")
@click.option(
    "--lr", type=FiniteFloatRange(min=0, min_open=True), help="Learning rate [default: 1e-3 compact, 2e-4 hf]."
)
@click.option("--batch-size", type=click.IntRange(min=1), default=32, show_default=True)
@click.option(
    "--val-fraction",
    type=FiniteFloatRange(0, 1, max_open=True),
    default=0.2,
    show_default=True,
    help="Per task, this fraction of the episodes is held out for early stopping.",
)
@click.option("--patience", type=click.IntRange(min=1), default=8, show_default=True, help="Epochs without gain.")
@click.option("--window", type=click.IntRange(min=2), default=12, show_default=True, help="Window length (samples).")
@click.option("--frames", type=click.IntRange(min=1), default=4, show_default=True, help="Frames shown per window.")
@click.option("--reference-frame", is_flag=True, help="Also show every window the episode's first frame.")
@click.option("--camera", help="Camera to classify from [default: the seed set's first].")
@click.option("--seed", type=SEED_TYPE, default=0, show_default=True, help="Seeds selection, splits and training.")
@click.option("--plot", "plot_dir", type=click.Path(file_okay=False, path_type=Path), help="Write PNG figures here.")
@click.option("--force", is_flag=True, help="Replace OUT if it exists.")
@workers_option("Torch threads and seed-log ingestion")
@json_option
def train_classifier_command(
    seed_paths: tuple[Path, ...],
    out: Path,
    instructions: Path | None,
    labels: Path | None,
    backbone: str,
    lora_rank: int | None,
    lora_targets: str | None,
    fraction: float,
    one_per_task: bool,
    epochs: int,
    lr: float | None,
    batch_size: int,
    val_fraction: float,
    patience: int,
    window: int,
    frames: int,
    reference_frame: bool,
    camera: str | None,
    seed: int,
    plot_dir: Path | None,
    force: bool,
    workers: int | None,
    as_json: bool,
) -> None:
    """Fine-tune the embodied instruction classifier on an annotated seed set.

    SEED is one or more annotated datasets (e.g. from `forgevla simulate --annotated`), or logs together
    with --labels. Training keeps the epoch with the best validation accuracy.
    """
    import torch

    from forgevla_cli.jobs.train_classifier import load_seed
    from forgevla_cli.models.classifier import save_classifier
    from forgevla_cli.training.classifier import TrainOptions, train_classifier

    if out.exists() and not force:
        raise UsageError(f"{out}: exists; use --force to replace it")
    if one_per_task and fraction != 1.0:
        raise UsageError("--one-per-task and --fraction exclude each other")
    workers = default_workers(workers)
    torch.set_num_threads(workers)
    options = TrainOptions(
        backbone=parse_backbone(backbone, lora_rank, lora_targets),
        fraction=fraction,
        one_per_task=one_per_task,
        epochs=epochs,
        lr=lr,
        batch_size=batch_size,
        val_fraction=val_fraction,
        patience=patience,
        seed=seed,
        window=window,
        frames=frames,
        camera=camera,
        reference=reference_frame,
    )
    names = read_instructions(instructions) if instructions else None
    if names is not None:  # before the seed set is read: the instruction set is fixed here
        check_instructions(names, options.backbone, str(instructions))
    seed_set = load_seed(list(seed_paths), names, labels, config_extract_options(), camera, workers)
    check_instructions(seed_set.instructions, options.backbone, str(instructions or labels or seed_paths[0]))
    info(f"seed set: {len(seed_set.episodes)} episodes of {len(seed_set.instructions)} instructions")
    with progress("train", "epochs") as bar:

        def on_epoch(row: dict[str, Any]) -> None:
            val = f" val acc {row['val_accuracy']:.3f}" if "val_accuracy" in row else ""
            bar.advance(1, f"loss {row['train_loss']:.3f}{val}")

        result = train_classifier(seed_set, options, on_epoch=on_epoch, on_start=bar.start)
    report = result.report
    save_classifier(out, result.payload)
    report["out"] = str(out)
    report_path = out.with_name(out.name + ".json") if out.suffix != ".pt" else out.with_suffix(".json")
    atomic_write_json(report_path, report)
    if plot_dir is not None:
        _plots(report, seed_set.instructions, plot_dir)
    if as_json:
        echo_json(report)
    else:
        _print_report(report, len(seed_set.instructions), out, report_path, plot_dir)


def _plots(report: dict[str, Any], instructions: list[str], plot_dir: Path) -> None:
    from forgevla_cli.plots import plot_confusion, plot_curves

    plot_confusion(report["confusion"], instructions, plot_dir / "confusion.png", f"{report['confusion_split']} split")
    plot_curves(
        report["curves"],
        plot_dir / "learning-curves.png",
        ("train_loss", "val_loss", "train_window_accuracy", "val_accuracy"),
        "classifier training",
    )


def _print_report(report: dict[str, Any], m: int, out: Path, report_path: Path, plot_dir: Path | None) -> None:
    for note in report["notes"]:
        info(f"note: {note}")
    val = report["val_accuracy"]
    info(
        f"trained {report['epochs_run']} epochs (best {report['best_epoch']}) in {report['train_seconds']:.0f} s: "
        f"train accuracy {report['train_accuracy']:.3f}, val accuracy {'n/a' if val is None else f'{val:.3f}'} "
        f"on {report['episodes']['val']} episodes; {report['trainable_parameters']:,} trainable parameters "
        f"of {report['total_parameters']:,}"
    )
    if m <= 24:
        info(f"confusion matrix ({report['confusion_split']} split; rows true, columns predicted):")
        for line in format_confusion(report["confusion"]):
            info("  " + line)
    info(f"-> {out} (report {report_path}){f', plots in {plot_dir}' if plot_dir else ''}")
