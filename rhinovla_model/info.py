"""Parameter counts of a preset, built on the meta device (no memory, no weights); `rhinovla-model info`
(rhinovla_cli.model) prints them.

    count_params("full")   # {"vlm_params": ..., "action_expert_params": ..., ...}

vlm_params counts the inference path of Qwen3VLModel once: vision tower (patch embed, position
embedding, blocks, merger, deepstack mergers) + text decoder with the token embedding counted
once (it is tied to the LM head, and the LM head is not part of the VLA: nothing decodes text).
The VLM LoRA is reported apart (vlm_lora_params). action_expert_params is the shared expert,
i.e. the graph deployed after merging one adapter; instance_lora_params is all routed adapters.
"""

from __future__ import annotations

import torch

from rhinovla_model.config import get_preset

REFERENCE = {"full": {"vlm_params": 2.13e9, "action_expert_params": 0.40e9}}


def count_params(preset: str, instance_ids: tuple[int, ...] = (0,)) -> dict[str, int]:
    from rhinovla_model.model import RhinoVLA

    cfg = get_preset(preset)
    with torch.device("meta"):
        model = RhinoVLA(cfg, instance_ids, meta=True)
    seen: set[int] = set()

    def total(named) -> int:
        n = 0
        for _, p in named:
            if id(p) not in seen:  # tied weights once
                seen.add(id(p))
                n += p.numel()
        return n

    vlm = [(n, p) for n, p in model.backbone.named_parameters() if "lora_" not in n]
    lora = [(n, p) for n, p in model.backbone.named_parameters() if "lora_" in n]
    expert = [(n, p) for n, p in model.expert.named_parameters() if "lora_" not in n]
    inst = [(n, p) for n, p in model.expert.named_parameters() if "lora_" in n]
    out = {
        "preset": preset,
        "vlm_params": total(vlm),
        "vlm_lora_params": total(lora),
        "action_expert_params": total(expert),
        "instance_lora_params": (n_inst := total(inst)),
        "instance_lora_params_per_robot": n_inst // max(1, len(instance_ids)),
    }
    out["total_params"] = out["vlm_params"] + out["action_expert_params"]
    out["total_params_training"] = out["total_params"] + out["vlm_lora_params"] + out["instance_lora_params"]
    return out
