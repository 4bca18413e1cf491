"""Policy training: triplets -> in-memory samples, the local-round optimisation (task loss + contrastive
planning loss [+ FedProx]), and the per-task mean latents a site uploads.

One function trains both the central baseline and a site's local round, so the two differ only in data
and options.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from torch.nn import functional as F

from forgevla_cli.dataset.reader import open_dataset
from forgevla_cli.errors import DatasetError, UsageError
from forgevla_cli.imaging import strictly
from forgevla_cli.models.inputs import decode_frame, random_shift
from forgevla_cli.models.policy import (
    DECODER_PREFIX,
    PolicyWeights,
    VLAPolicy,
    frames_tensor,
    policy_cameras,
    state_history,
    with_state_delta,
)
from forgevla_cli.training.losses import contrastive_planning_loss
from forgevla_cli.training.options import RoundOptions

STD_FLOOR = 1e-2  # dimensions that barely move (a fixed wrist angle) are not blown up by normalisation


@dataclass
class PolicyData:
    """Every sample of a set of triplets, decoded to the backbone's size and normalised."""

    frames: npt.NDArray[np.uint8]  # N x F x H x W x 3, the sample's frame of each of the policy's cameras
    states: npt.NDArray[np.float32]  # N x S
    actions: npt.NDArray[np.float32]  # N x chunk x A: the actions from this sample on
    mask: npt.NDArray[np.bool_]  # N x chunk: False past the episode's end
    tasks: npt.NDArray[np.int64]  # N: instruction index
    episodes: int

    def __len__(self) -> int:
        return int(self.tasks.shape[0])


def norm_stats(roots: list[Path]) -> dict[str, list[float]]:
    """Mean and standard deviation (floored) of states and actions over datasets."""
    states, actions = [], []
    for root in roots:
        for ep in open_dataset(root).episodes():
            if ep.states is None:
                raise DatasetError(f"{root}: episode {ep.index} has no state; the policy needs proprioception")
            states.append(ep.states)
            actions.append(ep.actions)
    if not actions:
        raise DatasetError(f"{', '.join(map(str, roots))}: no episodes")
    s, a = np.concatenate(states), np.concatenate(actions)
    return {
        "state_mean": s.mean(0).tolist(),
        "state_std": np.maximum(s.std(0), STD_FLOOR).tolist(),
        "action_mean": a.mean(0).tolist(),
        "action_std": np.maximum(a.std(0), STD_FLOOR).tolist(),
    }


def load_policy_data(
    root: Path, instructions: list[str], config: dict[str, Any], norm: dict[str, Any], size: tuple[int, int]
) -> PolicyData:
    """Read triplets (episodes with a task from ``instructions``) into memory for training."""
    ds = open_dataset(root)
    cameras = policy_cameras(config)
    for camera in cameras:
        if camera not in ds.cameras:
            raise DatasetError(f"{root}: has no camera {camera!r} (it has {', '.join(ds.cameras)})")
    chunk, a_dim, s_dim = int(config["chunk"]), int(config["action_dim"]), int(config["state_dim"])
    history = state_history(config)
    s_mean, s_std = np.asarray(norm["state_mean"], np.float32), np.asarray(norm["state_std"], np.float32)
    a_mean, a_std = np.asarray(norm["action_mean"], np.float32), np.asarray(norm["action_std"], np.float32)
    frames, states, actions, masks, tasks = [], [], [], [], []
    episodes = 0
    for ep in ds.episodes():
        if ep.task is None:
            continue
        if ep.task not in instructions:
            raise DatasetError(f"{root}: episode {ep.index} has task {ep.task!r}, not in the checkpoint's instructions")
        if ep.states is None or ep.states.shape[1] != s_dim or ep.actions.shape[1] != a_dim:
            got = "no state" if ep.states is None else f"state {ep.states.shape[1]}-D, action {ep.actions.shape[1]}-D"
            raise DatasetError(f"{root}: episode {ep.index} has {got}; the policy expects {s_dim}-D / {a_dim}-D")
        n = len(ep)
        try:  # libjpeg's warnings captured: a damaged frame is this one error, not chatter on stderr
            views = [ep.encoded_images[c] for c in cameras]
            frames.append(strictly(lambda: np.stack([[decode_frame(b, size) for b in v] for v in views], 1)))  # noqa: B023
        except Exception as err:
            raise DatasetError(f"{ep.path}: episode {ep.index}: {err}") from err
        norm_s = ((ep.states - s_mean) / s_std).astype(np.float32)
        states.append(with_state_delta(norm_s, history) if history else norm_s)
        norm_a = (ep.actions - a_mean) / a_std
        idx = np.arange(n)[:, None] + np.arange(chunk)[None, :]
        masks.append(idx < n)
        actions.append(norm_a[np.minimum(idx, n - 1)])
        tasks.append(np.full(n, instructions.index(ep.task), dtype=np.int64))
        episodes += 1
    if not episodes:
        raise DatasetError(f"{root}: no annotated episodes (run forgevla annotate first)")
    return PolicyData(
        np.concatenate(frames),
        np.concatenate(states).astype(np.float32),
        np.concatenate(actions).astype(np.float32),
        np.concatenate(masks),
        np.concatenate(tasks),
        episodes,
    )


