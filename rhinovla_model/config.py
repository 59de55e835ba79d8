"""Model, loss and training configuration: frozen dataclasses with named presets.

    cfg = get_preset("full")        # SPEC section 6 sizes (Qwen3-VL-2B + 0.40B Action Expert)
    cfg = get_preset("tiny")        # same code, a few layers and small widths (tests, CPU demo)
    d = cfg.to_dict(); ModelConfig.from_dict(d) == cfg

Sizes of `full` (SPEC section 6):
    text     28 layers, hidden 2048, MLP 6144, 16 heads / 8 KV heads, head dim 128, tied embeddings
    vision   24 layers, hidden 1024, MLP 4096, 16 heads, patch 16, spatial merge 2
             -> a 256x256 image is a 16x16 patch grid = 64 merged tokens
    expert   18 layers, hidden 1024, MLP 3072, 16 heads / 8 KV heads, head dim 128
             expert layer j reads the K/V of backbone layer (28 - 18) + j = 10 + j
    H = 30 action tokens + 1 state token, 72 slots.
The expert's KV heads x head dim must equal the backbone's (it attends to the backbone's K/V as is).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from rhinovla_data.contract.schema import SLOT_DIM


class ConfigError(ValueError):
    """A config is inconsistent or a preset is unknown."""


@dataclass(frozen=True)
class VisionConfig:
    depth: int = 24
    hidden_size: int = 1024
    intermediate_size: int = 4096
    num_heads: int = 16
    patch_size: int = 16
    spatial_merge_size: int = 2
    temporal_patch_size: int = 2
    num_position_embeddings: int = 2304
    deepstack_visual_indexes: tuple[int, ...] = (5, 11, 17)


@dataclass(frozen=True)
class TextConfig:
    num_hidden_layers: int = 28
    hidden_size: int = 2048
    intermediate_size: int = 6144
    num_attention_heads: int = 16
    num_key_value_heads: int = 8
    head_dim: int = 128
    vocab_size: int = 151936
    rope_theta: float = 5_000_000.0
    mrope_section: tuple[int, int, int] = (24, 20, 20)
    max_position_embeddings: int = 262144
    rms_norm_eps: float = 1e-6
    tie_word_embeddings: bool = True


@dataclass(frozen=True)
class LoRAConfig:
    """VLM LoRA (peft) on the text decoder's attention and MLP projections that reach the K/V the expert reads (backbone.lora_pattern)."""

    rank: int = 16
    alpha: float = 16.0
    target_modules: tuple[str, ...] = ("q_proj", "k_proj", "v_proj", "o_proj", "gate_proj", "up_proj", "down_proj")


@dataclass(frozen=True)
class ExpertConfig:
    num_layers: int = 18
    hidden_size: int = 1024
    intermediate_size: int = 3072
    num_heads: int = 16
    num_kv_heads: int = 8
    head_dim: int = 128
    horizon: int = 30
    slot_dim: int = SLOT_DIM
    rms_norm_eps: float = 1e-6
    instance_lora_rank: int = 16
    instance_lora_alpha: float = 16.0
    gate_bias_init: float = 1.0  # tanh(1) = 0.76: every block contributes from step 0 (see expert.py)


@dataclass(frozen=True)
class LossConfig:
    """Loss = FM(v) + base_weight * FM(v_base) + residual_weight * masked mean ||v - v_base||^2."""

    base_weight: float = 0.5
    residual_weight: float = 0.01
    time_beta_alpha: float = 1.5  # t = 0.999 * (1 - Beta(1.5, 1)) in [0, 0.999]: leans to the noisy end t = 0 (SPEC section 6)
    time_scale: float = 0.999
    eps: float = 1e-6
    num_steps: int = 10  # Euler steps of the sampler (training configs: 10; board default: 5)


@dataclass(frozen=True)
class TrainConfig:
    batch_size: int = 32
    lr: float = 5e-5
    weight_decay: float = 1e-4
    warmup_steps: int = 1000
    grad_clip: float = 1.0
    save_every: int = 1000
    val_every: int = 1000
    val_batches: int = 4
    log_every: int = 10
    num_workers: int = 4
    ema_decay: float = 0.99  # EMA of the trainable weights (openpi's default); 0: none


