"""The embodied instruction classifier (paper Section 4.1) and its file ``classifier.pt``.

Backbone + attention pooling + linear over the M instructions. Its input is a vision-action pair: a few
frames spread over a window of an episode and that window's actions as tokens. An episode's label
combines its windows: the mean log-probability per instruction, renormalised, is the episode's
distribution; its top entry is the label and that probability the confidence.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from torch import nn

from forgevla_cli.errors import ForgevlaError
from forgevla_cli.fsutil import atomic_file
from forgevla_cli.models.backbones import Backbone, build_backbone
from forgevla_cli.models.inputs import EpisodeInputs, window_batch
from forgevla_cli.torchfiles import check_finite, load_format_file

FORMAT = {"name": "forgevla-classifier", "version": 1}
REQUIRED = ("format", "instructions", "backbone", "head", "params", "norm")

WINDOW_DEFAULTS: dict[str, Any] = {"window": 24, "frames": 4, "stride": 12}


class ClassifierFileError(ForgevlaError):
    """A file that is not a valid classifier."""


class AttentionPool(nn.Module):
    """A learned query attends over the hidden states: one vector per input, weights summing to 1."""

    def __init__(self, dim: int, heads: int = 4) -> None:
        super().__init__()
        self.heads = heads if dim % heads == 0 else 1
        self.query = nn.Parameter(torch.randn(self.heads, dim // self.heads) * 0.02)
        self.key = nn.Linear(dim, dim)
        self.value = nn.Linear(dim, dim)
        self.norm = nn.LayerNorm(dim)

    def forward(self, hidden: torch.Tensor, valid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Returns the pooled B x D and the weights B x heads x L (each row sums to 1 over valid positions)."""
        b, length, d = hidden.shape
        k = self.key(hidden).view(b, length, self.heads, -1)
        v = self.value(hidden).view(b, length, self.heads, -1)
        scores = torch.einsum("blhe,he->bhl", k, self.query) / (k.shape[-1] ** 0.5)
        scores = scores.masked_fill(~valid[:, None, :], float("-inf"))
        weights = scores.softmax(-1)
        pooled = torch.einsum("bhl,blhe->bhe", weights, v).reshape(b, d)
        return self.norm(pooled), weights