def site_data(checkpoint: PolicyWeights, triplets: Path, model: VLAPolicy) -> PolicyData:
    """A site's samples for a checkpoint's model; every task in them must be one of its instructions."""
    return load_policy_data(
        triplets, list(checkpoint.instructions), checkpoint.config, checkpoint.norm, model.backbone.image_size
    )


def concat_data(parts: list[PolicyData]) -> PolicyData:
    """Several sites' samples as one set (the centralized baseline trains on their union)."""
    return PolicyData(
        np.concatenate([p.frames for p in parts]),
        np.concatenate([p.states for p in parts]),
        np.concatenate([p.actions for p in parts]),
        np.concatenate([p.mask for p in parts]),
        np.concatenate([p.tasks for p in parts]),
        sum(p.episodes for p in parts),
    )


def steps_for(data_len: int, options: RoundOptions) -> int:
    per_epoch = math.ceil(data_len / options.batch_size)
    total = per_epoch * options.epochs
    return min(total, options.max_steps) if options.max_steps is not None else total


def batch(
    data: PolicyData, idx: npt.NDArray[np.int64], instructions: list[str]
) -> tuple[torch.Tensor, torch.Tensor, list[str]]:
    images = frames_tensor(data.frames[idx])
    return images, torch.from_numpy(data.states[idx]), [instructions[t] for t in data.tasks[idx]]


GRAD_CLIP = 1.0
"""Every step's gradient is clipped to this norm, so no element of AdamW's moments can exceed it (in
absolute value; the second moment's elements lie in [0, GRAD_CLIP**2])."""
MOMENTS = ("exp_avg", "exp_avg_sq")
"""The per-parameter tensors of AdamW (without amsgrad) that a carried state continues, beside ``step``."""
_NOT_HYPER = ("params", "lr", "initial_lr", "param_names")
"""Entries of a saved parameter group that are not hyper-parameters to compare (the learning rate is
set at every step from the round's options)."""


@dataclass
class CarriedOptimizer:
    """A site's AdamW state carried from one local round to the next (kept on the site, never uploaded):
    the moments and step counts continue, so a round does not start with a fresh warmup and the large
    first bias-corrected steps of a fresh Adam. ``state`` is None at first, or when it could not be
    used (``reset`` then says why); :func:`train_round` keeps the state it started from in ``start`` and
    stores the new one in ``state``. Only the moments and step counts of a state are ever used: the
    round's options set every hyper-parameter (``note`` lists those the state recorded otherwise).
    ``client`` and ``origin`` (the sha256 of the federation's round-0 checkpoint) say whose state it is
    (``unchecked`` says what of it could not be checked); ``source`` names its file in messages."""

    state: dict[str, Any] | None = None
    reset: str = ""
    start: dict[str, Any] | None = None  # the state the round started from (a re-run of it starts there)
    note: str = ""
    client: str = ""
    origin: str = ""
    unchecked: str = ""
    source: str = ""

    def notes(self) -> list[str]:
        """What a user is told of this state, one line each: why it started afresh, what of its identity
        could not be checked, the settings it recorded that are not used."""
        return [n for n in (self.reset, self.unchecked, self.note) if n]


def _plain(value: Any) -> bool:
    """A value a parameter group's hyper-parameter can hold (numbers, flags, strings, None, tuples)."""
    if isinstance(value, list | tuple):
        return all(_plain(v) for v in value)
    return value is None or isinstance(value, bool | int | float | str)


def _step_value(step: Any) -> float | None:
    """A step count as a float (from a one-element tensor or a number), or None when it is not a number."""
    if isinstance(step, torch.Tensor):
        if step.numel() != 1 or step.layout != torch.strided or step.dtype == torch.bool or step.is_complex():
            return None
        return float(step.reshape(()).item())
    if isinstance(step, int | float) and not isinstance(step, bool):
        return float(step)
    return None


