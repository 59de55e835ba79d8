"""Model presets for the emulator: build each model's modules on META and trace them into ops.

    g = build_graph("rhinovla", views=3, horizon=30)      # rhinovla_model's own modules
    g = build_graph("pi05", views=3)                       # PaliGemma (SigLIP + Gemma) + a pi0.5-sized expert
    g.vision(batched=True) / g.vision(batched=False)      # 3 views in one pass / one view traced, run 3 times

Both presets use the same building blocks, so they are compared on equal terms:
    rhinovla  rhinovla_model.Backbone (transformers Qwen3VLModel, full preset, VLM LoRA merged = rank 0)
              + rhinovla_model.ActionExpert (full preset; instance LoRA merged = no adapter path)
    pi05      transformers SiglipVisionModel (27 x 1152, MLP 4304, patch 14, 224 px -> 256 tokens)
              + a Linear(1152 -> 2048) projector + transformers GemmaModel (18 x 2048, MLP 16384, 8/1 heads, hd 256)
              + rhinovla_model.ActionExpert sized as pi0.5's (18 x 1024, MLP 4096, 8/1 heads, hd 256, AdaRMS);
              it carries one state token more than pi0.5 (H + 1 suffix tokens instead of H): < 2% of expert FLOPs.
Stages: vision_encoder (patch embed, blocks, mergers/projector), vlm_backbone (decoder layers),
action_expert (expert layers, per denoising step), others (image normalisation/patchify, token
embedding, the expert's input/time/output projections and the Euler update, per step).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache

import torch
from torch import nn

from rhinovla_deploy.errors import DeployError
from rhinovla_deploy.trace import Op, trace_module

DEFAULTS = {
    # released settings: image px, merged tokens per view, horizon, denoising steps on the board
    "rhinovla": dict(image_size=256, tokens_per_view=64, horizon=30, steps=5, views=3, prompt_tokens=32),
    "pi05": dict(image_size=224, tokens_per_view=256, horizon=50, steps=10, views=3, prompt_tokens=32),
}
MODELS = tuple(DEFAULTS)


@dataclass
class Graph:
    model: str
    views: int
    horizon: int
    prompt_tokens: int
    vision_batched: list[Op]
    vision_single: list[Op]
    preprocess: list[Op]
    vlm: list[Op]
    expert_step: list[Op]  # one denoising step (expert layers + its in/out projections + Euler update)
    info: dict = field(default_factory=dict)

    def vision(self, batched: bool) -> list[Op]:
        if batched:
            return self.vision_batched
        return [dataclasses.replace(o, repeat=o.repeat * self.views) for o in self.vision_single]


class _Call(nn.Module):
    """Wrap a function (and the modules it uses) so the tracer can hook it."""

    def __init__(self, fn: Callable, **mods: nn.Module):
        super().__init__()
        self.fn = fn
        for k, m in mods.items():
            self.add_module(k, m)

    def forward(self, *a, **kw):
        return self.fn(*a, **kw)


class EulerStep(nn.Module):
    """x_{k+1} = x_k + dt * v, masked slots re-zeroed (SPEC section 6)."""

    def forward(self, x, v, dt, mask):  # (B, H, 72), (B, H, 72), (), (B, 72)
        return torch.where(mask[:, None, :], x + dt * v, torch.zeros((), dtype=x.dtype, device=x.device))


def _meta(*shape, dtype=torch.float32):
    return torch.empty(*shape, device="meta", dtype=dtype)


def _trace_expert(expert, keys, values, prefix_len, horizon, slot_dim) -> list[Op]:
    b = 1
    stage = lambda n: "action_expert" if n.startswith("expert.layers.") else "others"
    args = (keys, values, _meta(b, prefix_len, dtype=torch.bool), _meta(b, dtype=torch.long), _meta(b, horizon, slot_dim),
            _meta(b), _meta(b, slot_dim), _meta(b, slot_dim, dtype=torch.bool), _meta(b, slot_dim, dtype=torch.bool), None)
    ops, v = trace_module(expert, args, stage_of=stage, prefix="expert", per_step=True)
    eul, _ = trace_module(EulerStep(), (_meta(b, horizon, slot_dim), v, _meta(()), _meta(b, slot_dim, dtype=torch.bool)),
                          stage_of=lambda n: "others", prefix="euler", per_step=True)
    return ops + eul


def _rhinovla(views: int, horizon: int, prompt_tokens: int, cfg=None) -> Graph:
    from transformers import vision_utils as vu

    from rhinovla_model.backbone import Backbone, patchify
    from rhinovla_model.config import LoRAConfig, get_preset
    from rhinovla_model.expert import ActionExpert

    cfg = cfg or get_preset("full")
    cfg = cfg.replace(vlm_lora=LoRAConfig(rank=0), expert=dataclasses.replace(cfg.expert, horizon=horizon))
    with torch.device("meta"):
        bb = Backbone(cfg, meta=True)
        expert = ActionExpert(cfg.expert, (0,), cfg.text.rope_theta)
    bb.vlm.config._attn_implementation = "sdpa"
    for sub in (bb.vlm.visual, bb.vlm.language_model):
        sub.config._attn_implementation = "sdpa"
    vis, v = bb.vlm.visual, cfg.vision
    g = cfg.image_size // v.patch_size

    def vision_ops(n: int) -> list[Op]:
        grid = torch.tensor([[1, g, g]] * n)
        # grid-derived index tensors are data, not compute: precomputed on CPU (as the processor does)
        ii, iw = vu.get_vision_interpolation_indices_and_weights(
            grid, num_grid_per_side=vis.num_grid_per_side, mode=vis.interpolation_mode,
            align_corners=vis.interpolation_align_corners, spatial_merge_size=v.spatial_merge_size)
        pid = vu.get_vision_position_ids(grid, vis.spatial_merge_size)
        cu, mx = vu.get_vision_attention_seqlens(grid, vis.config)
        pv = _meta(n * g * g, 3 * v.temporal_patch_size * v.patch_size ** 2)
        ops, _ = trace_module(vis, (pv,), dict(grid_thw=grid, interp_indices=ii.to("meta"), interp_weights=iw.to("meta"),
                                               position_ids=pid.to("meta"), cu_seqlens=cu, max_seqlen=mx),
                              stage_of=lambda nm: "vision_encoder", prefix="visual")
        return ops

    pre, _ = trace_module(
        _Call(lambda x: patchify((x.float() / 255.0 - 0.5) / 0.5, v.patch_size, v.spatial_merge_size, v.temporal_patch_size)),
        (_meta(views, 3, cfg.image_size, cfg.image_size, dtype=torch.uint8),), stage_of=lambda nm: "others", prefix="preprocess")
    length = views * (cfg.image_tokens + 2) + prompt_tokens  # <vision_start> 64 x <image_pad> <vision_end> per view
    emb_ops, emb = trace_module(bb.vlm.language_model.embed_tokens, (_meta(1, length, dtype=torch.long),),
                                stage_of=lambda nm: "others", prefix="embed_tokens")
    lm = bb.vlm.language_model
    ops, out = trace_module(lm, (), dict(inputs_embeds=emb, position_ids=_meta(3, 1, length, dtype=torch.long), use_cache=True),
                            stage_of=lambda nm: "others" if nm.endswith("embed_tokens") else "vlm_backbone", prefix="language_model")
    cache = out.cache if getattr(out, "cache", None) is not None else out.past_key_values
    first = cfg.first_kv_layer
    keys = [cache.layers[i].keys for i in range(first, first + cfg.expert.num_layers)]
    values = [cache.layers[i].values for i in range(first, first + cfg.expert.num_layers)]
    step = _trace_expert(expert, keys, values, length, horizon, cfg.expert.slot_dim)
    return Graph("rhinovla", views, horizon, prompt_tokens, vision_ops(views), vision_ops(1), pre + emb_ops, ops, step,
                 info=dict(source=f"rhinovla_model ({cfg.preset} preset) traced on meta", prefix_tokens=length,
                           tokens_per_view=cfg.image_tokens, image_size=cfg.image_size))


def _pi05(views: int, horizon: int, prompt_tokens: int) -> Graph:
    from transformers import GemmaConfig, GemmaModel, SiglipVisionConfig, SiglipVisionModel

    from rhinovla_model.config import ExpertConfig
    from rhinovla_model.expert import ActionExpert

    img, patch = 224, 14
    scfg = SiglipVisionConfig(hidden_size=1152, intermediate_size=4304, num_hidden_layers=27, num_attention_heads=16,
                              image_size=img, patch_size=patch, vision_use_head=False)
    gcfg = GemmaConfig(hidden_size=2048, intermediate_size=16384, num_hidden_layers=18, num_attention_heads=8,
                       num_key_value_heads=1, head_dim=256, vocab_size=257152)
    ecfg = ExpertConfig(num_layers=18, hidden_size=1024, intermediate_size=4096, num_heads=8, num_kv_heads=1, head_dim=256,
                        horizon=horizon, instance_lora_rank=0)
    for c in (scfg, gcfg):
        c._attn_implementation = "sdpa"
    with torch.device("meta"):
        siglip = SiglipVisionModel(scfg)
        proj = nn.Linear(1152, 2048)
        gemma = GemmaModel(gcfg)
        expert = ActionExpert(ecfg, (0,), 10000.0)

    def vision_ops(n: int) -> list[Op]:
        enc = _Call(lambda x: proj(siglip(pixel_values=x).last_hidden_state), vision_tower=siglip, multi_modal_projector=proj)
        ops, _ = trace_module(enc, (_meta(n, 3, img, img),), stage_of=lambda nm: "vision_encoder", prefix="paligemma")
        return ops

    pre, _ = trace_module(_Call(lambda x: (x.float() / 255.0 - 0.5) / 0.5), (_meta(views, 3, img, img, dtype=torch.uint8),),
                          stage_of=lambda nm: "others", prefix="preprocess")
    tpv = (img // patch) ** 2
    length = views * tpv + prompt_tokens
    emb_ops, emb = trace_module(gemma.embed_tokens, (_meta(1, length, dtype=torch.long),), stage_of=lambda nm: "others",
                                prefix="embed_tokens")
    ops, out = trace_module(gemma, (), dict(inputs_embeds=emb, use_cache=True),
                            stage_of=lambda nm: "others" if nm.endswith("embed_tokens") else "vlm_backbone", prefix="gemma")
    cache = out.cache if getattr(out, "cache", None) is not None else out.past_key_values
    keys = [cache.layers[i].keys for i in range(18)]
    values = [cache.layers[i].values for i in range(18)]
    step = _trace_expert(expert, keys, values, length, horizon, ecfg.slot_dim)
    return Graph("pi05", views, horizon, prompt_tokens, vision_ops(views), vision_ops(1), pre + emb_ops, ops, step,
                 info=dict(source="transformers SigLIP + Gemma configs and a pi0.5-sized rhinovla_model.ActionExpert, on meta",
                           prefix_tokens=length, tokens_per_view=tpv, image_size=img))


_BUILDERS = {"rhinovla": _rhinovla, "pi05": _pi05}


@lru_cache(maxsize=32)
def build_graph(model: str, views: int | None = None, horizon: int | None = None, prompt_tokens: int | None = None) -> Graph:
    """Trace `model` (one of MODELS) with `views` camera views, action horizon and prompt text tokens."""
    if model not in _BUILDERS:
        raise DeployError(f"unknown model {model!r}; known models: {', '.join(MODELS)} (or a RUN_DIR with config.json)")
    d = DEFAULTS[model]
    views = d["views"] if views is None else views
    horizon = d["horizon"] if horizon is None else horizon
    prompt_tokens = d["prompt_tokens"] if prompt_tokens is None else prompt_tokens
    problems = [f"{k} = {x!r} (expected an integer >= 1)" for k, x in
                (("views", views), ("horizon", horizon), ("prompt_tokens", prompt_tokens)) if not isinstance(x, int) or x < 1]
    if problems:
        raise DeployError(f"model {model!r}: " + "; ".join(problems))
    return _BUILDERS[model](views, horizon, prompt_tokens)


@lru_cache(maxsize=8)
def graph_from_config(cfg, views: int | None = None, horizon: int | None = None, prompt_tokens: int | None = None) -> Graph:
    """A rhinovla_model ModelConfig (e.g. a run's config.json) traced like the `rhinovla` preset."""
    d = DEFAULTS["rhinovla"]
    return _rhinovla(views or d["views"], horizon or cfg.expert.horizon, prompt_tokens or d["prompt_tokens"], cfg)
