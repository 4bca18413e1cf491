"""Fine-tune the instruction classifier on a public seed set (paper Section 4.1, Table 4).

Seed episodes are selected per task (a fraction p, or one per task), split into train/validation per
task, and trained on random windows with random-shift augmentation; the epoch with the best validation
accuracy (episode level, ties broken by loss) is kept (early stopping with patience).
"""

from __future__ import annotations

import math
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch

from forgevla_cli.dataset.labels import label_of, load_labels
from forgevla_cli.dataset.reader import Dataset, is_dataset, open_dataset
from forgevla_cli.errors import DatasetError, UsageError
from forgevla_cli.logs.episode import ExtractOptions
from forgevla_cli.models.backbones import build_backbone
from forgevla_cli.models.classifier import (
    InstructionClassifier,
    classifier_payload,
    combine_windows,
    frame_offsets,
    window_starts,
)
from forgevla_cli.models.inputs import EpisodeInputs, episode_inputs, random_shift, window_batch

DEFAULT_LR = {"compact": 1e-3, "hf": 2e-4}
MIN_EPOCH_WINDOWS = 512
MIN_EPOCHS = 15
"""Small seed sets (one episode per task) still get enough optimizer steps per epoch."""


@dataclass(frozen=True)
class TrainOptions:
    backbone: dict[str, Any]
    fraction: float = 1.0
    one_per_task: bool = False
    epochs: int = 40
    lr: float | None = None
    batch_size: int = 32
    val_fraction: float = 0.2
    patience: int = 8
    seed: int = 0
    window: int = 12
    frames: int = 4
    stride: int | None = None
    camera: str | None = None
    shift: int = 4
    reference: bool = False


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


def load_seed(
    paths: Sequence[Path],
    instructions: list[str] | None,
    labels_path: Path | None,
    ingest_options: ExtractOptions,
    camera: str | None = None,
    workers: int = 1,
) -> SeedSet:
    """Annotated datasets, or logs plus a labels file (ingested into a temp folder), -> labelled episodes."""
    labels = load_labels(labels_path) if labels_path is not None else None
    raw: list[tuple] = []
    cams: set[str] = set()
    fps: list[float] = []
    dims: set[int] = set()
    logs = [p for p in paths if not is_dataset(p)]
    if logs and labels is None:
        raise UsageError(f"{logs[0]}: is not a dataset; seed logs need --labels FILE (their instructions)")

    def add(ds: Dataset) -> None:
        eps, cam = _from_dataset(ds, camera, labels)
        raw.extend(eps)
        cams.add(cam)
        fps.append(ds.fps)
        dims.add(int(ds.info["action_dim"]))

    for path in paths:
        if is_dataset(path):
            add(open_dataset(path))
    if logs:
        from forgevla_cli.jobs.ingest import ingest

        with tempfile.TemporaryDirectory(prefix="forgevla-seed-") as tmp:
            report = ingest(logs, Path(tmp) / "episodes", ingest_options, workers=workers)
            if report.failed:
                raise DatasetError(report.failed[0].error or report.failed[0].path)
            add(open_dataset(Path(tmp) / "episodes"))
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


@dataclass
class TrainResult:
    payload: dict[str, Any]
    report: dict[str, Any]


def _confusion(true: list[int], pred: list[int], m: int) -> list[list[int]]:
    mat = np.zeros((m, m), dtype=np.int64)
    for t, p in zip(true, pred, strict=True):
        mat[t, p] += 1
    return mat.tolist()