def _described(value: Any) -> str:
    """A value from a file in a few words on one line (a tensor by its value or its shape)."""
    if isinstance(value, torch.Tensor):
        if value.numel() == 1 and value.layout == torch.strided and value.device.type == "cpu":
            return repr(value.reshape(()).item())
        return f"a tensor of shape {list(value.shape)}"
    return repr(value)[:80]


def optimizer_state_problem(state: Any) -> str | None:
    """What makes ``state`` (an AdamW ``state_dict``, as a carried state file holds it) unusable, or
    None: parameter groups of parameter indices and plain values, and for each parameter a step count
    that is a non-negative whole number and finite floating-point moments of one shape within the
    bounds that clipped gradients allow. The parameters' shapes are checked against the model when it
    is loaded (:func:`train_round`)."""
    if not isinstance(state, dict) or not isinstance(state.get("state"), dict):
        return "is not an optimiser state (no per-parameter state)"
    groups = state.get("param_groups")
    if not isinstance(groups, list) or not all(isinstance(g, dict) for g in groups):
        return "is not an optimiser state (no parameter groups)"
    indices: list[int] = []
    for g in groups:
        params = g.get("params")
        if not isinstance(params, list) or not all(isinstance(i, int) and not isinstance(i, bool) for i in params):
            return "parameter groups must list parameter indices"
        bad = next((k for k, v in g.items() if k != "params" and not (isinstance(k, str) and _plain(v))), None)
        if bad is not None:
            return f"parameter group entry {bad!r} is not a plain value"
        indices += params
    if sorted(indices) != list(range(len(indices))):
        return "parameter groups must number the parameters 0, 1, ..."
    for index, entry in state["state"].items():
        if not isinstance(index, int) or isinstance(index, bool) or not 0 <= index < len(indices):
            return f"holds the state of parameter {index!r}, which its groups do not list"
        if not isinstance(entry, dict):
            return f"parameter {index}: its state is not a table"
        step = _step_value(entry.get("step"))
        if step is None or not math.isfinite(step) or step < 0 or step != math.floor(step):
            return f"parameter {index}: step must be a non-negative whole number, not {_described(entry.get('step'))}"
        tensors = [entry.get(key) for key in MOMENTS]
        for key, t in zip(MOMENTS, tensors, strict=True):
            if not isinstance(t, torch.Tensor) or t.layout != torch.strided or not t.is_floating_point():
                return f"parameter {index}: {key} is not a floating-point tensor"
            if not bool(torch.isfinite(t).all()):
                return f"parameter {index}: {key} holds NaN or infinity"
        m, v = tensors
        assert isinstance(m, torch.Tensor) and isinstance(v, torch.Tensor)
        if m.shape != v.shape:
            return f"parameter {index}: exp_avg is {list(m.shape)}, exp_avg_sq {list(v.shape)}"
        limit = GRAD_CLIP * (1 + 1e-3)  # float rounding of the clip and of the moving averages
        if m.numel() and (float(m.abs().max()) > limit or float(v.min()) < 0 or float(v.max()) > limit**2):
            return (
                f"parameter {index}: moments outside what gradients clipped to norm {GRAD_CLIP:g} give "
                f"(|exp_avg| <= {GRAD_CLIP:g}, 0 <= exp_avg_sq <= {GRAD_CLIP**2:g})"
            )
    return None


def _load_carried(opt: torch.optim.Optimizer, carried: CarriedOptimizer) -> bool:
    """Copy the carried moments and step counts into ``opt`` (copies: training never changes the carried
    state, so a round run again starts from the same one); the hyper-parameters stay the round's, and
    ``carried.note`` lists those the state recorded otherwise. False when there is nothing to carry.

    A state that is malformed or does not fit the model is a :class:`UsageError` naming its file."""
    state = carried.state
    if state is None:
        return False
    where = carried.source or "carried optimiser state"
    problem = optimizer_state_problem(state)
    if problem is not None:
        raise UsageError(f"{where}: optimiser state {problem}")
    sizes = [len(g["params"]) for g in opt.param_groups]
    saved = [len(g["params"]) for g in state["param_groups"]]
    if saved != sizes:
        raise UsageError(
            f"{where}: optimiser state has parameter groups of {saved} parameters, this model {sizes} "
            "(delete the file to start afresh)"
        )
    params = [p for g in opt.param_groups for p in g["params"]]
    for index, entry in state["state"].items():
        if entry["exp_avg"].shape != params[index].shape:
            raise UsageError(
                f"{where}: optimiser state of parameter {index} is {list(entry['exp_avg'].shape)}, the "
                f"parameter {list(params[index].shape)} (delete the file to start afresh)"
            )
    ignored: set[str] = set()
    scalar = torch.float64 if torch.get_default_dtype() == torch.float64 else torch.float32  # as AdamW's own
    for index, entry in state["state"].items():
        p = params[index]
        step = torch.tensor(_step_value(entry["step"]), dtype=scalar)
        opt.state[p] = {"step": step, **{k: entry[k].detach().to(p.dtype).clone() for k in MOMENTS}}
        ignored |= {str(k) for k in entry if k not in (*MOMENTS, "step")}
    carried.note = _hyper_difference(state["param_groups"], opt.param_groups, ignored)
    return True


