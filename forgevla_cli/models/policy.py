"""The vision-language-action policy stored in global checkpoints.

encoder: a backbone over the current frame of each of its cameras (``cameras``, in order: one image
window each), the instruction text and the robot state (one
projected token) -> attention pooling -> the latent z (what the contrastive planning loss and the
prototypes use); decoder: an MLP over [z, state] -> a chunk of future actions, normalised with the
checkpoint's statistics. Both backbones of the classifier work (``compact`` and ``hf:PATH``).

:class:`CheckpointPolicy` drives rollouts through the :class:`~forgevla_cli.sim.rollout.Policy` API.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt
import torch
from torch import nn

from forgevla_cli.errors import UsageError
from forgevla_cli.imaging import CAMERA_JPEG_QUALITY, encode_jpeg
from forgevla_cli.models.backbones import Backbone, build_backbone
from forgevla_cli.models.classifier import AttentionPool
from forgevla_cli.models.inputs import decode_frame

# The policy's compact backbone is the classifier's (COMPACT_DEFAULTS: 16-pixel patches, 16 image tokens
# at 64 x 64, dropout 0.1): every figure in pipelines/ was measured with it. ``patch = 8`` (64 tokens, about
# twice the training time) and ``dropout`` are overrides of init and the experiment's [policy] table.
POLICY_KEYS = ("chunk", "execute", "decoder_hidden")
POLICY_FLAGS = ("state_delta",)
BACKBONE_OVERRIDES = ("patch", "dropout")
POLICY_DEFAULTS: dict[str, Any] = {
    "kind": "vla",
    "chunk": 8,  # actions predicted per step
    "execute": 4,  # of which a rollout executes the first ones before it looks again
    "decoder_hidden": 256,
    # the policy also sees how the state moved since its previous look (``execute`` steps back): a held
    # object pressed onto its support, or an arm blocked, is still in the frame but not in motion
    "state_delta": False,
    "camera": "",  # the first of ``cameras`` (what readers of one camera take)
    "cameras": [],
    "state_dim": 0,
    "action_dim": 0,
}
DECODER_PREFIX = "decoder."


class VLAPolicy(nn.Module):
    """(frames B x F x 3 x H x W, state B x S normalised, instructions) -> (actions B x chunk x A, z B x d)."""

    def __init__(self, backbone: Backbone, state_dim: int, action_dim: int, chunk: int, hidden: int) -> None:
        super().__init__()
        d = backbone.hidden_size
        self.backbone = backbone
        self.chunk, self.action_dim = chunk, action_dim
        self.state_proj = nn.Linear(state_dim, d)
        self.pool = AttentionPool(d)
        self.decoder = nn.Sequential(
            nn.Linear(d + state_dim, hidden),
            nn.GELU(),
            nn.Linear(hidden, hidden),
            nn.GELU(),
            nn.Linear(hidden, chunk * action_dim),
        )

    def latent(self, images: torch.Tensor, state: torch.Tensor, text: list[str]) -> torch.Tensor:
        hidden, valid = self.backbone.encode(images, extra=self.state_proj(state)[:, None, :], text=text)
        z, _ = self.pool(hidden, valid)
        return z

    def forward(self, images: torch.Tensor, state: torch.Tensor, text: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
        z = self.latent(images, state, text)
        actions = self.decoder(torch.cat([z, state], -1)).view(-1, self.chunk, self.action_dim)
        return actions, z

    @property
    def latent_dim(self) -> int:
        return self.backbone.hidden_size


MAX_CAMERAS = 4


def policy_config(
    backbone: dict[str, Any], state_dim: int, action_dim: int, cameras: str | Sequence[str], **overrides: Any
) -> dict[str, Any]:
    """A checkpoint's ``config``: plain values only. ``cameras``: the one camera, or the cameras in the
    order the model sees them. ``overrides`` are policy keys (``chunk``, ``execute``, ``decoder_hidden``)
    or the compact backbone's ``patch`` and ``dropout``; anything else, or a value out of range, is a
    :class:`UsageError` (callers pass keyword overrides straight through)."""
    check_policy_overrides(overrides, backbone)
    names = check_cameras([cameras] if isinstance(cameras, str) else list(cameras))
    base = {**backbone, **{k: overrides[k] for k in BACKBONE_OVERRIDES if k in overrides}}
    policy = {k: v for k, v in overrides.items() if k not in BACKBONE_OVERRIDES}
    cfg = {**POLICY_DEFAULTS, **policy, "state_dim": state_dim, "action_dim": action_dim}
    cfg.update(camera=names[0], cameras=names, backbone=base)
    return cfg


def check_cameras(names: list[Any]) -> list[str]:
    """One to MAX_CAMERAS distinct, non-empty camera names (a dataset's feature names, never paths)."""
    if not 1 <= len(names) <= MAX_CAMERAS:
        raise UsageError(f"the policy sees 1 to {MAX_CAMERAS} cameras, not {len(names)}")
    if any(not isinstance(n, str) or not n or n != n.strip() for n in names):
        raise UsageError(f"camera names must be non-empty strings: {names!r}")
    if len(set(names)) != len(names):
        raise UsageError(f"a camera is named twice: {names!r}")
    return [str(n) for n in names]


def policy_cameras(config: dict[str, Any]) -> list[str]:
    """The cameras a checkpoint's policy sees, in order (checkpoints before ``cameras`` name one)."""
    return check_cameras(list(config.get("cameras") or [config.get("camera", "")]))


def check_policy_overrides(overrides: dict[str, Any], backbone: dict[str, Any]) -> None:
    """Refuse a policy override that is unknown, of the wrong kind or out of range."""
    for key, value in overrides.items():
        if key in POLICY_FLAGS:
            if not isinstance(value, bool):
                raise UsageError(f"policy {key} = {value!r}: expected true or false")
        elif key in POLICY_KEYS:
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise UsageError(f"policy {key} = {value!r}: expected a positive integer")
        elif key in BACKBONE_OVERRIDES:
            if backbone.get("kind") != "compact":
                raise UsageError(f"policy {key}: applies to the compact backbone only")
            if key == "patch" and (not isinstance(value, int) or isinstance(value, bool) or value not in (8, 16)):
                raise UsageError(f"policy patch = {value!r}: expected 8 or 16 (pixels per image token)")
            if key == "dropout" and (
                not isinstance(value, (int, float)) or isinstance(value, bool) or not 0 <= value < 1
            ):
                raise UsageError(f"policy dropout = {value!r}: expected a number in [0, 1)")
        else:
            known = ", ".join((*POLICY_KEYS, *POLICY_FLAGS, *BACKBONE_OVERRIDES))
            raise UsageError(f"unknown policy key {key!r} (known: {known})")


POLICY_SIZES = ("state_dim", "action_dim", "chunk", "decoder_hidden", "execute")
"""The model config's sizes, each a positive integer (checked before a model is built from them)."""


def build_policy(config: dict[str, Any]) -> VLAPolicy:
    """The VLA policy a model config describes; a config that lacks a size or holds a wrong one (a damaged
    or foreign checkpoint) is one :class:`UsageError`, never a KeyError from deep inside."""
    if config.get("kind") != "vla":
        raise UsageError(f"unknown policy kind {config.get('kind')!r} (this version reads 'vla')")
    for key in POLICY_SIZES:
        value = config.get(key)
        if not isinstance(value, int) or isinstance(value, bool) or not 0 < value <= 1_000_000:
            raise UsageError(f"model config {key} must be a positive integer, not {value!r}")
    if not isinstance(config.get("backbone"), dict):
        raise UsageError("model config backbone must be a table")
    try:
        backbone = build_backbone(dict(config["backbone"]))
    except (KeyError, TypeError, ValueError) as err:
        raise UsageError(f"model config backbone is malformed ({type(err).__name__}: {err})") from err
    return VLAPolicy(
        backbone,
        model_state_dim(config),
        int(config["action_dim"]),
        int(config["chunk"]),
        int(config["decoder_hidden"]),
    )


def model_state_dim(config: dict[str, Any]) -> int:
    """The width of the model's state input: the logged state, and with ``state_delta`` its change too."""
    return int(config["state_dim"]) * (2 if config.get("state_delta") else 1)


def executed_steps(config: dict[str, Any]) -> int:
    """How many actions of a predicted chunk a rollout executes before it looks again (1..chunk)."""
    return max(1, min(int(config["execute"]), int(config["chunk"])))


def state_history(config: dict[str, Any]) -> int:
    """How many steps back ``state_delta`` looks (the policy's previous look: ``execute``); 0 without it."""
    return executed_steps(config) if config.get("state_delta") else 0


def state_input(states: npt.NDArray[np.float32], earlier: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    """The ``state_delta`` input [s, s - s_earlier] (last axis doubled), the one definition that training
    rows and rollouts share."""
    return np.concatenate([states, states - earlier], axis=-1).astype(np.float32)


def with_state_delta(states: npt.NDArray[np.float32], k: int) -> npt.NDArray[np.float32]:
    """One episode's normalised states (T x S) as the model's input with ``state_delta``: each row
    [s_t, s_t - s_max(t-k, 0)] (T x 2S), as a rollout sees them when it looks every k steps (its first
    look has no earlier state: a zero change)."""
    return state_input(states, states[np.maximum(np.arange(len(states)) - k, 0)])


def trainable_names(model: VLAPolicy) -> list[str]:
    """What clients train and send: every parameter of a compact policy; LoRA + heads on an hf backbone."""
    return sorted(n for n, p in model.named_parameters() if p.requires_grad)


def stored_params(model: VLAPolicy) -> dict[str, torch.Tensor]:
    """The tensors a checkpoint holds: every parameter and buffer, except an hf backbone's frozen base
    (read from its folder, checked by fingerprint)."""
    frozen = {n for n, p in model.named_parameters() if not p.requires_grad}
    return {k: v.detach().clone() for k, v in model.state_dict().items() if k not in frozen}


def load_params(model: VLAPolicy, params: dict[str, torch.Tensor]) -> None:
    """Load a checkpoint's ``params`` (all of them must match the model)."""
    own = model.state_dict()
    frozen = {n for n, p in model.named_parameters() if not p.requires_grad}
    expected = set(own) - frozen
    missing, unexpected = sorted(expected - set(params)), sorted(set(params) - expected)
    if missing or unexpected:
        raise UsageError(
            f"checkpoint params do not match the model: missing {missing[:3]}, unexpected {unexpected[:3]}"
        )
    with torch.no_grad():
        for name, value in params.items():
            if own[name].shape != value.shape:
                raise UsageError(
                    f"checkpoint param {name} has shape {tuple(value.shape)}, expected {tuple(own[name].shape)}"
                )
            own[name].copy_(value)


class PolicyWeights(Protocol):
    """What a policy is built from: a global checkpoint's model part
    (:class:`~forgevla_cli.federated.checkpoint.GlobalCheckpoint` is one; this layer does not import it)."""

    @property
    def config(self) -> dict[str, Any]: ...
    @property
    def instructions(self) -> tuple[str, ...]: ...
    @property
    def params(self) -> dict[str, Any]: ...
    @property
    def trainable(self) -> tuple[str, ...]: ...
    @property
    def norm(self) -> dict[str, Any]: ...


def policy_from_checkpoint(checkpoint: PolicyWeights) -> VLAPolicy:
    """The model of a global checkpoint (its own copy of the weights), checked against its trainable list."""
    model = build_policy(checkpoint.config)
    load_params(model, {k: v.clone() for k, v in checkpoint.params.items()})
    if set(trainable_names(model)) != set(checkpoint.trainable):
        raise UsageError("the checkpoint's trainable list does not match its model")
    return model


def frames_tensor(frames: npt.NDArray[np.uint8]) -> torch.Tensor:
    """B x F x H x W x 3 uint8 -> B x F x 3 x H x W float in [0, 1]."""
    return torch.from_numpy(np.ascontiguousarray(frames)).permute(0, 1, 4, 2, 3).float().div_(255.0)


class CheckpointPolicy:
    """Rolls out the policy of a global checkpoint: each camera's frame goes through the same JPEG encoding
    and reduced decode as logged frames do, actions are de-normalised with the checkpoint's statistics."""

    needs_object_state = False
    needs_images = True

    def __init__(self, checkpoint: PolicyWeights) -> None:
        self.config = checkpoint.config
        self.instructions: list[str] = list(checkpoint.instructions)
        self.model = build_policy(self.config)
        load_params(self.model, checkpoint.params)
        self.model.eval()
        norm = checkpoint.norm
        self.state_mean = np.asarray(norm["state_mean"], dtype=np.float32)
        self.state_std = np.asarray(norm["state_std"], dtype=np.float32)
        self.action_mean = np.asarray(norm["action_mean"], dtype=np.float32)
        self.action_std = np.asarray(norm["action_std"], dtype=np.float32)
        self.cameras = policy_cameras(self.config)
        self.camera = self.cameras[0]
        self.execute = executed_steps(self.config)
        self.state_delta = bool(self.config.get("state_delta"))
        self.size = self.model.backbone.image_size
        self.instruction = ""
        self._previous: npt.NDArray[np.float32] | None = None

    def reset(self, task: Any, rng: np.random.Generator) -> None:
        if task.instruction not in self.instructions:
            raise UsageError(f"the checkpoint does not know the instruction {task.instruction!r}")
        self.instruction = task.instruction
        self._previous = None

    def act(self, obs: Any) -> npt.NDArray[np.float32]:
        if len(self.cameras) == 1:  # a one-camera policy takes the suite's frame under any name
            frame = obs.images.get(self.camera)
            frames = [frame if frame is not None else next(iter(obs.images.values()))]
        else:
            missing = [c for c in self.cameras if c not in obs.images]
            if missing:
                raise UsageError(f"the policy sees cameras {self.cameras}; the simulator gave no {missing[0]!r}")
            frames = [obs.images[c] for c in self.cameras]
        images = np.stack([decode_frame(encode_jpeg(f, CAMERA_JPEG_QUALITY), self.size) for f in frames])
        previous, self._previous = self._previous, np.asarray(obs.state, dtype=np.float32)
        return self.predict(images, obs.state, previous)[: self.execute]

    def predict(
        self,
        images: npt.NDArray[np.uint8],
        state: npt.NDArray[np.float32],
        previous: npt.NDArray[np.float32] | None = None,
    ) -> npt.NDArray[np.float32]:
        """The whole predicted chunk (de-normalised) for frames already at the model's size: one
        H x W x 3 frame, or F x H x W x 3 (one per camera, in ``cameras`` order). ``previous``: the
        state at the policy's previous look, for a ``state_delta`` policy (None: no change yet)."""
        if images.ndim == 3:
            images = images[None]
        norm_state = (np.asarray(state, dtype=np.float32) - self.state_mean) / self.state_std
        if self.state_delta:
            before = (
                norm_state
                if previous is None
                else (np.asarray(previous, np.float32) - self.state_mean) / self.state_std
            )
            norm_state = state_input(norm_state, before)
        with torch.inference_mode():
            chunk, _ = self.model(frames_tensor(images[None]), torch.from_numpy(norm_state[None]), [self.instruction])
        return np.asarray(chunk[0].numpy() * self.action_std + self.action_mean, dtype=np.float32)