def predict_episodes(
    model: InstructionClassifier,
    inputs: list[EpisodeInputs],
    window: int,
    stride: int,
    offsets: npt.NDArray[np.int64],
    reference: bool,
    batch_size: int = 64,
    targets: list[int] | None = None,
) -> tuple[list[int], list[float], float]:
    """Episode labels, confidences and (with ``targets``) the mean window cross-entropy."""
    model.eval()
    pairs = [(e, s) for e, ep in enumerate(inputs) for s in window_starts(len(ep), window, stride)]
    logp: list[npt.NDArray[np.float64]] = []
    with torch.no_grad():
        for i in range(0, len(pairs), batch_size):
            images, actions = window_batch(inputs, pairs[i : i + batch_size], window, offsets, reference)
            logits, _ = model(images, actions)
            logp.append(torch.log_softmax(logits, -1).double().numpy())
    all_logp = np.concatenate(logp) if logp else np.zeros((0, 0))
    labels, confs, losses = [], [], []
    counts = np.bincount([e for e, _ in pairs], minlength=len(inputs))
    bounds = np.concatenate([[0], np.cumsum(counts)])
    for e in range(len(inputs)):
        rows = all_logp[bounds[e] : bounds[e + 1]]  # pairs are grouped by episode
        label, conf, _ = combine_windows(rows)
        labels.append(label)
        confs.append(conf)
        if targets is not None:
            losses.append(-rows[:, targets[e]].mean())
    return labels, confs, float(np.mean(losses)) if losses else float("nan")


