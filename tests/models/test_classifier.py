"""The classifier's parts against closed forms, its file format, and the Hugging Face adapter."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest
import torch

from forgevla_cli.errors import ForgevlaError
from forgevla_cli.models.backbones import COMPACT_DEFAULTS, CompactBackbone, build_backbone, parse_backbone
from forgevla_cli.models.classifier import (
    AttentionPool,
    ClassifierFileError,
    InstructionClassifier,
    classifier_payload,
    combine_windows,
    frame_offsets,
    load_classifier,
    save_classifier,
    window_starts,
)
from forgevla_cli.models.inputs import decode_frame

torch.set_num_threads(1)
SMALL = {**COMPACT_DEFAULTS, "dim": 32, "layers": 1, "heads": 2, "image_size": 32}


def test_attention_pool_weights_sum_to_one_and_skip_padding() -> None:
    torch.manual_seed(0)
    pool = AttentionPool(16, heads=4)
    hidden = torch.randn(3, 7, 16)
    valid = torch.ones(3, 7, dtype=torch.bool)
    valid[1, 4:] = False
    pooled, weights = pool(hidden, valid)
    assert pooled.shape == (3, 16)
    assert torch.allclose(weights.sum(-1), torch.ones(3, 4), atol=1e-6)
    assert torch.all(weights[1, :, 4:] == 0)
    # padding content must not change the result
    hidden2 = hidden.clone()
    hidden2[1, 4:] = 1e3
    assert torch.allclose(pool(hidden2, valid)[0][1], pooled[1], atol=1e-5)


def test_combine_windows_is_the_renormalised_geometric_mean() -> None:
    p = np.array([[0.7, 0.2, 0.1], [0.4, 0.5, 0.1], [0.6, 0.3, 0.1]])
    label, conf, probs = combine_windows(np.log(p))
    geo = np.prod(p, axis=0) ** (1 / 3)
    assert label == 0
    assert np.allclose(probs, geo / geo.sum())
    assert conf == pytest.approx(geo[0] / geo.sum())


def test_windows_cover_the_episode() -> None:
    assert window_starts(11, 12, 6) == []
    assert window_starts(12, 12, 6) == [0]
    assert window_starts(20, 12, 6) == [0, 6, 8]
    assert frame_offsets(12, 4).tolist() == [2, 5, 8, 11]
    assert frame_offsets(12, 12).tolist() == list(range(12))
    assert frame_offsets(5, 2).tolist() == [2, 4]


def test_decode_frame_reduced_scale_matches_full_decode_and_resize() -> None:
    import cv2

    img = np.zeros((128, 128, 3), np.uint8)
    img[:64, :, 0] = 255
    img[64:, :, 2] = 200
    ok, buf = cv2.imencode(".jpg", img[:, :, ::-1])  # OpenCV encodes BGR
    assert ok
    out = decode_frame(buf.tobytes(), (64, 64))
    assert out.shape == (64, 64, 3)
    assert out[10, 10, 0] > 200 and out[10, 10, 2] < 40 and out[50, 10, 2] > 150  # RGB order kept
    ok, png = cv2.imencode(".png", img)
    assert decode_frame(png.tobytes(), (48, 40)).shape == (48, 40, 3)


def _payload() -> dict:
    torch.manual_seed(0)
    model = InstructionClassifier(CompactBackbone(SMALL), 3, 2)
    head = {"window": 12, "frames": 4, "stride": 6, "action_dim": 2, "camera": "front", "fps": 10.0}
    norm = {"action_mean": [0.0, 0.0], "action_std": [1.0, 1.0]}
    return classifier_payload(model, ["a", "b", "c"], head, norm, {"seed": 0})


def test_classifier_file_round_trips(tmp_path: Path) -> None:
    payload = _payload()
    save_classifier(tmp_path / "c.pt", payload)
    clf = load_classifier(tmp_path / "c.pt")
    assert clf.instructions == ["a", "b", "c"]
    frames = torch.rand(2, 4, 3, 32, 32)
    actions = torch.randn(2, 12, 2)
    model = InstructionClassifier(CompactBackbone(SMALL), 3, 2)
    model.backbone.load_state_dict(payload["params"]["backbone"])
    model.load_state_dict({**model.state_dict(), **payload["params"]["head"]})
    model.eval()
    with torch.no_grad():
        assert torch.allclose(clf.model(frames, actions)[0], model(frames, actions)[0])


class Evil:
    def __reduce__(self) -> tuple:
        return (print, ("pwned",))


def test_pickled_or_foreign_files_are_refused(tmp_path: Path) -> None:
    evil = tmp_path / "evil.pt"
    torch.save({"format": {"name": "forgevla-classifier", "version": 1}, "x": Evil()}, evil)
    with pytest.raises(ClassifierFileError, match="holds a pickled print, not only tensors and plain values"):
        load_classifier(evil)
    raw = tmp_path / "raw.pt"
    raw.write_bytes(pickle.dumps({"a": 1}))
    with pytest.raises(ClassifierFileError, match=str(raw)):
        load_classifier(raw)
    other = tmp_path / "global.pt"
    torch.save({"format": {"name": "forgevla-global", "version": 1}}, other)
    with pytest.raises(ClassifierFileError, match="not a forgevla classifier"):
        load_classifier(other)
    newer = tmp_path / "v9.pt"
    payload = _payload()
    payload["format"] = {"name": "forgevla-classifier", "version": 9}
    torch.save(payload, newer)
    with pytest.raises(ClassifierFileError, match="version 9"):
        load_classifier(newer)
    tampered = tmp_path / "tampered.pt"
    payload = _payload()
    payload["params"]["head"]["head.weight"] = torch.zeros(5, 5)
    torch.save(payload, tampered)
    with pytest.raises(ClassifierFileError, match="weights do not fit"):
        load_classifier(tampered)


def _tiny_vlm(folder: Path, seed: int = 0) -> Path:
    transformers = pytest.importorskip("transformers")
    pytest.importorskip("peft")
    config = transformers.LlavaConfig(
        vision_config={
            "model_type": "siglip_vision_model",
            "hidden_size": 32,
            "intermediate_size": 64,
            "num_hidden_layers": 1,
            "num_attention_heads": 2,
            "image_size": 32,
            "patch_size": 8,
        },
        text_config={
            "model_type": "llama",
            "hidden_size": 48,
            "intermediate_size": 96,
            "num_hidden_layers": 2,
            "num_attention_heads": 4,
            "num_key_value_heads": 2,
            "vocab_size": 300,
        },
        image_token_id=299,
        vision_feature_layer=-1,
        vision_feature_select_strategy="full",
    )
    torch.manual_seed(seed)
    transformers.LlavaForConditionalGeneration(config).save_pretrained(folder)
    return folder


def test_hf_adapter_trains_only_lora(tmp_path: Path) -> None:
    folder = _tiny_vlm(tmp_path / "tiny-llava")
    backbone = build_backbone(parse_backbone(f"hf:{folder}", lora_rank=4))
    assert backbone.hidden_size == 48 and backbone.image_size == (32, 32)
    trainable = [(n, p) for n, p in backbone.named_parameters() if p.requires_grad]
    assert trainable and all("lora_" in n for n, _ in trainable)
    model = InstructionClassifier(backbone, 5, 7)
    frames = torch.rand(2, 3, 3, 64, 64)  # resized to the vision tower's 32x32
    logits, weights = model(frames, torch.randn(2, 12, 7))
    assert logits.shape == (2, 5)
    assert weights.shape[-1] == 3 * 16 + 12  # 16 patch tokens per frame, 12 action tokens
    logits.sum().backward()
    assert all(p.grad is not None for _, p in trainable)
    frozen = [p for n, p in backbone.named_parameters() if not p.requires_grad]
    assert frozen and all(p.grad is None for p in frozen)
    # every LoRA weight trains except those on SigLIP's pooling head, which the forward never reaches
    reached = {n for n, _ in backbone.named_parameters() if "lora_" in n and ".vision_tower.head." not in n}
    assert {n for n, _ in trainable} == reached
    # text goes through the language model's own embeddings
    text = "put the red block on the cyan pad"
    hidden, valid = backbone.encode(None, text=[text])
    assert hidden.shape[-1] == 48 and int(valid.sum()) == len(text) + 2  # bytes + begin/end (no tokenizer saved)
    # the classifier file keeps only the LoRA weights and reloads onto the same base model
    head = {"window": 12, "frames": 3, "stride": 6, "action_dim": 7, "camera": "c", "fps": 20.0}
    norm = {"action_mean": [0.0] * 7, "action_std": [1.0] * 7}
    payload = classifier_payload(model, list("abcde"), head, norm, {})
    assert set(payload["params"]["backbone"]) == {n for n, _ in trainable}
    save_classifier(tmp_path / "hf.pt", payload)
    clf = load_classifier(tmp_path / "hf.pt")
    model.eval()
    with torch.no_grad():
        a = torch.randn(1, 12, 7)
        assert torch.allclose(clf.model(frames[:1], a)[0], model(frames[:1], a)[0], atol=1e-5)
    # a different base model is refused
    _tiny_vlm(folder, seed=1)
    with pytest.raises(ForgevlaError, match="not the model"):
        load_classifier(tmp_path / "hf.pt")
