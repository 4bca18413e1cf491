"""The classifier's seed set: labelled episodes (frames still encoded), and its stratified selection
(a fraction p per task, or one per task) and train/validation split (paper Table 4)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from forgevla_cli.dataset.labels import label_of
from forgevla_cli.dataset.reader import Dataset
from forgevla_cli.errors import DatasetError, UsageError


@dataclass
class SeedEpisode:
    """One labelled seed episode (frames still encoded)."""

    task: int
    source: str
    frames: list[bytes]
    actions: npt.NDArray[np.float32]


@dataclass
class SeedSet:
    instructions: list[str]
    episodes: list[SeedEpisode]
    camera: str
    fps: float
    action_dim: int
    notes: list[str] = field(default_factory=list)


def _from_dataset(ds: Dataset, camera: str | None, labels: dict[str, str] | None) -> tuple[list[tuple], str]:
    if not len(ds):
        raise DatasetError(f"{ds.root}: holds no episodes")
    cam = camera or ds.cameras[0]
    if cam not in ds.cameras:
        raise UsageError(f"{ds.root}: has no camera {cam!r} (it has {', '.join(ds.cameras)})")
    out = []
    for ep in ds.episodes():
        task = label_of(ep.source, labels) if labels is not None else ep.task
        if task is None:
            raise DatasetError(
                f"{ds.root}: episode {ep.index} ({ep.source}) has no task (annotate it or give --labels)"
            )
        out.append((task, f"{ep.source}#{ep.segment}" if ep.segment else ep.source, ep.encoded_images[cam], ep.actions))
    return out, cam


def seed_set_from(
    datasets: Sequence[Dataset],
    instructions: list[str] | None,
    labels: dict[str, str] | None,
    camera: str | None = None,
) -> SeedSet:
    """Annotated datasets (or datasets with a labels file) -> labelled episodes, in memory.

    Without ``instructions`` the list is the seed set's tasks in order of appearance."""
    raw: list[tuple] = []
    cams: set[str] = set()
    fps: list[float] = []
    dims: set[int] = set()
    for ds in datasets:
        eps, cam = _from_dataset(ds, camera, labels)
        raw.extend(eps)
        cams.add(cam)
        fps.append(ds.fps)
        dims.add(int(ds.info["action_dim"]))
    if len(cams) > 1 or len(dims) > 1:
        raise DatasetError(f"seed sets differ in camera ({sorted(cams)}) or action dimension ({sorted(dims)})")
    notes = []
    if instructions is None:
        instructions = []
        for task, *_ in raw:
            if task not in instructions:
                instructions.append(task)
        notes.append(f"instructions: the seed set's {len(instructions)}")
    index = {s: i for i, s in enumerate(instructions)}
    episodes = []
    for task, source, frames, actions in raw:
        if task not in index:
            raise DatasetError(f"{source}: task {task!r} is not in the instruction list")
        episodes.append(SeedEpisode(index[task], source, frames, actions))
    present = {e.task for e in episodes}
    missing = [s for i, s in enumerate(instructions) if i not in present]
    if missing:
        raise DatasetError(f"the seed set has no episode of {len(missing)} instruction(s), e.g. {missing[0]!r}")
    return SeedSet(instructions, episodes, cams.pop(), float(np.median(fps)), dims.pop(), notes)


def select(
    episodes: list[SeedEpisode], num_tasks: int, fraction: float, one_per_task: bool, val_fraction: float, seed: int
) -> tuple[list[int], list[int]]:
    """Episode indices (train, val), stratified per task; a fraction keeps round(p n) >= 1 per task."""
    rng = np.random.default_rng(seed)
    train: list[int] = []
    val: list[int] = []
    for task in range(num_tasks):
        idx = [i for i, e in enumerate(episodes) if e.task == task]
        idx = [idx[j] for j in rng.permutation(len(idx))]
        keep = 1 if one_per_task else max(1, round(fraction * len(idx)))
        idx = idx[:keep]
        n_val = min(math.floor(val_fraction * len(idx)), len(idx) - 1)
        val += idx[:n_val]
        train += idx[n_val:]
    return sorted(train), sorted(val)
