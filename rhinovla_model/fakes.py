"""Fake training batches in the exact `rhinovla_data.train.loader.collate` format (tests, smoke runs).

    batch = fake_batch(cfg, batch_size=4, instance_ids=[0, 1, 0, 10], seed=0)

Slots 0-15 (two arms + grippers) are active; every other slot, reserved D61-D71 included, is
masked and exactly 0, as the loader writes it. Views: head_rgb for all, left_wrist_rgb for even
samples (so samples carry different view counts and prompts of different lengths).
"""

from __future__ import annotations

from typing import Any

import torch

from rhinovla_data.contract.schema import view_registry
from rhinovla_data.train.loader import collate, slot_weights
from rhinovla_model.config import ModelConfig


def fake_sample(cfg: ModelConfig, instance_id: int, g: torch.Generator, n_views: int = 2, active: int = 16) -> dict[str, Any]:
    h, k, s = cfg.expert.horizon, cfg.expert.slot_dim, cfg.image_size
    mask = torch.zeros(k, dtype=torch.bool)
    mask[:active] = True
    reg = view_registry()
    tags = [("head", "rgb"), ("left_wrist", "rgb"), ("right_wrist", "rgb")][:n_views]
    images = {reg.feature_key(r, m): torch.randint(0, 256, (3, s, s), generator=g, dtype=torch.uint8) for r, m in tags}
    actions = torch.where(mask, torch.randn(h, k, generator=g).cumsum(0) * 0.1, torch.zeros(()))
    w = torch.from_numpy(slot_weights({}))
    return {
        "state": torch.where(mask, torch.randn(k, generator=g), torch.zeros(())),
        "state_mask": mask.clone(),
        "actions": actions,
        "action_pad": torch.zeros(h, dtype=torch.bool),
        "loss_mask": mask[None].expand(h, k).clone(),
        "loss_weight": torch.where(mask, w, torch.zeros(()))[None].expand(h, k).clone(),
        "images": images,
        "view_mask": torch.tensor([True] * n_views + [False] * (3 - n_views)),
        "view_tags": tags,
        "prompt": reg.render_prompt("pick up the cup", tags),
        "task": "pick up the cup",
        "instance_id": torch.tensor(instance_id, dtype=torch.int64),
        "dataset": torch.tensor(0),
        "index": torch.tensor(0),
    }


def fake_batch(cfg: ModelConfig, batch_size: int = 4, instance_ids: list[int] | None = None, seed: int = 0) -> dict[str, Any]:
    g = torch.Generator().manual_seed(seed)
    ids = instance_ids or [0] * batch_size
    return collate([fake_sample(cfg, ids[b], g, n_views=2 if b % 2 == 0 else 1) for b in range(len(ids))])
