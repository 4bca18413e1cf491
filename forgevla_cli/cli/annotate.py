"""``forgevla annotate``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from forgevla_cli.cli.common import echo_json, error_line, format_confusion, info, progress
from forgevla_cli.cli.options import (
    FiniteFloatRange,
    default_workers,
    extract_options,
    json_option,
    mapping_options,
    workers_option,
)
from forgevla_cli.config import load_config, options_from
from forgevla_cli.dataset.labels import read_instructions
from forgevla_cli.dataset.reader import is_dataset
from forgevla_cli.errors import EXIT_FAILURE, EXIT_OK, UsageError

EXAMPLE = """\b
Examples:
  forgevla annotate logs/ --out triplets/     # in a site folder with a forgevla.toml like the one below
  forgevla annotate episodes/ --out triplets/ --classifier classifier.pt --min-confidence 0.8
  forgevla annotate logs/ --out triplets/ --labels logs/labels.json --json

\b
  [ingest]
  cameras = ["/camera/front/image_raw/compressed:front"]
  actions = ["/action"]
  [annotate]
  classifier = "../server/classifier.pt"   # relative to this file
  min_confidence = 0.5

Exit codes: 0 every source annotated (or already there), 1 a source failed, 2 usage error.
"""


@click.command("annotate", epilog=EXAMPLE)
@click.argument("paths", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option(
    "--out", "-o", required=True, type=click.Path(path_type=Path), help="Triplets dataset to create or extend."
)
@click.option(
    "--classifier",
    "classifier_path",
    type=click.Path(path_type=Path),
    help="Classifier file [default: [annotate] classifier in forgevla.toml].",
)
@click.option(
    "--min-confidence",
    type=FiniteFloatRange(0, 1),
    help="Leave out (and list) episodes below this confidence [default: 0.5].",
)
@click.option(
    "--instructions",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="Check that the classifier's instruction list is exactly this one.",
)
@click.option("--labels", type=click.Path(path_type=Path), help="Ground truth (labels.json): report accuracy.")
@click.option("--batch-size", type=click.IntRange(min=1), help="Windows per forward pass [default: 64].")
@mapping_options
@workers_option("Log extraction")
@click.option("--keep-going", "-k", is_flag=True, help="Annotate the other sources when one fails (exit 1).")
@json_option
def annotate_command(
    paths: tuple[Path, ...],
    out: Path,
    classifier_path: Path | None,
    min_confidence: float | None,
    instructions: Path | None,
    labels: Path | None,
    batch_size: int | None,
    workers: int | None,
    keep_going: bool,
    as_json: bool,
    **mapping: Any,
) -> None:
    """Label episodes with their instruction: vision-action data in, vision-language-action triplets out.

    PATHS are episodes datasets (from forgevla ingest) or raw logs, which are ingested on the fly with
    the [ingest] mapping of ./forgevla.toml or the mapping flags (as in forgevla ingest). Re-running
    skips what OUT already holds.
    """
    import torch

    from forgevla_cli.jobs.annotate import AnnotateOptions, annotate
    from forgevla_cli.models.classifier import load_classifier

    config = load_config()
    settings = config.over(
        "annotate",
        {
            "classifier": classifier_path,
            "min_confidence": min_confidence,
            "instructions": instructions,
            "batch_size": batch_size,
            "workers": default_workers(workers),
            "keep_going": keep_going,
        },
    )
    classifier_path, instructions = settings.get("classifier"), settings.get("instructions")
    if classifier_path is None:
        raise UsageError("no classifier: give --classifier FILE or set [annotate] classifier in forgevla.toml")
    options = options_from(AnnotateOptions, settings)
    clf = load_classifier(classifier_path)
    if instructions is not None:
        wanted = read_instructions(instructions)
        if wanted != clf.instructions:
            diff = next((i for i, (a, b) in enumerate(zip(wanted, clf.instructions, strict=False)) if a != b), None)
            where = f"first difference at line {diff + 1}" if diff is not None else "lengths differ"
            raise UsageError(
                f"{instructions}: {len(wanted)} instructions do not match the classifier's {len(clf.instructions)} "
                f"({where})"
            )
    logs_only = not any(is_dataset(p) for p in paths)
    torch.set_num_threads(1 if logs_only and options.workers > 1 else options.workers)
    codes: list[int] = []
    with progress("annotate", "sources") as bar:
        bar.start(None)
        episodes = 0

        def on_source(work: Any, n: int) -> None:
            nonlocal episodes
            episodes += n
            if work.error is not None:
                error_line(work.error)
                codes.append(work.error_code)
            bar.advance(1, f"{episodes:,} episodes")

        report, summary = annotate(
            list(paths), out, clf, classifier_path, extract_options(mapping), options, labels, on_source=on_source
        )
    if as_json:
        echo_json(summary)
    else:
        _print_summary(summary, report.notes, options.min_confidence, len(clf.instructions), out)
    raise SystemExit(EXIT_FAILURE if codes else EXIT_OK)


def _print_summary(summary: dict[str, Any], notes: list[str], min_confidence: float, m: int, out: Path) -> None:
    for note in notes:
        info(f"note: {note}")
    run = summary["this_run"]
    info(
        f"{summary['accepted']} episodes annotated, {summary['rejected']} rejected (confidence < "
        f"{min_confidence}); this run {run['episodes']} episodes in {run['wall_s']:.1f} s "
        f"({run['episodes_per_s'] or 0:.1f}/s) -> {out}"
    )
    for name, count in summary["per_instruction"].items():
        info(f"  {count:>5}  {name}")
    if "accuracy" in summary and summary["accuracy"] is not None:
        info(
            f"accuracy vs labels: {summary['accuracy']:.3f} over {summary['labelled_episodes']} episodes "
            f"({summary['accuracy_accepted'] or 0:.3f} of those accepted)"
        )
        if m <= 24:
            for line in format_confusion(summary["confusion"]):
                info("  " + line)
    if (out / "annotate-report.json").is_file():
        info(f"report: {out / 'annotate-report.json'}")