def train_classifier(
    seed_set: SeedSet,
    options: TrainOptions,
    on_epoch: Callable[[dict[str, Any]], None] | None = None,
    on_start: Callable[[int], None] | None = None,
) -> TrainResult:
    """Train on the selected seed episodes; returns the classifier file's payload and the report."""
    torch.manual_seed(options.seed)
    m = len(seed_set.instructions)
    window, frames = options.window, options.frames
    stride = options.stride or max(1, window // 2)
    if frames < 1 or frames > window:
        raise UsageError(f"--frames must be between 1 and the window ({window}), not {frames}")
    for ep in seed_set.episodes:
        if ep.actions.shape[0] < window:
            raise DatasetError(
                f"{ep.source}: seed episode has {ep.actions.shape[0]} samples, shorter than one window ({window})"
            )
    train_idx, val_idx = select(
        seed_set.episodes, m, options.fraction, options.one_per_task, options.val_fraction, options.seed
    )
    backbone = build_backbone(options.backbone)
    model = InstructionClassifier(backbone, m, seed_set.action_dim)
    kind = str(backbone.config["kind"])
    lr = options.lr or DEFAULT_LR[kind]
    acts = np.concatenate([seed_set.episodes[i].actions for i in train_idx])
    action_mean = acts.mean(0).astype(np.float32)
    action_std = acts.std(0).astype(np.float32)
    action_std[action_std < 1e-6] = 1.0
    offsets = frame_offsets(window, frames)
    size = backbone.image_size

    def prepare(i: int) -> EpisodeInputs:
        ep = seed_set.episodes[i]
        return episode_inputs(ep.frames, ep.actions, size, action_mean, action_std)

    train_in = [prepare(i) for i in train_idx]
    val_in = [prepare(i) for i in val_idx]
    train_y = [seed_set.episodes[i].task for i in train_idx]
    val_y = [seed_set.episodes[i].task for i in val_idx]
    params = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(params, lr=lr, weight_decay=1e-2)
    per_epoch = max(MIN_EPOCH_WINDOWS, sum(len(window_starts(len(ep), window, stride)) for ep in train_in))
    steps_per_epoch = max(1, math.ceil(per_epoch / options.batch_size))
    total = steps_per_epoch * options.epochs
    warmup = min(steps_per_epoch, total // 10 + 1)
    schedule = torch.optim.lr_scheduler.LambdaLR(
        optimizer,
        lambda s: min(1.0, (s + 1) / warmup) * 0.5 * (1 + math.cos(math.pi * min(1.0, s / max(1, total)))),
    )
    gen = torch.Generator().manual_seed(options.seed)
    rng = np.random.default_rng(options.seed)
    curves: list[dict[str, Any]] = []
    best: tuple[float, float] | None = None
    best_state: dict[str, torch.Tensor] | None = None
    best_epoch = 0
    stale = 0
    started = time.perf_counter()
    samples = 0
    if on_start:
        on_start(options.epochs)
    for epoch in range(1, options.epochs + 1):
        model.train()
        # one random window per evaluation window of each episode, and at least MIN_EPOCH_WINDOWS
        owners = [e for e, ep in enumerate(train_in) for _ in window_starts(len(ep), window, stride)]
        if len(owners) < MIN_EPOCH_WINDOWS:
            owners = [owners[k % len(owners)] for k in range(MIN_EPOCH_WINDOWS)]
        pairs = [(e, int(rng.integers(0, len(train_in[e]) - window + 1))) for e in owners]
        order = rng.permutation(len(pairs))
        losses = []
        correct = 0
        for b in range(0, len(order), options.batch_size):
            chosen = [pairs[k] for k in order[b : b + options.batch_size]]
            images, actions = window_batch(train_in, chosen, window, offsets, options.reference)
            if options.shift:
                images = random_shift(images, options.shift, gen)
            target = torch.tensor([train_y[e] for e, _ in chosen])
            logits, _ = model(images, actions)
            loss = torch.nn.functional.cross_entropy(logits, target, label_smoothing=0.05)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(params, 1.0)
            optimizer.step()
            schedule.step()
            losses.append(float(loss.detach()))
            correct += int((logits.argmax(-1) == target).sum())
            samples += len(chosen)
        row: dict[str, Any] = {
            "epoch": epoch,
            "train_loss": float(np.mean(losses)),
            "train_window_accuracy": correct / max(1, len(pairs)),
        }
        if val_in:
            pred, _, val_loss = predict_episodes(
                model, val_in, window, stride, offsets, options.reference, targets=val_y
            )
            row["val_accuracy"] = float(np.mean([p == t for p, t in zip(pred, val_y, strict=True)]))
            row["val_loss"] = val_loss
            score = (row["val_accuracy"], -val_loss)
            if best is None or score > best:
                best, best_epoch, stale = score, epoch, 0
                best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
            else:
                stale += 1
        curves.append(row)
        if on_epoch:
            on_epoch(row)
        # from-scratch models sit at chance for a few epochs first: no early stop during that warm-up
        if val_in and stale >= options.patience and epoch >= min(options.epochs, MIN_EPOCHS):
            break
    wall = time.perf_counter() - started
    if best_state is not None:
        model.load_state_dict(best_state)
    else:
        best_epoch = len(curves)
    train_pred, _, _ = predict_episodes(model, train_in, window, stride, offsets, options.reference)
    eval_in, eval_y = (val_in, val_y) if val_in else (train_in, train_y)
    eval_pred, _, _ = predict_episodes(model, eval_in, window, stride, offsets, options.reference)
    train_acc = float(np.mean([p == t for p, t in zip(train_pred, train_y, strict=True)]))
    val_acc = float(np.mean([p == t for p, t in zip(eval_pred, eval_y, strict=True)])) if val_in else None
    head = {
        "window": window,
        "frames": frames,
        "stride": stride,
        "action_dim": seed_set.action_dim,
        "camera": seed_set.camera,
        "fps": seed_set.fps,
        "reference": options.reference,
    }
    norm = {"action_mean": action_mean.tolist(), "action_std": action_std.tolist()}
    report: dict[str, Any] = {
        "instructions": seed_set.instructions,
        "backbone": {k: v for k, v in backbone.config.items() if k != "fingerprint"},
        "episodes": {"seed": len(seed_set.episodes), "train": len(train_idx), "val": len(val_idx)},
        "fraction": 1.0 if options.one_per_task else options.fraction,
        "one_per_task": options.one_per_task,
        "epochs_run": len(curves),
        "best_epoch": best_epoch,
        "lr": lr,
        "train_accuracy": train_acc,
        "val_accuracy": val_acc,
        "confusion": _confusion(eval_y, eval_pred, m),
        "confusion_split": "val" if val_in else "train",
        "trainable_parameters": model.trainable_count(),
        "total_parameters": sum(p.numel() for p in model.parameters()),
        "train_seconds": round(wall, 2),
        "train_samples_per_s": round(samples / wall, 1) if wall > 0 else None,
        "curves": curves,
        "notes": list(seed_set.notes)
        + ([] if val_in else ["no validation episodes (too few per task): trained all epochs, no early stopping"]),
    }
    training = {
        k: report[k]
        for k in ("episodes", "fraction", "one_per_task", "epochs_run", "best_epoch", "lr", "train_accuracy")
    }
    training["val_accuracy"] = val_acc if val_acc is not None else -1.0
    training["seed"] = options.seed
    payload = classifier_payload(model, seed_set.instructions, head, norm, training)
    return TrainResult(payload, report)
