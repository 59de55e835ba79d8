"""--precision bf16 and --grad-checkpointing on the tiny model (CPU)."""

from __future__ import annotations

import copy

import torch

from rhinovla_model.fakes import fake_batch
from rhinovla_model.loss import sample_time


def _inputs(cfg):
    b = fake_batch(cfg, 4, [0, 1, 0, 10])
    g = torch.Generator().manual_seed(1)
    return b, torch.randn(b["actions"].shape, generator=g), sample_time(4, cfg.loss, g)


def test_bf16_loss_is_close_to_fp32_and_keeps_trainable_weights_fp32(tiny_model, tiny_cfg):
    b, noise, t = _inputs(tiny_cfg)
    params = tiny_model.trainable_parameters()
    ref = tiny_model(b, noise, t)
    low = copy.deepcopy(tiny_model)
    low_params = low.trainable_parameters()
    low.backbone.frozen_to_(torch.bfloat16)
    frozen = [p for p in low.backbone.parameters() if not p.requires_grad]
    assert frozen and all(p.dtype == torch.bfloat16 for p in frozen)
    assert all(p.dtype == torch.float32 for p in low_params.values())
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = low(b, noise, t)
    assert out.loss.dtype == torch.float32
    loss, want = float(out.loss.detach()), float(ref.loss.detach())
    assert abs(loss - want) < 0.01 * want, (loss, want)
    assert abs(float(out.fm.detach()) - float(ref.fm)) < 0.01 * float(ref.fm)
    out.loss.backward()
    assert all(p.grad is not None and p.grad.dtype == torch.float32 and torch.isfinite(p.grad).all() for p in low_params.values())
    assert len(low_params) == len(params)


def test_grad_checkpointing_gives_the_same_gradients_and_recomputes(tiny_model, tiny_cfg):
    b, noise, t = _inputs(tiny_cfg)
    params = tiny_model.trainable_parameters()
    calls = {"vlm": 0, "expert": 0}
    tiny_model.backbone.vlm.language_model.layers[0].mlp.register_forward_pre_hook(lambda *a: calls.__setitem__("vlm", calls["vlm"] + 1))
    tiny_model.expert.layers[0].mlp.register_forward_pre_hook(lambda *a: calls.__setitem__("expert", calls["expert"] + 1))
    tiny_model.train()
    ref = tiny_model(b, noise, t)
    ref.loss.backward()
    want = {n: p.grad.clone() for n, p in params.items()}
    plain = dict(calls)
    tiny_model.zero_grad(set_to_none=True)
    tiny_model.set_grad_checkpointing(True)
    out = tiny_model(b, noise, t)
    out.loss.backward()
    assert torch.equal(out.loss, ref.loss)
    bad = [n for n, p in params.items() if not torch.allclose(p.grad, want[n], rtol=1e-5, atol=1e-7)]
    assert not bad, bad
    # recomputed in backward (the MLP starts again: pre-hook): the VLM layer once more,
    # the expert layer once more per velocity call (v and v_base)
    assert calls["vlm"] - plain["vlm"] == 2 * plain["vlm"] and calls["expert"] - plain["expert"] == 2 * plain["expert"], (plain, calls)
