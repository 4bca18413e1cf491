"""Backbones: (frames, extra tokens, instruction text) -> final-layer hidden states.

One interface for both kinds, so that the classifier and the policy do not care which one runs:

- ``compact`` (the default): a small convolutional image encoder giving patch tokens, learned byte-level
  text embeddings and a few transformer layers. Trains on a CPU in minutes; nothing is downloaded.
- ``hf:PATH``: a Hugging Face vision-language model saved with ``save_pretrained`` in a local folder
  (loaded with ``local_files_only=True``), its vision tower and projector giving image tokens and its
  language model the hidden states, wrapped with LoRA through peft. Only the LoRA weights train.

Modalities a VLM has no embedding for (actions, robot state) are projected by the caller into the
backbone's hidden size and passed as ``extra`` tokens: that projection belongs to the head, so the
backbone's trainable parameters are exactly its own (all of them for ``compact``, LoRA for ``hf``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from torch import nn

from forgevla_cli.errors import UsageError
from forgevla_cli.fsutil import hash_files

TEXT_VOCAB = 259  # 256 byte values + pad + begin + end
TEXT_PAD, TEXT_BOS, TEXT_EOS = 256, 257, 258


def byte_tokens(texts: list[str], max_len: int) -> tuple[torch.Tensor, torch.Tensor]:
    """UTF-8 bytes as token ids (``B x max_len``, padded) and the mask of real tokens.

    A tokenizer that needs no vocabulary file: instructions are short and the embeddings are learned.
    """
    ids = torch.full((len(texts), max_len), TEXT_PAD, dtype=torch.long)
    for i, text in enumerate(texts):
        raw = [TEXT_BOS, *text.strip().lower().encode("utf-8")[: max_len - 2], TEXT_EOS]
        ids[i, : len(raw)] = torch.tensor(raw, dtype=torch.long)
    return ids, ids != TEXT_PAD


TOKENIZER_FILES = ("tokenizer.json", "tokenizer_config.json")
HF_BYTE_TEXT = 64
"""Tokens of an instruction an ``hf`` backbone without a saved tokenizer reads as bytes."""


def text_byte_limit(config: dict[str, Any]) -> int | None:
    """How many UTF-8 bytes of an instruction (after ``strip().lower()``) a backbone reads: the compact
    one ``max_text`` tokens less begin and end (62), an ``hf`` one without a tokenizer 62 too; None where a
    tokenizer reads the whole text as it is."""
    if config.get("kind") == "compact":
        return int(config.get("max_text", COMPACT_DEFAULTS["max_text"])) - 2
    if config.get("kind") == "hf" and not any((Path(str(config.get("path"))) / n).is_file() for n in TOKENIZER_FILES):
        return HF_BYTE_TEXT - 2
    return None


def check_instructions(instructions: list[str], config: dict[str, Any], source: str) -> None:
    """Refuse an instruction set the backbone cannot tell apart: one longer than it reads (it would be cut
    without a word) or two that read the same after its normalisation (case, surrounding spaces), each
    one line naming ``source`` (the file or dataset they came from) and giving the length."""
    limit = text_byte_limit(config)
    seen: dict[Any, int] = {}
    for i, text in enumerate(instructions):
        key: Any = text
        if limit is not None:
            key = text.strip().lower().encode("utf-8")
            if len(key) > limit:
                raise UsageError(
                    f"{source}: instruction {i + 1} is {len(key)} bytes ({text[:40]!r}...); the {config.get('kind')} "
                    f"backbone reads {limit} (after strip() and lower()) and would cut it: shorten it"
                )
        if key in seen:
            j = seen[key]
            raise UsageError(
                f"{source}: instructions {j + 1} and {i + 1} ({instructions[j]!r}, {text!r}) read the same to the "
                f"{config.get('kind')} backbone (it lower-cases and strips them): make them differ"
            )
        seen[key] = i


class Backbone(nn.Module):
    """What every backbone provides (see the module docstring)."""

    hidden_size: int
    image_size: tuple[int, int]  # (height, width) the frames must have
    config: dict[str, Any]

    def encode(
        self, images: torch.Tensor | None, extra: torch.Tensor | None = None, text: list[str] | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``images``: B x F x 3 x H x W floats in [0, 1]; ``extra``: B x T x hidden_size.

        Returns the hidden states B x L x hidden_size and the mask of valid positions B x L (bool).
        """
        raise NotImplementedError

    def saved_state(self) -> dict[str, torch.Tensor]:
        """The tensors a classifier/policy file must hold to rebuild this backbone."""
        raise NotImplementedError


