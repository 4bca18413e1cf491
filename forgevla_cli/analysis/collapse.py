"""Feature collapse (paper Section 3, Figure 3): when each site sees only a few tasks, the averaged
encoder maps different tasks to nearby latents. Measured on the unit-normalised latents z of held-out
samples: per-task means, their pairwise cosine distances, and a margin = (mean over tasks of the
distance to the nearest other task's mean) / (mean within-task spread), the spread being a sample's
mean cosine distance to its own task's mean. Larger margin: tasks stay apart."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

EPS = 1e-12


@dataclass(frozen=True)
class CollapseStats:
    tasks: list[int]  # the task indices present, in order
    counts: list[int]
    distances: npt.NDArray[np.float64]  # K x K cosine distances between the task means
    nearest: npt.NDArray[np.float64]  # K: distance to the nearest other task's mean
    spread: npt.NDArray[np.float64]  # K: mean cosine distance of the task's samples to its mean
    margin: float

    def to_dict(self, instructions: list[str] | None = None) -> dict[str, Any]:
        return {
            "tasks": self.tasks,
            "instructions": [instructions[t] for t in self.tasks] if instructions else None,
            "counts": self.counts,
            "margin": self.margin,
            "mean_nearest_distance": float(self.nearest.mean()) if len(self.nearest) else None,
            "mean_spread": float(self.spread.mean()) if len(self.spread) else None,
            "nearest": self.nearest.round(6).tolist(),
            "spread": self.spread.round(6).tolist(),
            "distances": self.distances.round(6).tolist(),
        }


def _unit(x: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    return x / np.maximum(np.linalg.norm(x, axis=-1, keepdims=True), EPS)


def collapse_stats(latents: npt.ArrayLike, tasks: npt.ArrayLike) -> CollapseStats:
    """The statistics above for latents (n x d, normalised here) labelled with tasks (n)."""
    z = _unit(np.asarray(latents, dtype=np.float64))
    t = np.asarray(tasks, dtype=np.int64)
    if z.ndim != 2 or len(z) != len(t):
        raise ValueError(f"latents {z.shape} and tasks {t.shape} do not match")
    present = sorted(int(k) for k in np.unique(t))
    means = np.stack([z[t == k].mean(0) for k in present]) if present else np.zeros((0, z.shape[1]))
    unit_means = _unit(means)
    distances = 1.0 - unit_means @ unit_means.T
    np.fill_diagonal(distances, 0.0)
    spread = np.array([float((1.0 - z[t == k] @ unit_means[i]).mean()) for i, k in enumerate(present)])
    if len(present) > 1:
        off = distances + np.diag(np.full(len(present), np.inf))
        nearest = off.min(axis=1)
        margin = float(nearest.mean() / max(float(spread.mean()), EPS))
    else:
        nearest, margin = np.zeros(len(present)), float("nan")
    counts = [int((t == k).sum()) for k in present]
    return CollapseStats(present, counts, distances, nearest, spread, margin)


def tsne_2d(latents: npt.ArrayLike, seed: int = 0) -> npt.NDArray[np.float64]:
    """A 2-D t-SNE embedding (scikit-learn; cosine metric, PCA initialisation)."""
    from sklearn.manifold import TSNE

    z = _unit(np.asarray(latents, dtype=np.float64))
    perplexity = float(min(30.0, max(2.0, (len(z) - 1) / 3)))
    state = seed % 2**32  # scikit-learn takes 32-bit seeds; a smaller one is itself
    tsne = TSNE(n_components=2, perplexity=perplexity, metric="cosine", init="pca", random_state=state)
    return np.asarray(tsne.fit_transform(z), dtype=np.float64)


def subsample(n: int, tasks: npt.NDArray[np.int64], limit: int, seed: int = 0) -> npt.NDArray[np.int64]:
    """At most ``limit`` indices, stratified by task (for the t-SNE, whose cost grows with n^2)."""
    if n <= limit:
        return np.arange(n)
    rng = np.random.default_rng(seed)
    present = np.unique(tasks)
    per = max(1, limit // len(present))
    picks = [rng.permutation(np.flatnonzero(tasks == k))[:per] for k in present]
    return np.sort(np.concatenate(picks))
