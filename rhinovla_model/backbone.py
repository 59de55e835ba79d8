"""The frozen Qwen3-VL backbone with its VLM LoRA, and the prefix it hands to the Action Expert.

    bb = Backbone(cfg)                         # tiny: random init from the config, ByteTokenizer
    bb = Backbone(cfg, vlm_path="/models/Qwen3-VL-2B-Instruct")   # full: local weights + tokenizer only
    prefix = bb.encode(prompts, view_images)   # once per observation, reused by every denoising step

The prompt is the View Registry prompt of the sample (`Task: ...\\nViews:\\n[head | rgb] <image>...`);
each `<image>` becomes `<|vision_start|> <|image_pad|> x 64 <|vision_end|>` (64 = merged tokens of a
256x256 view) and the view's pixels are scattered into the pad tokens by Qwen3VLModel itself, so
the tag precedes the pixels. Nothing is downloaded: weights and tokenizer load from a local dir
(`local_files_only=True`); the tiny preset has no tokenizer and uses ByteTokenizer (UTF-8 bytes
0-255 + 5 special ids), which is enough for a randomly initialised backbone.

Prefix (what the expert reads): the K/V of the last `n_expert` text layers, post k_norm and
post M-RoPE, exactly as stored in the backbone's KV cache, (B, kv_heads, L, head_dim) each; the
prefix padding mask (B, L); and the next text position per sample (max prefix position + 1), so
the expert's tokens continue the backbone's positions.

VLM LoRA: only on projections whose output reaches those K/V (`lora_pattern`): every target of the
layers before the last read layer (they feed its input), and only k_proj / v_proj of the last read
layer (its q/o/MLP outputs reach nothing the expert reads, so a LoRA there would never get a
gradient and DDP would refuse the step).
Gradient checkpointing (`set_grad_checkpointing`): transformers' own per-layer checkpointing, with
the prefix K/V written to a `PrefixCache`, which keeps the first write of each layer and hands a
replayed (recomputed) layer its fresh K/V without storing them again.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn as nn

from rhinovla_data.contract.schema import view_registry
from rhinovla_model.config import ModelConfig
from rhinovla_model.errors import ModelError

IMAGE_MEAN, IMAGE_STD = 0.5, 0.5  # Qwen3-VL image processor normalisation
KV_PROJ = ("k_proj", "v_proj")  # the projections whose outputs are the cached K/V


def lora_pattern(cfg: ModelConfig) -> str:
    """peft target regex: the text projections whose outputs reach the K/V the expert reads.

    Layers 0 .. last - 1 feed the input of the last read layer (all `target_modules`); in the last
    read layer only k_proj / v_proj do; layers after it (none with first_kv_layer = L - n_expert) none.
    """
    lc = cfg.vlm_lora
    last = cfg.first_kv_layer + cfg.expert.num_layers - 1
    parts = []
    if last > 0:
        layers = "|".join(str(i) for i in range(last))
        parts.append(rf".*language_model\.layers\.({layers})\.(self_attn|mlp)\.({'|'.join(lc.target_modules)})")
    kv = [m for m in lc.target_modules if m in KV_PROJ]
    if kv:
        parts.append(rf".*language_model\.layers\.{last}\.self_attn\.({'|'.join(kv)})")
    if not parts:
        raise ModelError(f"vlm_lora.target_modules {list(lc.target_modules)}: none reaches the K/V the expert reads "
                         "(rule: the expert reads only layer 0, so the LoRA must include k_proj or v_proj)")
    return "|".join(parts)


@functools.cache
def _prefix_cache_class():
    from transformers import DynamicCache

    class PrefixCache(DynamicCache):
        """One forward over the prefix: the first write of a layer is kept; a checkpointed layer's
        backward replay writes the same K/V again, which is returned as is and not stored twice."""

        def update(self, key_states, value_states, layer_idx, *args, **kwargs):
            if layer_idx < len(self.layers) and self.layers[layer_idx].get_seq_length() > 0:
                return key_states, value_states  # replay: (B, kv, L, hd) each, cache unchanged
            return super().update(key_states, value_states, layer_idx, *args, **kwargs)

    return PrefixCache


class ByteTokenizer:
    """UTF-8 bytes as ids 0-255, then pad, image pad, vision start/end, video pad (tiny preset only)."""

    pad_id, image_id, vision_start_id, vision_end_id, video_id = 256, 257, 258, 259, 260
    vocab_size = 261

    def encode(self, text: str) -> list[int]:
        return list(text.encode("utf-8"))


class HFTokenizer:
    """The tokenizer shipped with the local VLM weights (never fetched)."""

    def __init__(self, path: str | Path, config):
        from transformers import AutoTokenizer

        self.tok = AutoTokenizer.from_pretrained(str(path), local_files_only=True)
        self.image_id, self.video_id = config.image_token_id, config.video_token_id
        self.vision_start_id, self.vision_end_id = config.vision_start_token_id, config.vision_end_token_id
        self.pad_id = self.tok.pad_token_id if self.tok.pad_token_id is not None else 0

    def encode(self, text: str) -> list[int]:
        return self.tok(text, add_special_tokens=False)["input_ids"]


def hf_config(cfg: ModelConfig, tokenizer: ByteTokenizer | None = None):
    """A transformers Qwen3VLConfig with the preset's sizes (out_hidden_size = text hidden)."""
    from transformers import Qwen3VLConfig

    v, t = cfg.vision, cfg.text
    special = {}
    if tokenizer is not None:
        special = dict(image_token_id=tokenizer.image_id, video_token_id=tokenizer.video_id,
                       vision_start_token_id=tokenizer.vision_start_id, vision_end_token_id=tokenizer.vision_end_id)
    return Qwen3VLConfig(
        vision_config=dict(
            depth=v.depth, hidden_size=v.hidden_size, intermediate_size=v.intermediate_size, num_heads=v.num_heads,
            patch_size=v.patch_size, spatial_merge_size=v.spatial_merge_size, temporal_patch_size=v.temporal_patch_size,
            out_hidden_size=t.hidden_size, num_position_embeddings=v.num_position_embeddings,
            deepstack_visual_indexes=list(v.deepstack_visual_indexes), hidden_act="gelu_pytorch_tanh",
        ),
        text_config=dict(
            vocab_size=t.vocab_size, hidden_size=t.hidden_size, intermediate_size=t.intermediate_size,
            num_hidden_layers=t.num_hidden_layers, num_attention_heads=t.num_attention_heads,
            num_key_value_heads=t.num_key_value_heads, head_dim=t.head_dim, max_position_embeddings=t.max_position_embeddings,
            rms_norm_eps=t.rms_norm_eps, tie_word_embeddings=t.tie_word_embeddings,
            rope_parameters={"rope_type": "default", "rope_theta": t.rope_theta, "mrope_section": list(t.mrope_section),
                             "mrope_interleaved": True},
        ),
        tie_word_embeddings=t.tie_word_embeddings,
        **special,
    )


