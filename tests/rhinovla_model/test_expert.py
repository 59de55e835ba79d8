from __future__ import annotations

import numpy as np
import pytest
import torch

from rhinovla_model.backbone import patchify
from rhinovla_model.errors import ModelError
from rhinovla_model.fakes import fake_batch


def _randomize_adapters(model, seed=0):
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in model.expert.adapter_parameters():
            p.copy_(torch.randn(p.shape, generator=g) * 0.3)


def _inputs(cfg, b, seed=3):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(b["actions"].shape, generator=g), torch.rand(b["actions"].shape[0], generator=g)


def test_routing_changes_only_the_sample_whose_instance_changed(tiny_model, tiny_cfg):
    _randomize_adapters(tiny_model)
    b = fake_batch(tiny_cfg, 4, [0, 1, 0, 10])
    x, t = _inputs(tiny_cfg, b)
    with torch.no_grad():
        prefix = tiny_model.encode(b)
        v = tiny_model.velocity(prefix, b, x, t)  # (4, 30, 72)
        b2 = {**b, "instance_id": torch.tensor([0, 1, 10, 10])}  # sample 2: robot 0 -> robot 10
        v2 = tiny_model.velocity(prefix, b2, x, t)
        solo = tiny_model.velocity(prefix, {**b, "instance_id": torch.tensor([1, 1, 1, 1])}, x, t)
    assert torch.equal(v[[0, 1, 3]], v2[[0, 1, 3]])
    assert not torch.allclose(v[2], v2[2])
    assert torch.allclose(v[1], solo[1], atol=1e-6)  # a sample's output does not depend on its batch-mates' robots


def test_merge_folds_one_adapter_into_the_base_weights(tiny_model, tiny_cfg):
    _randomize_adapters(tiny_model)
    tiny_model.double()  # fp64 to isolate the algebra; the fp32 check follows
    for dtype, tol in ((torch.float64, 1e-10), (torch.float32, 1e-5)):
        tiny_model.to(dtype)
        b = fake_batch(tiny_cfg, 3, [1, 1, 1])
        b["state"] = b["state"].to(dtype)
        x, t = _inputs(tiny_cfg, b)
        with torch.no_grad():
            prefix = tiny_model.encode({**b, "images": {k: v.to(dtype) for k, v in b["images"].items()}})
            prefix.keys = [k.to(dtype) for k in prefix.keys]
            prefix.values = [v.to(dtype) for v in prefix.values]
            routed = tiny_model.velocity(prefix, b, x.to(dtype), t.to(dtype))
            merged = tiny_model.expert.merged(1)
            out = merged(prefix.keys, prefix.values, prefix.mask, prefix.next_pos, x.to(dtype), t.to(dtype), b["state"],
                         b["state_mask"], b["loss_mask"].any(1), None)
        assert merged.adapter_parameters()[0].shape[0] == 0  # no adapters left: one graph for every robot
        assert (out - routed).abs().max() < tol, (dtype, float((out - routed).abs().max()))


def test_instance_without_an_adapter_slot_is_refused(tiny_model, tiny_cfg):
    b = fake_batch(tiny_cfg, 2, [0, 7])
    with pytest.raises(ModelError, match=r"instance_id \[7\] has no adapter slot in this expert \(slots exist for instance ids \[0, 1, 10\]"):
        tiny_model(b)


def test_expert_positions_continue_the_backbone(tiny_model, tiny_cfg):
    b = fake_batch(tiny_cfg, 2, [0, 0])  # sample 0 has 2 views, sample 1 one view: different prefix lengths
    with torch.no_grad():
        prefix = tiny_model.encode(b)
    lengths = prefix.mask.sum(1)
    assert lengths[0] > lengths[1]
    # 64 image tokens per view take 8 positions each (M-RoPE h/w grid), so next_pos < length
    assert (prefix.next_pos < lengths).all() and (prefix.next_pos > 0).all()
    k = prefix.keys[0]
    assert k.shape == (2, tiny_cfg.text.num_key_value_heads, prefix.mask.shape[1], tiny_cfg.text.head_dim)
    assert len(prefix.keys) == tiny_cfg.expert.num_layers


def test_patchify_matches_the_qwen_image_processor_layout():
    from transformers import Qwen2VLImageProcessor

    img = np.random.default_rng(0).integers(0, 256, (64, 64, 3), dtype=np.uint8)
    proc = Qwen2VLImageProcessor(do_resize=False, patch_size=16, merge_size=2, temporal_patch_size=2,
                                 image_mean=[0.5] * 3, image_std=[0.5] * 3)
    ref = proc(images=[img], return_tensors="pt")
    x = (torch.from_numpy(img).permute(2, 0, 1)[None].float() / 255 - 0.5) / 0.5
    ours = patchify(x, 16, 2, 2)
    assert ref["image_grid_thw"].tolist() == [[1, 4, 4]]
    assert torch.allclose(ours, ref["pixel_values"].float(), atol=1e-5)


def test_merged_expert_refuses_another_robot(tiny_model, tiny_cfg):
    b = fake_batch(tiny_cfg, 2, [1, 1])
    x, t = _inputs(tiny_cfg, b)
    with torch.no_grad():
        prefix = tiny_model.encode(b)
    merged = tiny_model.expert.merged(1)
    with pytest.raises(ModelError, match="instance 1's adapter merged in; got instance_id \\[0, 1\\]"):
        merged(prefix.keys, prefix.values, prefix.mask, prefix.next_pos, x, t, b["state"], b["state_mask"],
               b["loss_mask"].any(1), torch.tensor([0, 1]))
