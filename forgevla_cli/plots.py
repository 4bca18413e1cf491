"""PNG figures (matplotlib, headless Agg backend), written atomically."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from forgevla_cli.fsutil import atomic_file


def _figure() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file(path) as f:
        fig.savefig(f, format="png", dpi=120, bbox_inches="tight")
    _figure().close(fig)


def plot_confusion(matrix: list[list[int]], labels: list[str], path: Path, title: str = "confusion matrix") -> None:
    """Rows: true instruction; columns: predicted."""
    plt = _figure()
    m = len(labels)
    side = max(4.0, 0.45 * m + 2)
    fig, ax = plt.subplots(figsize=(side + 1.5, side))
    image = ax.imshow(matrix, cmap="Blues")
    fig.colorbar(image, ax=ax, fraction=0.046)
    short = [s if len(s) <= 32 else s[:30] + ".." for s in labels]
    ax.set_xticks(range(m), [str(i) for i in range(m)])
    ax.set_yticks(range(m), [f"{s} ({i})" for i, s in enumerate(short)], fontsize=7)
    ax.set_xlabel("predicted")
    ax.set_ylabel("true")
    ax.set_title(title)
    top = max((max(r) for r in matrix), default=0)
    for i, row in enumerate(matrix):
        for j, v in enumerate(row):
            if v:
                ax.text(j, i, str(v), ha="center", va="center", fontsize=6, color="white" if v > top / 2 else "black")
    _save(fig, path)


def plot_curves(curves: list[dict[str, Any]], path: Path, keys: tuple[str, ...], title: str) -> None:
    """One line per key over the ``epoch`` (or ``round``) axis; losses left, accuracies right."""
    plt = _figure()
    fig, ax = plt.subplots(figsize=(6, 4))
    x_key = "epoch" if curves and "epoch" in curves[0] else "round"
    xs = [c[x_key] for c in curves]
    right = None
    for key in keys:
        ys = [c.get(key) for c in curves]
        if all(y is None for y in ys):
            continue
        if "accuracy" in key:
            right = right or ax.twinx()
            right.plot(xs, ys, linestyle="--", marker=".", label=key)
            right.set_ylabel("accuracy")
            right.set_ylim(0, 1.02)
        else:
            ax.plot(xs, ys, marker=".", label=key)
    ax.set_xlabel(x_key)
    ax.set_ylabel("loss")
    ax.set_title(title)
    handles, names = ax.get_legend_handles_labels()
    if right is not None:
        h2, n2 = right.get_legend_handles_labels()
        handles, names = handles + h2, names + n2
    ax.legend(handles, names, fontsize=8, loc="center right")
    _save(fig, path)


def plot_matrix(matrix: list[list[float]], labels: list[str], path: Path, title: str) -> None:
    """A square matrix of values (e.g. distances between task means), one row/column per label."""
    plt = _figure()
    m = len(labels)
    side = max(4.0, 0.4 * m + 2)
    fig, ax = plt.subplots(figsize=(side + 1.5, side))
    image = ax.imshow(matrix, cmap="viridis", vmin=0)
    fig.colorbar(image, ax=ax, fraction=0.046)
    ax.set_xticks(range(m), [str(i) for i in range(m)])
    ax.set_yticks(range(m), [f"{s[:30]} ({i})" for i, s in enumerate(labels)], fontsize=7)
    ax.set_title(title)
    _save(fig, path)


def plot_embedding(xy: Any, tasks: Any, labels: list[str], path: Path, title: str) -> None:
    """A 2-D embedding (t-SNE) of samples, coloured by task."""
    plt = _figure()
    fig, ax = plt.subplots(figsize=(6.5, 5))
    present = sorted(set(int(t) for t in tasks))
    if len(present) <= 10:
        colours = [plt.get_cmap("tab10")(i) for i in range(10)]
    else:  # tab20's pairs are two shades of one hue: take the dark ones first
        colours = [plt.get_cmap("tab20")(i) for i in [*range(0, 20, 2), *range(1, 20, 2)]]
    for i, k in enumerate(present):
        sel = tasks == k
        ax.scatter(xy[sel, 0], xy[sel, 1], s=6, color=colours[i % len(colours)], label=f"{k}: {labels[k][:40]}")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(title)
    ax.legend(fontsize=6, markerscale=2, loc="center left", bbox_to_anchor=(1.0, 0.5))
    _save(fig, path)


def plot_bars(values: dict[str, float], path: Path, ylabel: str, title: str) -> None:
    """One bar per name (e.g. success rate per method)."""
    plt = _figure()
    fig, ax = plt.subplots(figsize=(max(4.0, 0.8 * len(values) + 1.5), 3.5))
    names = list(values)
    ax.bar(range(len(names)), [values[n] for n in names], color="tab:blue")
    ax.set_xticks(range(len(names)), names, rotation=30, ha="right")
    for i, n in enumerate(names):
        ax.text(i, values[n], f"{values[n]:.2f}", ha="center", va="bottom", fontsize=8)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    _save(fig, path)


def plot_lines(series: dict[str, list[tuple[float, float]]], path: Path, xlabel: str, ylabel: str, title: str) -> None:
    """One line per name over (x, y) points (e.g. the mean local loss per round, per method)."""
    plt = _figure()
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, points in series.items():
        if points:
            ax.plot([p[0] for p in points], [p[1] for p in points], marker=".", label=name)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=8)
    _save(fig, path)


def plot_intervals(
    series: dict[str, list[tuple[float, float, float, float]]], path: Path, xlabel: str, ylabel: str, title: str
) -> None:
    """One line per name over (x, y, low, high) points, the interval as an error bar (e.g. success
    against the local epochs per round, per method)."""
    plt = _figure()
    fig, ax = plt.subplots(figsize=(6, 4))
    for i, (name, points) in enumerate(series.items()):
        shift = 0.03 * (i - (len(series) - 1) / 2)  # side by side where the intervals overlap
        xs = [p[0] + shift for p in points]
        ys = [p[1] for p in points]
        err = [[p[1] - p[2] for p in points], [p[3] - p[1] for p in points]]
        ax.errorbar(xs, ys, yerr=err, marker="o", capsize=3, label=name)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=8)
    _save(fig, path)
