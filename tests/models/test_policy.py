"""The VLA policy: shapes, trainable sets on both backbones, checkpoint round trip, and that training
makes it follow the instruction."""

from __future__ import annotations

import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from forgevla_cli.federated.bank import random_bank
from forgevla_cli.federated.checkpoint import fresh_checkpoint
from forgevla_cli.models.backbones import parse_backbone
from forgevla_cli.models.policy import (
    DECODER_PREFIX,
    CheckpointPolicy,
    build_policy,
    load_params,
    policy_cameras,
    policy_config,
    policy_from_checkpoint,
    stored_params,
    trainable_names,
)
from forgevla_cli.training.policy import PolicyData, RoundOptions, action_error, mean_latents, train_round
from tests.models.test_classifier import _tiny_vlm

SMALL = {**parse_backbone("compact"), "dim": 32, "layers": 1, "heads": 2}
NORM = {"state_mean": [0.0] * 4, "state_std": [1.0] * 4, "action_mean": [0.0] * 3, "action_std": [1.0] * 3}


def test_compact_policy_shapes_and_trainable_set() -> None:
    model = build_policy(policy_config(SMALL, 4, 3, "cam", chunk=5))
    actions, z = model(torch.rand(2, 1, 3, 64, 64), torch.randn(2, 4), ["touch the red cube", "go"])
    assert actions.shape == (2, 5, 3) and z.shape == (2, 32)
    names = trainable_names(model)
    assert names == sorted(n for n, _ in model.named_parameters())  # compact: everything trains
    assert any(n.startswith(DECODER_PREFIX) for n in names) and any(n.startswith("backbone.") for n in names)


def test_policy_backbone_defaults_and_overrides(tmp_path: Path) -> None:
    """The policy's compact backbone is the classifier's (16-pixel patches, dropout 0.1) unless init
    overrides ``patch`` or ``dropout``; a bad override is refused before a model is built."""
    import pytest

    from forgevla_cli.errors import UsageError
    from forgevla_cli.models.backbones import COMPACT_DEFAULTS

    default = policy_config(parse_backbone("compact"), 4, 3, "cam")
    assert default["backbone"] == COMPACT_DEFAULTS and default["backbone"]["patch"] == 16
    assert build_policy(default).backbone.patch_pos.shape[1] == 16  # 4 x 4 tokens at 64 x 64
    fine = policy_config(parse_backbone("compact"), 4, 3, "cam", patch=8, dropout=0.0, chunk=3)
    assert fine["backbone"]["patch"] == 8 and fine["backbone"]["dropout"] == 0.0 and fine["chunk"] == 3
    assert "patch" not in fine and "dropout" not in fine  # backbone keys stay in the backbone
    model = build_policy(fine)
    assert model.backbone.patch_pos.shape[1] == 64
    actions, _ = model(torch.rand(2, 1, 3, 64, 64), torch.randn(2, 4), ["a", "b"])
    assert actions.shape == (2, 3, 3)
    hf = parse_backbone(f"hf:{tmp_path}")
    for backbone, overrides, message in (
        (SMALL, {"patch": 4}, "expected 8 or 16"),
        (SMALL, {"patch": 8.0}, "expected 8 or 16"),
        (SMALL, {"dropout": float("inf")}, "expected a number in [0, 1)"),
        (SMALL, {"dropout": True}, "expected a number in [0, 1)"),
        (SMALL, {"execute": 0}, "expected a positive integer"),
        (SMALL, {"chunk": 2.5}, "expected a positive integer"),
        (SMALL, {"heads": 8}, "unknown policy key 'heads'"),
        (hf, {"patch": 8}, "applies to the compact backbone only"),
    ):
        with pytest.raises(UsageError, match=re.escape(message)):
            policy_config(backbone, 4, 3, "cam", **overrides)


def test_hf_policy_trains_lora_and_heads_only(tmp_path: Path) -> None:
    folder = _tiny_vlm(tmp_path / "tiny-llava")
    config = policy_config(parse_backbone(f"hf:{folder}", lora_rank=4), 4, 3, "cam", chunk=2)
    model = build_policy(config)
    names = trainable_names(model)
    assert all("lora_" in n or not n.startswith("backbone.") for n in names)
    assert any(n.startswith("state_proj") for n in names) and any(n.startswith(DECODER_PREFIX) for n in names)
    actions, z = model(torch.rand(2, 1, 3, 64, 64), torch.randn(2, 4), ["a", "b"])
    assert actions.shape == (2, 2, 3) and z.shape == (2, 48)
    actions.sum().backward()
    assert all(p.grad is not None for n, p in model.named_parameters() if n in set(names))
    # the checkpoint holds the trainable weights (and buffers), not the frozen base
    params = stored_params(model)
    assert set(names) <= set(params) and not any(n.startswith("backbone.model.base_model") and "lora_" not in n
                                                  for n in params if n in dict(model.named_parameters()))  # fmt: skip
    again = build_policy(model_config := dict(config, backbone=model.backbone.config))
    load_params(again, params)
    model.eval()
    again.eval()
    frames, state = torch.rand(1, 1, 3, 64, 64), torch.randn(1, 4)
    assert torch.allclose(again(frames, state, ["a"])[0], model(frames, state, ["a"])[0], atol=1e-5)
    assert model_config["backbone"]["fingerprint"]


