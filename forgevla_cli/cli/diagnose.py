"""``forgevla diagnose``: is the policy's latent space collapsing across tasks?"""

from __future__ import annotations

from pathlib import Path

import click

from forgevla_cli.cli.common import echo_json, info
from forgevla_cli.cli.options import SEED_TYPE, default_workers, json_option, workers_option

EXAMPLE = """\b
Examples:
  forgevla diagnose global/global-0010.pt held-out/
  forgevla diagnose global/global-0010.pt held-out/ --out diag/ --json
  forgevla diagnose global/ triplets/ --out diag/ --no-tsne      # the folder's latest checkpoint

With --out DIR: diagnose.json, distances.png (cosine distances between the task means) and tsne.png
(a t-SNE of the samples' latents, coloured by task; at most --max-points samples, stratified).
"""


@click.command("diagnose", epilog=EXAMPLE)
@click.argument("checkpoint", type=click.Path(exists=True, path_type=Path))
@click.argument("triplets", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option("--out", "-o", type=click.Path(file_okay=False, path_type=Path), help="Write the report and figures.")
@click.option("--max-points", type=click.IntRange(min=10), default=1500, show_default=True, help="For the t-SNE.")
@click.option("--no-tsne", is_flag=True, help="Skip the t-SNE figure (the slow part).")
@click.option("--seed", type=SEED_TYPE, default=0, show_default=True)
@workers_option("Torch threads")
@json_option
def diagnose_command(
    checkpoint: Path,
    triplets: Path,
    out: Path | None,
    max_points: int,
    no_tsne: bool,
    seed: int,
    workers: int | None,
    as_json: bool,
) -> None:
    """Feature-collapse diagnostics of CHECKPOINT's latents on TRIPLETS (paper Figure 3).

    Per task: the mean of the normalised latents z; between tasks: the cosine distance of those means;
    margin = mean distance to the nearest other task's mean / mean within-task spread (a sample's cosine
    distance to its task's mean). A small margin means the tasks' features have collapsed together.
    """
    import torch

    from forgevla_cli.federated.checkpoint import load_checkpoint, resolve_global
    from forgevla_cli.jobs.diagnose import diagnose

    torch.set_num_threads(default_workers(workers))
    path = resolve_global(checkpoint)
    report = diagnose(load_checkpoint(path), triplets, out, max_points, not no_tsne, path.name, seed)
    report["checkpoint"] = str(path)
    if as_json:
        echo_json(report)
        return
    click.echo(f"{path} on {triplets}: {report['samples']} samples of {len(report['tasks'])} tasks")
    click.echo(f"{'task':>4}  {'samples':>7}  {'nearest':>7}  {'spread':>7}  instruction")
    for i, t in enumerate(report["tasks"]):
        click.echo(
            f"{t:>4}  {report['counts'][i]:>7}  {report['nearest'][i]:>7.4f}  {report['spread'][i]:>7.4f}  "
            f"{report['instructions'][i]}"
        )
    click.echo(
        f"margin {report['margin']:.3f} (mean nearest distance {report['mean_nearest_distance']:.4f} / "
        f"mean spread {report['mean_spread']:.4f})"
    )
    if out is not None:
        info(f"report and figures in {out}")