class InstructionClassifier(nn.Module):
    """(frames of a window, the window's actions) -> logits over the M instructions."""

    def __init__(self, backbone: Backbone, num_instructions: int, action_dim: int) -> None:
        super().__init__()
        self.backbone = backbone
        dim = backbone.hidden_size
        self.action_proj = nn.Sequential(nn.Linear(action_dim, dim), nn.GELU(), nn.Linear(dim, dim))
        self.pool = AttentionPool(dim)
        self.head = nn.Linear(dim, num_instructions)

    def forward(self, frames: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``frames`` B x F x 3 x H x W in [0, 1], ``actions`` B x W x A (normalised) -> logits, pool weights."""
        hidden, valid = self.backbone.encode(frames, extra=self.action_proj(actions))
        pooled, weights = self.pool(hidden, valid)
        return self.head(pooled), weights

    def head_state(self) -> dict[str, torch.Tensor]:
        """Everything but the backbone."""
        return {k: v.detach().clone() for k, v in self.state_dict().items() if not k.startswith("backbone.")}

    def trainable_count(self) -> int:
        return sum(p.numel() for p in self.parameters() if p.requires_grad)


def window_starts(length: int, window: int, stride: int) -> list[int]:
    """Start indices of the evaluation windows of an episode: every ``stride``, the last one flush with the end."""
    if length < window:
        return []
    starts = list(range(0, length - window + 1, stride))
    if starts[-1] != length - window:
        starts.append(length - window)
    return starts


def frame_offsets(window: int, frames: int) -> npt.NDArray[np.int64]:
    """Which samples of a window are shown as frames: every ``window // frames``, the last one included.

    On that grid, windows a multiple of the step apart show the same frames, so annotation decodes each
    frame once (with the default window 12, frames 4 and stride 6: a third of the frames).
    """
    step = max(1, window // frames)
    return (window - 1 - step * np.arange(frames)[::-1]).astype(np.int64)


def combine_windows(log_probs: npt.NDArray[np.float64]) -> tuple[int, float, npt.NDArray[np.float64]]:
    """Windows x M log-probabilities -> (label, confidence, episode distribution).

    The episode distribution is the renormalised geometric mean of the windows' (mean log-probability):
    a product of experts that no single confident window can dominate.
    """
    mean = log_probs.mean(axis=0)
    probs = np.exp(mean - mean.max())
    probs /= probs.sum()
    label = int(probs.argmax())
    return label, float(probs[label]), probs


def window_log_probs(
    model: InstructionClassifier,
    inputs: Sequence[EpisodeInputs],
    starts: Sequence[Sequence[int]],
    window: int,
    offsets: npt.NDArray[np.int64],
    reference: bool,
    batch_size: int,
) -> list[npt.NDArray[np.float64]]:
    """Each episode's windows x M log-probabilities; windows of several episodes share a forward pass
    (what makes annotation and validation fast on many short episodes)."""
    episodes = list(inputs)
    pairs = [(e, s) for e, ep_starts in enumerate(starts) for s in ep_starts]
    logp: list[npt.NDArray[np.float64]] = []
    with torch.inference_mode():
        for i in range(0, len(pairs), batch_size):
            images, actions = window_batch(episodes, pairs[i : i + batch_size], window, offsets, reference)
            logits, _ = model(images, actions)
            logp.append(torch.log_softmax(logits, -1).double().numpy())
    rows = np.concatenate(logp) if logp else np.zeros((0, model.head.out_features))
    bounds = np.concatenate([[0], np.cumsum([len(s) for s in starts])]).astype(np.int64)
    return [rows[bounds[e] : bounds[e + 1]] for e in range(len(starts))]


def confusion_matrix(true: Sequence[int], pred: Sequence[int], m: int) -> list[list[int]]:
    """M x M counts: row the true instruction, column the predicted one."""
    mat = np.zeros((m, m), dtype=np.int64)
    for t, p in zip(true, pred, strict=True):
        mat[t, p] += 1
    return [[int(x) for x in row] for row in mat]


class Classifier:
    """A loaded classifier file: the network plus what its inputs need (windows, normalisation)."""

    def __init__(self, data: dict[str, Any]) -> None:
        self.data = data
        self.instructions: list[str] = list(data["instructions"])
        head = data["head"]
        self.window = int(head["window"])
        self.frames = int(head["frames"])
        self.stride = int(head["stride"])
        self.action_dim = int(head["action_dim"])
        self.camera: str = str(head["camera"])
        self.reference = bool(head.get("reference", False))
        self.fps = float(head.get("fps") or 0.0)
        self.action_mean = np.asarray(data["norm"]["action_mean"], dtype=np.float32)
        self.action_std = np.asarray(data["norm"]["action_std"], dtype=np.float32)
        backbone = build_backbone(data["backbone"])
        self.model = InstructionClassifier(backbone, len(self.instructions), self.action_dim)
        self.model.backbone.load_state_dict(data["params"]["backbone"])
        self.model.load_state_dict({**self.model.state_dict(), **data["params"]["head"]})
        self.model.eval()

    @property
    def image_size(self) -> tuple[int, int]:
        return self.model.backbone.image_size


def classifier_payload(
    model: InstructionClassifier,
    instructions: list[str],
    head: dict[str, Any],
    norm: dict[str, Any],
    training: dict[str, Any],
) -> dict[str, Any]:
    """The dict ``torch.save`` writes: tensors and plain values only."""
    return {
        "format": dict(FORMAT),
        "instructions": list(instructions),
        "backbone": dict(model.backbone.config),
        "head": dict(head),
        "params": {"backbone": model.backbone.saved_state(), "head": model.head_state()},
        "norm": norm,
        "training": training,
    }


def save_classifier(path: Path, payload: dict[str, Any]) -> None:
    """Write atomically (temp file beside it, fsync, rename); a NaN or infinity is refused first."""
    check_finite(payload, path, "classifier", ClassifierFileError)
    with atomic_file(path) as f:
        torch.save(payload, f)


def load_classifier_file(path: Path) -> dict[str, Any]:
    """Load and validate a classifier file (``weights_only=True``: nothing but tensors is unpickled)."""
    data = load_format_file(path, FORMAT, "classifier", ClassifierFileError, REQUIRED)
    params = data["params"]
    if not isinstance(params, dict) or not {"backbone", "head"} <= set(params):
        raise ClassifierFileError(f"{path}: classifier params are malformed")
    instructions = data["instructions"]
    if not isinstance(instructions, list) or not instructions or not all(isinstance(s, str) for s in instructions):
        raise ClassifierFileError(f"{path}: classifier instruction list is malformed")
    return data


def load_classifier(path: Path) -> Classifier:
    """A ready-to-run classifier from its file; a mismatched or damaged file is one clear error."""
    data = load_classifier_file(path)
    try:
        return Classifier(data)
    except (RuntimeError, KeyError, IndexError, ValueError, TypeError, AttributeError) as err:
        text = " ".join(str(err).split())[:160]
        raise ClassifierFileError(f"{path}: weights do not fit the classifier's config ({text})") from err
