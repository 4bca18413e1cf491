"""``forgevla diagnose``: the collapse statistics of a checkpoint's latents on triplets, and the figures."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from forgevla_cli.analysis.collapse import collapse_stats, subsample, tsne_2d
from forgevla_cli.federated.checkpoint import GlobalCheckpoint


def diagnose(
    checkpoint: GlobalCheckpoint,
    triplets: Path,
    out: Path | None = None,
    max_points: int = 1500,
    tsne: bool = True,
    title: str = "",
    seed: int = 0,
) -> dict[str, Any]:
    """Per-task mean latents, their distance matrix and margin; with ``out``, writes diagnose.json,
    distances.png and (``tsne``) tsne.png there."""
    from forgevla_cli.fsutil import atomic_write_json
    from forgevla_cli.models.policy import policy_from_checkpoint
    from forgevla_cli.plots import plot_embedding, plot_matrix
    from forgevla_cli.training.policy import sample_latents, site_data

    instructions = list(checkpoint.instructions)
    model = policy_from_checkpoint(checkpoint)
    data = site_data(checkpoint, triplets, model)
    z = sample_latents(model, data, instructions)
    stats = collapse_stats(z, data.tasks)
    report = {
        "round": checkpoint.round,
        "samples": len(data),
        "episodes": data.episodes,
        **stats.to_dict(instructions),
    }
    if out is not None:
        name = title or f"round {checkpoint.round}"
        labels = [instructions[t] for t in stats.tasks]
        plot_matrix(stats.distances.tolist(), labels, out / "distances.png", f"{name}: cosine distance of task means")
        if tsne and len(stats.tasks) > 1:
            pick = subsample(len(z), data.tasks, max_points, seed)
            xy = tsne_2d(z[pick], seed)
            caption = f"{name}: t-SNE (margin {stats.margin:.2f})"
            plot_embedding(xy, data.tasks[pick], instructions, out / "tsne.png", caption)
            report["tsne_points"] = len(pick)
        atomic_write_json(out / "diagnose.json", report)
    return report
