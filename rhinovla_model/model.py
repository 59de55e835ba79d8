"""RhinoVLA = frozen Qwen3-VL backbone (+ VLM LoRA) -> prefix K/V -> Action Expert (+ routed instance LoRA).

    model = RhinoVLA(get_preset("tiny"), instance_ids=(0, 1, 10))
    prefix = model.encode(batch)                    # once per observation
    v = model.velocity(prefix, batch, x_t, t)       # (B, H, 72), reused across denoising steps

`batch` is `rhinovla_data.train.loader.collate` output (or the same keys for one observation). Masks
are sanitised here, once: reserved slots D61-D71 are forced off in both masks, masked state
values are zeroed, so neither a reserved slot nor a masked value can reach the model.
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn as nn

from rhinovla_data.contract.schema import view_registry
from rhinovla_model.backbone import Backbone, Prefix
from rhinovla_model.config import ModelConfig
from rhinovla_model.errors import ModelError
from rhinovla_model.expert import ActionExpert
from rhinovla_model.loss import GlobalSum, LossOutput, flow_matching_loss
from rhinovla_model.masks import batch_masks


class RhinoVLA(nn.Module):
    def __init__(self, cfg: ModelConfig, instance_ids: tuple[int, ...], vlm_path: str | None = None, *, meta: bool = False):
        super().__init__()
        if not instance_ids:
            raise ModelError("instance_ids is empty (rule: at least one robot adapter slot)")
        self.cfg = cfg
        self.backbone = Backbone(cfg, vlm_path, meta=meta)
        self.expert = ActionExpert(cfg.expert, tuple(sorted(set(instance_ids))), cfg.text.rope_theta)

    @property
    def instance_ids(self) -> tuple[int, ...]:
        return self.expert.instance_ids

    def views_of(self, batch: dict[str, Any]) -> tuple[torch.Tensor | None, torch.Tensor | None, list[int]]:
        """All present views of the batch, sample-major in prompt order: (N, C, S, S), depth flags (N,), per-sample counts."""
        reg = view_registry()
        imgs, depth, counts = [], [], []
        for b, tags in enumerate(batch["view_tags"]):
            counts.append(len(tags))
            for role, modality in tags:
                key = reg.feature_key(role, modality)
                if key not in batch["images"]:
                    raise ModelError(f"sample {b}: view {key} is tagged in the prompt but absent from images (have {list(batch['images'])})")
                x = batch["images"][key][b]  # (C, S, S)
                if x.shape[0] == 1:
                    x = x.expand(3, *x.shape[1:])
                imgs.append(x.float())
                depth.append(modality == "depth")
        if not imgs:
            return None, None, counts
        return torch.stack(imgs), torch.tensor(depth), counts

    def encode(self, batch: dict[str, Any]) -> Prefix:
        views, depth, counts = self.views_of(batch)
        return self.backbone.encode(list(batch["prompt"]), views, depth, counts)

    def velocity(self, prefix: Prefix, batch: dict[str, Any], x_t: torch.Tensor, t: torch.Tensor, *, adapters: bool = True) -> torch.Tensor:
        """v (B, H, 72) at noisy chunk x_t (B, H, 72), time t (B,); masked slots exactly 0."""
        sm, am = batch_masks(batch)
        dev = x_t.device
        return self.expert(
            prefix.keys, prefix.values, prefix.mask.to(dev), prefix.next_pos.to(dev), x_t, t.to(dev),
            batch["state"].to(dev), sm.to(dev), am.to(dev), batch["instance_id"].to(dev) if adapters else None,
        )

    def trainable_parameters(self, post_train_instance: int | None = None) -> dict[str, nn.Parameter]:
        """Pre-training: VLM LoRA + expert (base and adapters). Post-training: only the adapters (one slot's rows learn)."""
        out = {}
        for n, p in self.named_parameters():
            if post_train_instance is None:
                keep = n.startswith("expert.") or (n.startswith("backbone.") and "lora_" in n)
            else:
                keep = n.startswith("expert.") and "lora_" in n
            p.requires_grad_(keep)
            if keep:
                out[n] = p
        return out

    def set_grad_checkpointing(self, on: bool = True) -> None:
        """Recompute VLM and expert layers in backward instead of keeping their activations."""
        self.backbone.set_grad_checkpointing(on)
        self.expert.grad_checkpointing = on

    def forward(self, batch: dict[str, Any], noise: torch.Tensor | None = None, t: torch.Tensor | None = None, generator=None,
                reduce: GlobalSum | None = None) -> LossOutput:
        """The training loss (rhinovla_model.loss.flow_matching_loss) as forward(), so wrappers (DDP) work.

        `reduce` (data-parallel training): sums the loss numerators / denominator over the ranks, so
        the loss is normalized globally (see rhinovla_model.loss.global_normalize).
        """
        return flow_matching_loss(self, batch, self.cfg.loss, generator, noise=noise, t=t, reduce=reduce)