def _comparable(value: Any) -> Any:
    """A plain value in a form where equal settings compare equal (a tuple and a list of the same
    numbers, 0.9 and 0.9) and different ones do not (True and 1)."""
    if isinstance(value, list | tuple):
        return tuple(_comparable(v) for v in value)
    return (type(value).__name__ if isinstance(value, bool | str) or value is None else "number", value)


def _hyper_difference(saved: list[dict[str, Any]], used: list[dict[str, Any]], ignored: set[str]) -> str:
    """One line naming the hyper-parameters a carried state recorded otherwise than the round uses, and
    the per-parameter entries it held beyond the moments and step counts (neither is used); "" if none."""
    diffs: dict[str, None] = {}
    for old, new in zip(saved, used, strict=True):
        for key, value in old.items():
            if key in _NOT_HYPER:
                continue
            mine = new.get(key, "(none)")
            if _comparable(value) != _comparable(mine):
                diffs[f"{key} {value!r} (used: {mine!r})"] = None
    parts = list(diffs) + [f"per-parameter {k} (not used)" for k in sorted(ignored)]
    if not parts:
        return ""
    return "the state's own settings are not used, this round's options are: " + ", ".join(parts)


def lr_factor(step: int, total: int, warmup: int, schedule: str, span: tuple[float, float] = (0.0, 1.0)) -> float:
    """The learning-rate multiplier at ``step`` (0-based) of ``total``: a linear warmup over ``warmup``
    steps, then 1 (constant) or a cosine from 1 towards 0 at the end of the round (cosine); ``span``
    is the part of the cosine the round runs through (a cooldown spread over several rounds)."""
    warm = min(1.0, (step + 1) / max(1, warmup))
    if schedule == "cosine":
        phase = span[0] + (span[1] - span[0]) * step / total
        return warm * 0.5 * (1 + math.cos(math.pi * phase))
    return warm