class ConvPatches(nn.Module):
    """RGB (side a multiple of ``patch``) -> a grid of patch tokens, one per ``patch`` x ``patch`` pixels.

    A 4x4 patchify convolution, a strided 3x3 convolution and (for 16-pixel patches) a 2x2 average:
    cheap enough to train on two CPU cores, with a receptive field that sees an object and its
    surroundings. Both models default to 16-pixel patches; ``forgevla init --patch 8`` gives the policy 8.
    """

    def __init__(self, dim: int, patch: int = 16) -> None:
        super().__init__()
        if patch not in (8, 16):
            raise UsageError(f"compact backbone patch must be 8 or 16 pixels, not {patch}")
        layers: list[nn.Module] = [
            nn.Conv2d(3, 64, 4, stride=4),
            nn.GELU(),
            nn.Conv2d(64, dim, 3, stride=2, padding=1),
            nn.GELU(),
        ]
        if patch == 16:
            layers.append(nn.AvgPool2d(2))
        self.net = nn.Sequential(*layers)
        self.norm = nn.LayerNorm(dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.norm(self.net(x).flatten(2).transpose(1, 2))  # N x patches x dim


COMPACT_DEFAULTS: dict[str, Any] = {
    "kind": "compact",
    "dim": 128,
    "layers": 2,
    "heads": 4,
    "image_size": 64,
    "patch": 16,
    "max_frames": 8,
    "max_extra": 64,
    "max_text": 64,
    "dropout": 0.1,
}


class CompactBackbone(Backbone):
    """Conv patch encoder + byte-level text embeddings + a small pre-norm transformer encoder."""

    def __init__(self, config: dict[str, Any]) -> None:
        super().__init__()
        cfg = {**COMPACT_DEFAULTS, **config}
        self.config = cfg
        dim, size, patch = int(cfg["dim"]), int(cfg["image_size"]), int(cfg["patch"])
        if size % 16:
            raise UsageError(f"compact backbone image_size must be a multiple of 16, not {size}")
        self.hidden_size = dim
        self.image_size = (size, size)
        patches = (size // patch) ** 2
        self.patches = ConvPatches(dim, patch)
        self.patch_pos = nn.Parameter(torch.randn(1, patches, dim) * 0.02)
        self.frame_pos = nn.Parameter(torch.randn(int(cfg["max_frames"]), 1, dim) * 0.02)
        self.extra_pos = nn.Parameter(torch.randn(1, int(cfg["max_extra"]), dim) * 0.02)
        self.text_embed = nn.Embedding(TEXT_VOCAB, dim)
        self.text_pos = nn.Parameter(torch.randn(1, int(cfg["max_text"]), dim) * 0.02)
        self.type_embed = nn.Parameter(torch.randn(3, dim) * 0.02)  # image, extra, text
        layer = nn.TransformerEncoderLayer(
            dim, int(cfg["heads"]), 2 * dim, float(cfg["dropout"]), activation="gelu", batch_first=True, norm_first=True
        )
        self.encoder = nn.TransformerEncoder(layer, int(cfg["layers"]), enable_nested_tensor=False)
        self.norm = nn.LayerNorm(dim)

    def encode(
        self, images: torch.Tensor | None, extra: torch.Tensor | None = None, text: list[str] | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        parts: list[torch.Tensor] = []
        masks: list[torch.Tensor] = []
        if images is not None:
            b, f = images.shape[:2]
            if f > self.frame_pos.shape[0]:
                raise UsageError(f"compact backbone takes at most {self.frame_pos.shape[0]} frames, not {f}")
            x = ((images - 0.5) / 0.25).flatten(0, 1)
            tok = self.patches(x) + self.patch_pos  # (B F) x P x D
            tok = tok.view(b, f, -1, self.hidden_size) + self.frame_pos[:f].unsqueeze(0)
            parts.append(tok.flatten(1, 2) + self.type_embed[0])
            masks.append(torch.ones(b, parts[-1].shape[1], dtype=torch.bool, device=x.device))
        if extra is not None:
            t = extra.shape[1]
            if t > self.extra_pos.shape[1]:
                raise UsageError(f"compact backbone takes at most {self.extra_pos.shape[1]} extra tokens, not {t}")
            parts.append(extra + self.extra_pos[:, :t] + self.type_embed[1])
            masks.append(torch.ones(extra.shape[:2], dtype=torch.bool, device=extra.device))
        if text is not None:
            ids, mask = byte_tokens(text, self.text_pos.shape[1])
            length = int(mask.sum(1).max())  # pad to the batch's longest instruction, not to max_text
            ids, mask = ids[:, :length].to(self.text_pos.device), mask[:, :length].to(self.text_pos.device)
            parts.append(self.text_embed(ids) + self.text_pos[:, :length] + self.type_embed[2])
            masks.append(mask)
        if not parts:
            raise UsageError("a backbone needs at least one input")
        hidden = torch.cat(parts, 1)
        valid = torch.cat(masks, 1)
        hidden = self.encoder(hidden, src_key_padding_mask=~valid)
        return self.norm(hidden), valid

    def saved_state(self) -> dict[str, torch.Tensor]:
        return {k: v.detach().clone() for k, v in self.state_dict().items()}


def _weights_fingerprint(folder: Path) -> str:
    """sha256 over the folder's config and weight files, so a file trained on one model refuses another."""
    kinds = (".json", ".safetensors", ".bin")
    return hash_files(sorted(p for p in folder.iterdir() if p.suffix in kinds and p.name != "adapter_config.json"))


class HFBackbone(Backbone):
    """A local Hugging Face VLM with LoRA on its linear layers (peft); the base weights stay frozen."""

    def __init__(self, config: dict[str, Any]) -> None:
        super().__init__()
        try:
            import peft
            from transformers import AutoConfig, AutoModelForImageTextToText
        except ImportError as err:
            raise UsageError("the hf backbone needs transformers and peft: pip install 'forgevla[hf]'") from err
        folder = Path(config["path"])
        if not (folder / "config.json").is_file():
            raise UsageError(
                f"{folder}: not a Hugging Face model folder (no config.json; save it with save_pretrained)"
            )
        fingerprint = _weights_fingerprint(folder)
        if config.get("fingerprint") and config["fingerprint"] != fingerprint:
            raise UsageError(f"{folder}: is not the model this file was trained on (weights differ)")
        try:
            hf_config = AutoConfig.from_pretrained(folder, local_files_only=True)
            model = AutoModelForImageTextToText.from_pretrained(folder, local_files_only=True, dtype=torch.float32)
        except (OSError, ValueError, KeyError) as err:
            raise UsageError(f"{folder}: cannot load the model: {' '.join(str(err).split())[:200]}") from err
        text_cfg = getattr(hf_config, "text_config", hf_config)
        vision_cfg = getattr(hf_config, "vision_config", None)
        if vision_cfg is None or not hasattr(model, "get_image_features"):
            raise UsageError(f"{folder}: not a vision-language model (no vision tower)")
        rank = int(config.get("lora_rank", 8))
        targets = config.get("lora_targets") or "all-linear"
        for p in model.parameters():
            p.requires_grad_(False)
        lora = peft.LoraConfig(r=rank, lora_alpha=2 * rank, target_modules=targets, lora_dropout=0.0, bias="none")
        try:
            self.model = peft.get_peft_model(model, lora)
        except ValueError as err:
            raise UsageError(f"--lora-targets {targets!r}: {err}") from err
        self.config = {
            "kind": "hf",
            "path": str(folder.resolve()),
            "fingerprint": fingerprint,
            "lora_rank": rank,
            "lora_targets": targets,
            "model_type": str(getattr(hf_config, "model_type", "")),
        }
        self.hidden_size = int(text_cfg.hidden_size)
        size = int(vision_cfg.image_size)
        self.image_size = (size, size)
        mean, std = [0.5, 0.5, 0.5], [0.5, 0.5, 0.5]
        pre = folder / "preprocessor_config.json"
        if pre.is_file():
            data = json.loads(pre.read_text(encoding="utf-8"))
            mean, std = data.get("image_mean", mean), data.get("image_std", std)
        self.register_buffer("pixel_mean", torch.tensor(mean, dtype=torch.float32).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("pixel_std", torch.tensor(std, dtype=torch.float32).view(1, 3, 1, 1), persistent=False)
        self.vocab_size = int(text_cfg.vocab_size)
        self.tokenizer: Any = None
        if any((folder / n).is_file() for n in TOKENIZER_FILES):
            from transformers import AutoTokenizer

            self.tokenizer = AutoTokenizer.from_pretrained(folder, local_files_only=True)
        self._freeze_unreached()

    def _freeze_unreached(self) -> None:
        """LoRA on modules the forward never reaches (e.g. SigLIP's pooling head) would count as trainable
        and travel in every update; one dummy pass finds them and freezes them."""
        images = torch.zeros(1, 1, 3, *self.image_size)
        extra = torch.zeros(1, 1, self.hidden_size)
        hidden, _ = self.encode(images, extra=extra, text=["a"])
        hidden.sum().backward()
        for p in self.parameters():
            if p.requires_grad and p.grad is None:
                p.requires_grad_(False)
            p.grad = None

    def _image_tokens(self, pixels: torch.Tensor) -> torch.Tensor:
        base: Any = self.model.get_base_model()
        out: Any = base.get_image_features(pixel_values=pixels)
        if not isinstance(out, torch.Tensor | list | tuple):  # a ModelOutput: the projected features
            out = out.pooler_output if getattr(out, "pooler_output", None) is not None else out.last_hidden_state
        if isinstance(out, list | tuple):
            out = torch.stack(list(out))
        if out.shape[-1] != self.hidden_size:
            raise UsageError(
                f"image features of size {out.shape[-1]} do not match the text hidden size {self.hidden_size}"
            )
        return out.reshape(pixels.shape[0], -1, self.hidden_size)

    def _text_ids(self, text: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
        if self.tokenizer is not None:
            enc = self.tokenizer(text, padding=True, return_tensors="pt")
            return enc["input_ids"], enc["attention_mask"].bool()
        ids, mask = byte_tokens(text, HF_BYTE_TEXT)
        return ids % self.vocab_size, mask  # no tokenizer saved: bytes mapped into the vocabulary

    def encode(
        self, images: torch.Tensor | None, extra: torch.Tensor | None = None, text: list[str] | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        parts: list[torch.Tensor] = []
        masks: list[torch.Tensor] = []
        if images is not None:
            b = images.shape[0]
            pixels = images.flatten(0, 1)
            if tuple(pixels.shape[-2:]) != self.image_size:
                pixels = nn.functional.interpolate(pixels, size=self.image_size, mode="bilinear", align_corners=False)
            mean, std = self.pixel_mean, self.pixel_std
            assert isinstance(mean, torch.Tensor) and isinstance(std, torch.Tensor)
            tok = self._image_tokens((pixels - mean) / std)
            parts.append(tok.reshape(b, -1, self.hidden_size))
            masks.append(torch.ones(parts[-1].shape[:2], dtype=torch.bool, device=pixels.device))
        if extra is not None:
            parts.append(extra)
            masks.append(torch.ones(extra.shape[:2], dtype=torch.bool, device=extra.device))
        if text is not None:
            ids, mask = self._text_ids(text)
            parts.append(self.model.get_input_embeddings()(ids))
            masks.append(mask)
        if not parts:
            raise UsageError("a backbone needs at least one input")
        embeds = torch.cat(parts, 1)
        valid = torch.cat(masks, 1)
        base: Any = self.model.get_base_model()
        decoder: Any = base.get_decoder()
        out = decoder(inputs_embeds=embeds, attention_mask=valid.long())
        return out.last_hidden_state, valid

    def saved_state(self) -> dict[str, torch.Tensor]:
        """Only the LoRA weights: the base model is read from its folder (checked by fingerprint)."""
        return {n: p.detach().clone() for n, p in self.named_parameters() if p.requires_grad}

    def load_state_dict(self, state: Any, strict: bool = True, assign: bool = False) -> Any:
        own = dict(self.named_parameters())
        missing = [n for n, p in own.items() if p.requires_grad and n not in state]
        unexpected = [n for n in state if n not in own]
        if strict and (missing or unexpected):
            raise UsageError(f"hf backbone weights do not match: missing {missing[:3]}, unexpected {unexpected[:3]}")
        with torch.no_grad():
            for name, value in state.items():
                own[name].copy_(value)
        return None


def parse_backbone(spec: str, lora_rank: int | None = None, lora_targets: str | None = None) -> dict[str, Any]:
    """``compact`` or ``hf:PATH`` (+ LoRA options) -> a backbone config."""
    if spec == "compact":
        if lora_rank is not None or lora_targets is not None:
            raise UsageError("--lora-rank/--lora-targets apply to --backbone hf:PATH only")
        return dict(COMPACT_DEFAULTS)
    if spec.startswith("hf:") and len(spec) > 3:
        targets: Any = None
        if lora_targets:
            targets = "all-linear" if lora_targets == "all-linear" else [t.strip() for t in lora_targets.split(",")]
        return {"kind": "hf", "path": spec[3:], "lora_rank": lora_rank or 8, "lora_targets": targets}
    raise UsageError(f"--backbone {spec!r}: expected 'compact' or 'hf:PATH' (a folder saved with save_pretrained)")


def build_backbone(config: dict[str, Any]) -> Backbone:
    kind = config.get("kind")
    if kind == "compact":
        return CompactBackbone(config)
    if kind == "hf":
        return HFBackbone(config)
    raise UsageError(f"unknown backbone kind {kind!r}")