@dataclass
class Prefix:
    """What the backbone hands the expert; computed once per observation."""

    keys: list[torch.Tensor]  # n_expert x (B, kv_heads, L, head_dim), post k_norm + RoPE
    values: list[torch.Tensor]  # n_expert x (B, kv_heads, L, head_dim)
    mask: torch.Tensor  # (B, L) bool, False on padding
    next_pos: torch.Tensor  # (B,) int64, first position of the expert's tokens


def patchify(images: torch.Tensor, patch: int, merge: int, temporal: int) -> torch.Tensor:
    """(N, 3, S, S) float normalised -> (N * g * g, 3 * temporal * patch^2) in Qwen's merge-window order.

    The same layout as transformers' Qwen2VL image processor: a still image is repeated
    `temporal` times, and the patches of each merge x merge window are contiguous.
    """
    n, c, s, _ = images.shape
    g = s // patch
    x = images[:, None].expand(n, temporal, c, s, s)  # (N, T, C, S, S)
    x = x.reshape(n, temporal, c, g // merge, merge, patch, g // merge, merge, patch)
    x = x.permute(0, 3, 6, 4, 7, 2, 1, 5, 8)  # (N, gh, gw, mh, mw, C, T, p, p)
    return x.reshape(n * g * g, c * temporal * patch * patch)


class Backbone(nn.Module):
    def __init__(self, cfg: ModelConfig, vlm_path: str | Path | None = None, *, meta: bool = False):
        super().__init__()
        from transformers import Qwen3VLModel

        self.cfg = cfg
        if vlm_path is not None:
            vlm_path = Path(vlm_path)
            if not (vlm_path / "config.json").is_file():
                raise ModelError(f"--vlm-path {vlm_path}: no config.json (expected a local Qwen3-VL checkpoint dir; nothing is downloaded)")
            from transformers import AutoConfig

            hf_cfg = AutoConfig.from_pretrained(str(vlm_path), local_files_only=True)
            self._check_sizes(hf_cfg, vlm_path)
            self.tokenizer = HFTokenizer(vlm_path, hf_cfg) if cfg.tokenizer == "hf" else ByteTokenizer()
            full = Qwen3VLModel.from_pretrained(str(vlm_path), local_files_only=True, dtype=torch.float32) if not meta else None
            self.vlm = full if full is not None else Qwen3VLModel(hf_cfg)
        else:
            if cfg.tokenizer != "bytes" and not meta:
                raise ModelError(f"preset {cfg.preset!r} needs --vlm-path DIR (local Qwen3-VL weights and tokenizer); nothing is downloaded")
            self.tokenizer = ByteTokenizer()
            hf_cfg = hf_config(cfg, self.tokenizer if cfg.tokenizer == "bytes" else None)
            self.vlm = Qwen3VLModel(hf_cfg)
        self.hf_config = hf_cfg
        self.vlm.requires_grad_(False)
        self.vlm_path = None if vlm_path is None else str(vlm_path)
        if cfg.vlm_lora.rank > 0:
            self._add_lora()

    def _check_sizes(self, hf_cfg, path: Path) -> None:
        t, want = hf_cfg.text_config, self.cfg.text
        got = (t.num_hidden_layers, t.hidden_size, t.num_key_value_heads, t.head_dim)
        exp = (want.num_hidden_layers, want.hidden_size, want.num_key_value_heads, want.head_dim)
        if got != exp:
            raise ModelError(f"{path}/config.json: text (layers, hidden, kv heads, head dim) = {got}, preset {self.cfg.preset!r} wants {exp}")

    def _add_lora(self) -> None:
        from peft import LoraConfig, inject_adapter_in_model

        lc = self.cfg.vlm_lora
        cfg = LoraConfig(r=lc.rank, lora_alpha=lc.alpha, target_modules=lora_pattern(self.cfg), lora_dropout=0.0)
        inject_adapter_in_model(cfg, self.vlm)
        for name, p in self.vlm.named_parameters():
            p.requires_grad_("lora_" in name)

    def set_grad_checkpointing(self, on: bool = True) -> None:
        """Recompute each VLM layer in backward (non-reentrant); the prefix K/V survive (PrefixCache)."""
        if on:
            self.vlm.activation_checkpointing_enable(activation_checkpointing_kwargs={"use_reentrant": False})
        else:
            self.vlm.activation_checkpointing_disable()
        for layer in self.vlm.language_model.layers:
            layer._can_checkpoint_with_cache = on  # safe: PrefixCache does not store a replay's write

    def frozen_to_(self, dtype: torch.dtype) -> None:
        """Store the frozen VLM parameters (requires_grad False) in `dtype`; trainable ones stay fp32."""
        for p in self.vlm.parameters():
            if not p.requires_grad:
                p.data = p.data.to(dtype)

    # -- inputs ----------------------------------------------------------------------------
    def tokenize(self, prompts: list[str], n_views: list[int]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """prompts -> input_ids (B, L), attention_mask (B, L), mm_token_type_ids (B, L); right-padded."""
        tok, token = self.tokenizer, view_registry().image_token
        n_img = self.cfg.image_tokens
        rows = []
        for b, (prompt, n) in enumerate(zip(prompts, n_views, strict=True)):
            parts = prompt.split(token)
            if len(parts) - 1 != n:
                raise ModelError(f"sample {b}: prompt has {len(parts) - 1} {token} tokens but {n} views (rule: one tag + image per present view)")
            ids: list[int] = []
            for i, part in enumerate(parts):
                ids += tok.encode(part)
                if i < n:
                    ids += [tok.vision_start_id] + [tok.image_id] * n_img + [tok.vision_end_id]
            rows.append(ids)
        length = max(len(r) for r in rows)
        input_ids = torch.full((len(rows), length), tok.pad_id, dtype=torch.long)
        mask = torch.zeros(len(rows), length, dtype=torch.long)
        for b, r in enumerate(rows):
            input_ids[b, : len(r)] = torch.tensor(r)
            mask[b, : len(r)] = 1
        mm = (input_ids == tok.image_id).int() * mask.int()
        return input_ids, mask, mm

    def pixels(self, images: torch.Tensor, depth: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(N, C, S, S) views (uint8 rgb or float mm depth, flagged by `depth` (N,)) -> pixel_values, grid_thw."""
        n, _, s, _ = images.shape
        if s != self.cfg.image_size:
            raise ModelError(f"views are {s}x{s}, the model expects {self.cfg.image_size}x{self.cfg.image_size} (mix.yaml image_size)")
        x = images.float()
        rgb = x[:, :3] / 255.0 if x.shape[1] >= 3 else x[:, :1].expand(n, 3, s, s) / 255.0
        grey = (x[:, :1] / self.cfg.depth_max_mm).clamp(0, 1).expand(n, 3, s, s)
        x = torch.where(depth.view(n, 1, 1, 1), grey, rgb)  # (N, 3, S, S) in [0, 1]
        x = (x - IMAGE_MEAN) / IMAGE_STD
        v = self.cfg.vision
        pv = patchify(x, v.patch_size, v.spatial_merge_size, v.temporal_patch_size)
        g = s // v.patch_size
        grid = torch.tensor([[1, g, g]] * n, dtype=torch.long)
        return pv, grid

    # -- the prefix ------------------------------------------------------------------------
    def encode(self, prompts: list[str], views: torch.Tensor | None, depth: torch.Tensor | None, n_views: list[int]) -> Prefix:
        """views: (N, C, S, S) all present views of the batch, sample-major, in prompt order."""
        input_ids, attn, mm = self.tokenize(prompts, n_views)
        dev = next(self.vlm.parameters()).device
        input_ids, attn, mm = input_ids.to(dev), attn.to(dev), mm.to(dev)
        kw = {}
        grid = None
        if views is not None and len(views):
            pv, grid = self.pixels(views.to(dev), depth.to(dev))
            kw = dict(pixel_values=pv, image_grid_thw=grid.to(dev))
        pos, _ = self.vlm.get_rope_index(input_ids, mm, image_grid_thw=None if grid is None else grid.to(dev), attention_mask=attn)
        pos = pos.to(dev)  # (3, B, L)
        cache = _prefix_cache_class()(config=self.hf_config)
        # the layers write a cache passed in, whatever use_cache says; False only keeps transformers from
        # "disabling" it (with a warning) under gradient checkpointing
        self.vlm(input_ids=input_ids, attention_mask=attn, position_ids=pos, mm_token_type_ids=mm, use_cache=False, cache=cache, **kw)
        first = self.cfg.first_kv_layer
        layers = range(first, first + self.cfg.expert.num_layers)
        keys = [cache.layers[i].keys for i in layers]  # (B, kv, L, hd) each
        values = [cache.layers[i].values for i in layers]
        next_pos = (pos[0].masked_fill(attn == 0, -1).amax(dim=1) + 1).long()  # (B,)
        return Prefix(keys, values, attn.bool(), next_pos)