def train_round(
    model: VLAPolicy,
    data: PolicyData,
    instructions: list[str],
    bank: torch.Tensor,
    options: RoundOptions,
    progress: Callable[[int, int, float], None] | None = None,
    carried: CarriedOptimizer | None = None,
) -> tuple[dict[str, float], dict[str, float]]:
    """Train ``model`` in place; returns the mean losses and steps, and the timing (kept apart so that
    an update file depends on the data and seed only).

    loss = L1(predicted chunk, demonstrated chunk) over steps inside the episode
           + alpha_CP * InfoNCE(z, bank) + prox_mu / 2 * ||theta - theta_start||^2.
    """
    if options.alpha_cp > 0 and bank.shape[1] != model.latent_dim:
        raise UsageError(f"task bank rows are {bank.shape[1]}-D, the policy's latent is {model.latent_dim}-D")
    gen = torch.Generator().manual_seed(options.seed)
    rng = np.random.default_rng(options.seed)
    torch.manual_seed(options.seed)
    params = [(n, p) for n, p in model.named_parameters() if p.requires_grad]
    enc = [p for n, p in params if not n.startswith(DECODER_PREFIX)]
    dec = [p for n, p in params if n.startswith(DECODER_PREFIX)]
    opt = torch.optim.AdamW(
        [{"params": enc, "lr": options.lr_encoder}, {"params": dec, "lr": options.lr_decoder}], weight_decay=0.0
    )
    base_lrs = [options.lr_encoder, options.lr_decoder]
    if carried is not None:
        carried.start = carried.state  # never changed below: _load_carried copies it into the optimiser
    resumed = carried is not None and _load_carried(opt, carried)
    factors: list[float] = []
    start = [p.detach().clone() for _, p in params] if options.prox_mu > 0 else []
    total = steps_for(len(data), options)
    bank_t = bank.float()
    sums = {"loss": 0.0, "task_loss": 0.0, "cp_loss": 0.0, "prox_loss": 0.0}
    step = 0
    t0 = time.perf_counter()
    model.train()
    while step < total:
        order = rng.permutation(len(data))
        for i in range(0, len(order), options.batch_size):
            if step >= total:
                break
            idx = order[i : i + options.batch_size]
            images, states, text = batch(data, idx, instructions)
            if options.shift:
                images = random_shift(images, options.shift, gen)
            pred, z = model(images, states, text)
            target = torch.from_numpy(data.actions[idx])
            mask = torch.from_numpy(data.mask[idx]).float()[..., None]
            task_loss = ((pred - target).abs() * mask).sum() / (mask.sum() * pred.shape[-1])
            loss = task_loss
            cp = torch.zeros(())
            if options.alpha_cp > 0:
                cp = contrastive_planning_loss(z, bank_t, torch.from_numpy(data.tasks[idx]), options.tau)
                loss = loss + options.alpha_cp * cp
            prox = torch.zeros(())
            if options.prox_mu > 0:
                prox = torch.stack([((p - s) ** 2).sum() for (_, p), s in zip(params, start, strict=True)]).sum() * 0.5
                loss = loss + options.prox_mu * prox
            factor = lr_factor(
                step,
                total,
                options.warmup_steps if not resumed else 0,
                options.schedule,
                (options.cosine_start, options.cosine_end),
            )
            factors.append(factor)
            for group, lr in zip(opt.param_groups, base_lrs, strict=True):
                group["lr"] = lr * factor
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_([p for _, p in params], GRAD_CLIP)
            opt.step()
            step += 1
            sums["loss"] += float(loss.detach())
            sums["task_loss"] += float(task_loss.detach())
            sums["cp_loss"] += float(cp.detach())
            sums["prox_loss"] += float(prox.detach())
            if progress is not None:
                progress(step, total, float(loss.detach()))
    wall = time.perf_counter() - t0
    model.eval()
    if carried is not None:
        carried.state = opt.state_dict()
    out = {k: v / max(1, step) for k, v in sums.items()}
    out["steps"] = float(step)
    if factors:  # the encoder's rate at the first and last step (the warmup and schedule at work)
        out["lr_start"], out["lr_end"] = options.lr_encoder * factors[0], options.lr_encoder * factors[-1]
    timing = {"wall_s": wall, "samples_per_s": step * options.batch_size / wall if wall else 0.0}
    return out, timing


def mean_latents(
    model: VLAPolicy, data: PolicyData, instructions: list[str], batch_size: int = 128
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-task mean of the normalised latents (M x d, zero rows for absent tasks) and counts (M)."""
    m, d = len(instructions), model.latent_dim
    sums = torch.zeros(m, d, dtype=torch.float64)
    counts = torch.zeros(m, dtype=torch.int64)
    model.eval()
    with torch.inference_mode():
        for i in range(0, len(data), batch_size):
            idx = np.arange(i, min(i + batch_size, len(data)))
            images, states, text = batch(data, idx, instructions)
            z = F.normalize(model.latent(images, states, text), dim=-1).double()
            tasks = torch.from_numpy(data.tasks[idx])
            sums.index_add_(0, tasks, z)
            counts += torch.bincount(tasks, minlength=m)
    protos = torch.where(counts[:, None] > 0, sums / counts.clamp(min=1)[:, None], torch.zeros_like(sums))
    return protos.float(), counts


def sample_latents(
    model: VLAPolicy, data: PolicyData, instructions: list[str], batch_size: int = 128
) -> npt.NDArray[np.float32]:
    """Every sample's normalised latent z (N x d), for the collapse diagnostics."""
    out = []
    model.eval()
    with torch.inference_mode():
        for i in range(0, len(data), batch_size):
            idx = np.arange(i, min(i + batch_size, len(data)))
            images, states, text = batch(data, idx, instructions)
            out.append(F.normalize(model.latent(images, states, text), dim=-1).numpy())
    return np.concatenate(out).astype(np.float32)


def action_error(model: VLAPolicy, data: PolicyData, instructions: list[str], batch_size: int = 128) -> float:
    """Mean L1 error of the predicted chunks in normalised units (the offline action error)."""
    total, n = 0.0, 0.0
    model.eval()
    with torch.inference_mode():
        for i in range(0, len(data), batch_size):
            idx = np.arange(i, min(i + batch_size, len(data)))
            images, states, text = batch(data, idx, instructions)
            pred, _ = model(images, states, text)
            mask = torch.from_numpy(data.mask[idx]).float()[..., None]
            total += float(((pred - torch.from_numpy(data.actions[idx])).abs() * mask).sum())
            n += float(mask.sum()) * pred.shape[-1]
    return total / max(n, 1.0)
