"""Fine-tune the instruction classifier on a public seed set (paper Section 4.1, Table 4).

Seed episodes are selected per task (a fraction p, or one per task), split into train/validation per
task, and trained on random windows with random-shift augmentation; the epoch with the best validation
accuracy (episode level, ties broken by loss) is kept (early stopping with patience).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import torch

from forgevla_cli.errors import DatasetError, UsageError
from forgevla_cli.models.backbones import build_backbone
from forgevla_cli.models.classifier import (
    InstructionClassifier,
    classifier_payload,
    combine_windows,
    confusion_matrix,
    frame_offsets,
    window_log_probs,
    window_starts,
)
from forgevla_cli.models.inputs import EpisodeInputs, episode_inputs, random_shift, window_batch
from forgevla_cli.training.seed_set import SeedSet, select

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
class TrainResult:
    payload: dict[str, Any]
    report: dict[str, Any]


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
    starts = [window_starts(len(ep), window, stride) for ep in inputs]
    per_episode = window_log_probs(model, inputs, starts, window, offsets, reference, batch_size)
    labels, confs, losses = [], [], []
    for e, rows in enumerate(per_episode):
        label, conf, _ = combine_windows(rows)
        labels.append(label)
        confs.append(conf)
        if targets is not None:
            losses.append(-rows[:, targets[e]].mean())
    return labels, confs, float(np.mean(losses)) if losses else float("nan")


@dataclass
class _Split:
    """The selected episodes decoded for training and validation, with the normalisation they used."""

    train_idx: list[int]
    val_idx: list[int]
    train_in: list[EpisodeInputs]
    val_in: list[EpisodeInputs]
    train_y: list[int]
    val_y: list[int]
    action_mean: npt.NDArray[np.float32]
    action_std: npt.NDArray[np.float32]


def _split(seed_set: SeedSet, options: TrainOptions, size: tuple[int, int]) -> _Split:
    m = len(seed_set.instructions)
    train_idx, val_idx = select(
        seed_set.episodes, m, options.fraction, options.one_per_task, options.val_fraction, options.seed
    )
    acts = np.concatenate([seed_set.episodes[i].actions for i in train_idx])
    action_mean = acts.mean(0).astype(np.float32)
    action_std = acts.std(0).astype(np.float32)
    action_std[action_std < 1e-6] = 1.0

    def prepare(i: int) -> EpisodeInputs:
        ep = seed_set.episodes[i]
        return episode_inputs(ep.frames, ep.actions, size, action_mean, action_std)

    return _Split(
        train_idx,
        val_idx,
        [prepare(i) for i in train_idx],
        [prepare(i) for i in val_idx],
        [seed_set.episodes[i].task for i in train_idx],
        [seed_set.episodes[i].task for i in val_idx],
        action_mean,
        action_std,
    )


@dataclass
class _Fit:
    curves: list[dict[str, Any]]
    best_epoch: int
    samples: int
    wall: float


@dataclass
class _Step:
    """One optimizer step per batch of windows (random-shift augmentation, clipped gradients)."""

    model: InstructionClassifier
    params: list[torch.nn.Parameter]
    optimizer: torch.optim.Optimizer
    schedule: torch.optim.lr_scheduler.LRScheduler
    gen: torch.Generator
    offsets: npt.NDArray[np.int64]
    options: TrainOptions

    def epoch(
        self, inputs: list[EpisodeInputs], targets: list[int], pairs: list[tuple[int, int]]
    ) -> tuple[list[float], int]:
        """Train on ``pairs`` (episode, window start) in order; the batch losses and correct windows."""
        o = self.options
        losses = []
        correct = 0
        for b in range(0, len(pairs), o.batch_size):
            chosen = pairs[b : b + o.batch_size]
            images, actions = window_batch(inputs, chosen, o.window, self.offsets, o.reference)
            if o.shift:
                images = random_shift(images, o.shift, self.gen)
            target = torch.tensor([targets[e] for e, _ in chosen])
            logits, _ = self.model(images, actions)
            loss = torch.nn.functional.cross_entropy(logits, target, label_smoothing=0.05)
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(self.params, 1.0)
            self.optimizer.step()
            self.schedule.step()
            losses.append(float(loss.detach()))
            correct += int((logits.argmax(-1) == target).sum())
        return losses, correct


def _fit(
    model: InstructionClassifier,
    data: _Split,
    options: TrainOptions,
    lr: float,
    stride: int,
    on_epoch: Callable[[dict[str, Any]], None] | None,
) -> _Fit:
    """Epochs of random windows (cosine schedule after a warmup); keeps the best validation epoch's weights
    in ``model`` and stops after ``patience`` epochs without gain."""
    window = options.window
    offsets = frame_offsets(window, options.frames)
    train_in, val_in = data.train_in, data.val_in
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
    step = _Step(model, params, optimizer, schedule, torch.Generator().manual_seed(options.seed), offsets, options)
    rng = np.random.default_rng(options.seed)
    curves: list[dict[str, Any]] = []
    best: tuple[float, float] | None = None
    best_state: dict[str, torch.Tensor] | None = None
    best_epoch = 0
    stale = 0
    started = time.perf_counter()
    samples = 0
    for epoch in range(1, options.epochs + 1):
        model.train()
        # one random window per evaluation window of each episode, and at least MIN_EPOCH_WINDOWS
        owners = [e for e, ep in enumerate(train_in) for _ in window_starts(len(ep), window, stride)]
        if len(owners) < MIN_EPOCH_WINDOWS:
            owners = [owners[k % len(owners)] for k in range(MIN_EPOCH_WINDOWS)]
        pairs = [(e, int(rng.integers(0, len(train_in[e]) - window + 1))) for e in owners]
        order = rng.permutation(len(pairs))
        losses, correct = step.epoch(train_in, data.train_y, [pairs[k] for k in order])
        samples += len(pairs)
        row: dict[str, Any] = {
            "epoch": epoch,
            "train_loss": float(np.mean(losses)),
            "train_window_accuracy": correct / max(1, len(pairs)),
        }
        if val_in:
            pred, _, val_loss = predict_episodes(
                model, val_in, window, stride, offsets, options.reference, targets=data.val_y
            )
            row["val_accuracy"] = float(np.mean([p == t for p, t in zip(pred, data.val_y, strict=True)]))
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
    return _Fit(curves, best_epoch, samples, wall)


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
    backbone = build_backbone(options.backbone)
    model = InstructionClassifier(backbone, m, seed_set.action_dim)
    lr = options.lr or DEFAULT_LR[str(backbone.config["kind"])]
    data = _split(seed_set, options, backbone.image_size)
    if on_start:
        on_start(options.epochs)
    fit = _fit(model, data, options, lr, stride, on_epoch)
    offsets = frame_offsets(window, frames)
    train_pred, _, _ = predict_episodes(model, data.train_in, window, stride, offsets, options.reference)
    eval_in, eval_y = (data.val_in, data.val_y) if data.val_in else (data.train_in, data.train_y)
    eval_pred, _, _ = predict_episodes(model, eval_in, window, stride, offsets, options.reference)
    train_acc = float(np.mean([p == t for p, t in zip(train_pred, data.train_y, strict=True)]))
    val_acc = float(np.mean([p == t for p, t in zip(eval_pred, eval_y, strict=True)])) if data.val_in else None
    head = {
        "window": window,
        "frames": frames,
        "stride": stride,
        "action_dim": seed_set.action_dim,
        "camera": seed_set.camera,
        "fps": seed_set.fps,
        "reference": options.reference,
    }
    norm = {"action_mean": data.action_mean.tolist(), "action_std": data.action_std.tolist()}
    report: dict[str, Any] = {
        "instructions": seed_set.instructions,
        "backbone": {k: v for k, v in backbone.config.items() if k != "fingerprint"},
        "episodes": {"seed": len(seed_set.episodes), "train": len(data.train_idx), "val": len(data.val_idx)},
        "fraction": 1.0 if options.one_per_task else options.fraction,
        "one_per_task": options.one_per_task,
        "epochs_run": len(fit.curves),
        "best_epoch": fit.best_epoch,
        "lr": lr,
        "train_accuracy": train_acc,
        "val_accuracy": val_acc,
        "confusion": confusion_matrix(eval_y, eval_pred, m),
        "confusion_split": "val" if data.val_in else "train",
        "trainable_parameters": model.trainable_count(),
        "total_parameters": sum(p.numel() for p in model.parameters()),
        "train_seconds": round(fit.wall, 2),
        "train_samples_per_s": round(fit.samples / fit.wall, 1) if fit.wall > 0 else None,
        "curves": fit.curves,
        "notes": list(seed_set.notes)
        + ([] if data.val_in else ["no validation episodes (too few per task): trained all epochs, no early stopping"]),
    }
    training = {
        k: report[k]
        for k in ("episodes", "fraction", "one_per_task", "epochs_run", "best_epoch", "lr", "train_accuracy")
    }
    training["val_accuracy"] = val_acc if val_acc is not None else -1.0
    training["seed"] = options.seed
    payload = classifier_payload(model, seed_set.instructions, head, norm, training)
    return TrainResult(payload, report)