def test_checkpoint_policy_predicts_denormalised_chunks() -> None:
    norm = dict(NORM, action_mean=[1.0, 2.0, 3.0], action_std=[0.0001] * 3)
    ckpt = fresh_checkpoint(["go left", "go right"], policy_config(SMALL, 4, 3, "cam", chunk=6, execute=2), norm)
    policy = CheckpointPolicy(ckpt)

    class Task:
        instruction = "go left"

    policy.reset(Task(), np.random.default_rng(0))
    chunk = policy.predict(np.zeros((64, 64, 3), np.uint8), np.zeros(4, np.float32))
    assert chunk.shape == (6, 3) and np.allclose(chunk, [1.0, 2.0, 3.0], atol=0.01)


def _two_task_data(n: int = 64) -> PolicyData:
    """The same frames and states for both tasks; only the instruction tells which way to move."""
    rng = np.random.default_rng(0)
    tasks = np.arange(n) % 2
    actions = np.where(tasks[:, None, None] == 0, 1.0, -1.0) * np.ones((n, 4, 3)) + rng.normal(0, 0.05, (n, 4, 3))
    return PolicyData(
        frames=rng.integers(0, 255, (n, 1, 64, 64, 3), dtype=np.uint8),
        states=rng.normal(size=(n, 4)).astype(np.float32),
        actions=actions.astype(np.float32),
        mask=np.ones((n, 4), bool),
        tasks=tasks.astype(np.int64),
        episodes=n,
    )


def test_training_makes_the_policy_follow_the_instruction() -> None:
    torch.manual_seed(0)
    instructions = ["move left", "move right"]
    ckpt = fresh_checkpoint(instructions, policy_config(SMALL, 4, 3, "cam", chunk=4), NORM)
    model = policy_from_checkpoint(ckpt)
    data = _two_task_data()
    before = action_error(model, data, instructions)
    metrics, timing = train_round(model, data, instructions, random_bank(2, 32, 0),
                                  RoundOptions(epochs=30, batch_size=16, lr_encoder=1e-3, lr_decoder=1e-3))  # fmt: skip
    assert metrics["steps"] == 120 and timing["samples_per_s"] > 0
    after = action_error(model, data, instructions)
    assert before > 0.5 and after < 0.2, (before, after)
    protos, counts = mean_latents(model, data, instructions)
    assert counts.tolist() == [32, 32] and protos.shape == (2, 32)
    # the two tasks' latents have moved apart (the CP loss pulls each towards its own bank row)
    assert float(torch.nn.functional.cosine_similarity(protos[0], protos[1], dim=0)) < 0.9


def test_a_second_camera_is_seen() -> None:
    """Two cameras: one window each, in the config's order. The data's first camera is noise and only
    the second tells the way to move, so training brings the error down only if the second is seen;
    rollouts feed each camera's frame by name, and a camera the simulator lacks is one clear error."""
    import pytest

    from forgevla_cli.errors import UsageError
    from forgevla_cli.sim.rollout import Observation

    config = policy_config(SMALL, 4, 3, ["scene", "wrist"], chunk=4)
    assert config["cameras"] == ["scene", "wrist"] and config["camera"] == "scene"
    assert policy_cameras({"camera": "cam"}) == ["cam"]  # a checkpoint from before ``cameras``
    for bad, message in (([], "1 to 4 cameras"), (["a", "a"], "named twice"), (["a", ""], "non-empty")):
        with pytest.raises(UsageError, match=message):
            policy_config(SMALL, 4, 3, bad)
    torch.manual_seed(0)
    rng = np.random.default_rng(1)
    n = 64
    way = np.arange(n) % 2
    frames = rng.integers(0, 255, (n, 2, 64, 64, 3), dtype=np.uint8)
    frames[:, 1] = np.where(way[:, None, None, None] == 0, 20, 235).astype(np.uint8)
    actions = np.where(way[:, None, None] == 0, 1.0, -1.0) * np.ones((n, 4, 3))
    data = PolicyData(frames, rng.normal(size=(n, 4)).astype(np.float32), actions.astype(np.float32),
                      np.ones((n, 4), bool), np.zeros(n, np.int64), n)  # fmt: skip
    instructions = ["move"]
    ckpt = fresh_checkpoint(instructions, config, NORM)
    model = policy_from_checkpoint(ckpt)
    before = action_error(model, data, instructions)
    train_round(model, data, instructions, random_bank(1, 32, 0),
                RoundOptions(epochs=30, batch_size=16, lr_encoder=1e-3, lr_decoder=1e-3))  # fmt: skip
    after = action_error(model, data, instructions)
    assert before > 0.5 and after < 0.2, (before, after)
    policy = CheckpointPolicy(replace(ckpt, params=stored_params(model)))

    class Task:
        instruction = "move"

    policy.reset(Task(), np.random.default_rng(0))
    noise = rng.integers(0, 255, (64, 64, 3), dtype=np.uint8)
    state = np.zeros(4, np.float32)
    dark = policy.act(Observation(0, {"scene": noise, "wrist": np.full((64, 64, 3), 20, np.uint8)}, state))
    bright = policy.act(Observation(0, {"wrist": np.full((64, 64, 3), 235, np.uint8), "scene": noise}, state))
    assert dark.mean() > 0.5 and bright.mean() < -0.5, (dark, bright)
    with pytest.raises(UsageError, match="gave no 'wrist'"):
        policy.act(Observation(0, {"scene": noise}, state))