@dataclass(frozen=True)
class ModelConfig:
    preset: str
    vision: VisionConfig = field(default_factory=VisionConfig)
    text: TextConfig = field(default_factory=TextConfig)
    vlm_lora: LoRAConfig = field(default_factory=LoRAConfig)
    expert: ExpertConfig = field(default_factory=ExpertConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    image_size: int = 256
    tokenizer: str = "hf"  # "hf": the tokenizer shipped in --vlm-path; "bytes": ByteTokenizer (tokenizer.py)
    depth_max_mm: float = 4000.0  # depth views: mm / depth_max_mm clipped to [0, 1], as 3 grey channels

    def __post_init__(self):
        problems = []
        e, t, v = self.expert, self.text, self.vision
        if e.num_kv_heads * e.head_dim != t.num_key_value_heads * t.head_dim:
            problems.append(
                f"expert KV width {e.num_kv_heads}x{e.head_dim} != backbone KV width {t.num_key_value_heads}x{t.head_dim} "
                "(rule: expert layers attend to the backbone's K/V as they are)"
            )
        if e.num_layers > t.num_hidden_layers:
            problems.append(f"expert has {e.num_layers} layers but the backbone only {t.num_hidden_layers} to read K/V from")
        if e.num_heads % e.num_kv_heads:
            problems.append(f"expert heads {e.num_heads} not a multiple of KV heads {e.num_kv_heads}")
        if self.image_size % (v.patch_size * v.spatial_merge_size):
            problems.append(f"image_size {self.image_size} not a multiple of patch {v.patch_size} x merge {v.spatial_merge_size}")
        if self.tokenizer not in ("hf", "bytes"):
            problems.append(f"tokenizer {self.tokenizer!r} is not one of hf, bytes")
        if problems:
            raise ConfigError(f"config {self.preset!r}: " + "; ".join(problems))

    @property
    def first_kv_layer(self) -> int:
        """Backbone layer whose K/V expert layer 0 reads (10 for `full`)."""
        return self.text.num_hidden_layers - self.expert.num_layers

    @property
    def image_tokens(self) -> int:
        """Merged visual tokens per view: (S / patch / merge)^2 = 64 at 256x256."""
        g = self.image_size // (self.vision.patch_size * self.vision.spatial_merge_size)
        return g * g

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ModelConfig:
        subs = {"vision": VisionConfig, "text": TextConfig, "vlm_lora": LoRAConfig, "expert": ExpertConfig,
                "loss": LossConfig, "train": TrainConfig}
        kw = {}
        for k, v in d.items():
            if k in subs:
                fields = {f.name: f for f in dataclasses.fields(subs[k])}
                unknown = set(v) - set(fields)
                if unknown:
                    raise ConfigError(f"config.{k}: unknown keys {sorted(unknown)} (known: {', '.join(fields)})")
                kw[k] = subs[k](**{n: tuple(x) if isinstance(x, list) else x for n, x in v.items()})
            else:
                kw[k] = v
        return cls(**kw)

    def replace(self, **kw) -> ModelConfig:
        return dataclasses.replace(self, **kw)


def _full() -> ModelConfig:
    return ModelConfig(preset="full")


def _tiny() -> ModelConfig:
    return ModelConfig(
        preset="tiny",
        vision=VisionConfig(depth=2, hidden_size=32, intermediate_size=64, num_heads=2, num_position_embeddings=256,
                            deepstack_visual_indexes=(0,)),
        text=TextConfig(num_hidden_layers=4, hidden_size=64, intermediate_size=128, num_attention_heads=4,
                        num_key_value_heads=2, head_dim=16, vocab_size=264, max_position_embeddings=4096),
        vlm_lora=LoRAConfig(rank=4, alpha=8.0),
        expert=ExpertConfig(num_layers=2, hidden_size=64, intermediate_size=128, num_heads=4, num_kv_heads=2, head_dim=16,
                            instance_lora_rank=4, instance_lora_alpha=8.0),
        train=TrainConfig(batch_size=4, lr=1e-3, weight_decay=0.0, warmup_steps=5, save_every=25, val_every=50,
                          val_batches=1, log_every=1, num_workers=0),
        tokenizer="bytes",
    )


PRESETS = {"full": _full, "tiny": _tiny}


def get_preset(name: str) -> ModelConfig:
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; known presets: {', '.join(PRESETS)}")
    return PRESETS[name]()