def test_state_delta_closed_form() -> None:
    """Each row is [s_t, s_t - s_(t-k)], the first k rows against s_0 (a rollout's first look: no change)."""
    from forgevla_cli.models.policy import (
        executed_steps,
        model_state_dim,
        state_history,
        state_input,
        with_state_delta,
    )

    s = np.arange(10, dtype=np.float32).reshape(5, 2) ** 2
    out = with_state_delta(s, 2)
    assert out.shape == (5, 4) and np.array_equal(out[:, :2], s)
    assert np.array_equal(out[:, 2:], s - s[[0, 0, 0, 1, 2]])
    assert np.array_equal(state_input(s[4], s[2]), out[4])  # one rollout look, as a training row
    config = policy_config(SMALL, 4, 3, "cam", execute=3, state_delta=True)
    assert model_state_dim(config) == 8 and state_history(config) == 3
    assert executed_steps({"execute": 9, "chunk": 4}) == 4 and executed_steps({"execute": 0, "chunk": 4}) == 1
    plain = policy_config(SMALL, 4, 3, "cam")
    assert model_state_dim(plain) == 4 and state_history(plain) == 0
    import pytest

    from forgevla_cli.errors import UsageError

    with pytest.raises(UsageError, match="expected true or false"):
        policy_config(SMALL, 4, 3, "cam", state_delta=1)


def test_the_state_delta_shows_motion() -> None:
    """Pairs of episodes over the same states, one going up and one coming back down, where the action
    is "keep going the way you were": the state alone cannot tell the way (every state comes with both
    actions), its change since the last look can. Only the state-delta policy learns it, and in rollouts
    it remembers its previous look (reset forgets it)."""
    from forgevla_cli.models.policy import state_history, with_state_delta
    from forgevla_cli.sim.rollout import Observation

    rng = np.random.default_rng(3)
    length, pairs = 16, 6
    path = np.arange(length)[:, None] * 0.3 * np.array([1.0, 0.5, 0.0, 0.0])
    runs, ways = [], []
    for start in rng.uniform(-2, 2, (pairs, 4)):
        runs += [start + path, start + path[::-1]]
        ways += [np.ones(length), -np.ones(length)]
    n, episodes = 2 * pairs * length, 2 * pairs
    actions = (np.concatenate(ways)[:, None, None] * np.ones((n, 4, 3))).astype(np.float32)
    frames = np.full((n, 1, 64, 64, 3), 128, np.uint8)
    errors = {}
    for delta in (False, True):
        config = policy_config(SMALL, 4, 3, "cam", chunk=4, execute=2, state_delta=delta)
        k = state_history(config)
        states = np.concatenate([with_state_delta(r.astype(np.float32), k) if k else r for r in runs])
        data = PolicyData(frames, states.astype(np.float32), actions, np.ones((n, 4), bool), np.zeros(n, np.int64),
                          episodes)  # fmt: skip
        torch.manual_seed(0)
        ckpt = fresh_checkpoint(["go on"], config, NORM)
        model = policy_from_checkpoint(ckpt)
        train_round(model, data, ["go on"], random_bank(1, 32, 0),
                    RoundOptions(epochs=15, batch_size=16, lr_encoder=2e-3, lr_decoder=2e-3))  # fmt: skip
        errors[delta] = action_error(model, data, ["go on"])
    # each episode's first look (1 row in 16) has no motion yet: an error of ~1 there at best
    assert errors[True] < 0.3 and errors[False] > 0.7, errors
    policy = CheckpointPolicy(replace(ckpt, params=stored_params(model)))

    class Task:
        instruction = "go on"

    frame = {"cam": np.full((64, 64, 3), 128, np.uint8)}
    start = np.array([0.5, -1.0, 0.2, 0.0], np.float32)
    for sign in (1.0, -1.0):
        policy.reset(Task(), np.random.default_rng(0))
        policy.act(Observation(0, frame, start))
        moved = start + sign * 0.6 * np.array([1.0, 0.5, 0.0, 0.0], np.float32)
        chunk = policy.act(Observation(2, frame, moved))
        assert np.sign(chunk.mean()) == sign, (sign, chunk)
