from __future__ import annotations

import torch

from rhinovla_data.contract.schema import slot_space
from rhinovla_model.fakes import fake_batch
from rhinovla_model.loss import masked_fm, sample_actions, sample_time

RES = list(slot_space().reserved_indices)


def _fixed(cfg, b):
    g = torch.Generator().manual_seed(1)
    return torch.randn(b["actions"].shape, generator=g), sample_time(b["actions"].shape[0], cfg.loss, g)


def test_loss_is_the_spec_formula(tiny_cfg):
    g = torch.Generator().manual_seed(0)
    v, u = torch.randn(2, 30, 72, generator=g), torch.randn(2, 30, 72, generator=g)
    w = (torch.rand(2, 30, 72, generator=g) > 0.5).float() * 2.0
    loss, _, _ = masked_fm(v, u, w, 1e-6)
    assert torch.allclose(loss, (w * (v - u) ** 2).sum() / (w.sum() + 1e-6))


def test_flow_time_is_beta_1_5_1_scaled():
    from rhinovla_model.config import LossConfig

    t = sample_time(200_000, LossConfig(), torch.Generator().manual_seed(0))
    assert float(t.max()) < 0.999 and float(t.min()) >= 0
    # Beta(1.5, 1): mean 1.5 / 2.5 = 0.6, then * 0.999
    assert abs(float(t.mean()) - 0.6 * 0.999) < 3e-3


def test_masked_slots_get_exactly_zero_gradient(tiny_model, tiny_cfg):
    b = fake_batch(tiny_cfg, 4, [0, 1, 0, 10])
    b["actions"].requires_grad_(True)
    b["state"].requires_grad_(True)
    noise, t = _fixed(tiny_cfg, b)
    out = tiny_model(b, noise, t)
    out.loss.backward()
    masked = ~b["loss_mask"][0, 0]  # slots 16..71 masked in the fake batch
    assert masked.sum() == 56
    assert (b["actions"].grad[:, :, masked] == 0).all()  # exactly zero, not small
    assert (b["actions"].grad[:, :, ~masked] != 0).any()
    assert (b["state"].grad[:, ~b["state_mask"][0]] == 0).all()
    w = tiny_model.expert.out.weight.grad  # (72, D): rows of masked slots never learn
    assert (w[masked] == 0).all() and (tiny_model.expert.out.bias.grad[masked] == 0).all()
    assert (w[~masked] != 0).any()


def test_reserved_slots_never_affect_the_loss(tiny_model, tiny_cfg):
    b = fake_batch(tiny_cfg, 4, [0, 1, 0, 10])
    noise, t = _fixed(tiny_cfg, b)
    clean = tiny_model(b, noise, t)
    dirty = {**b}
    for k in ("state", "actions", "state_mask", "loss_mask", "loss_weight"):
        dirty[k] = b[k].clone()
    dirty["state"][:, RES] = float("nan")  # not even NaN leaks through
    dirty["actions"][..., RES] = -1e3
    dirty["state_mask"][:, RES] = True  # even a dataset that claims them
    dirty["loss_mask"][..., RES] = True
    dirty["loss_weight"][..., RES] = 5.0
    bad = tiny_model(dirty, noise, t)
    assert torch.equal(clean.loss, bad.loss) and torch.equal(clean.per_sample, bad.per_sample)


def test_sampler_rezeroes_masked_slots_and_reuses_the_prefix(tiny_model, tiny_cfg, monkeypatch):
    b = fake_batch(tiny_cfg, 2, [0, 1])
    calls = []
    orig = tiny_model.encode
    monkeypatch.setattr(tiny_model, "encode", lambda batch: calls.append(1) or orig(batch))
    x = sample_actions(tiny_model, b, num_steps=10, generator=torch.Generator().manual_seed(0))
    assert x.shape == (2, 30, 72) and len(calls) == 1  # prefix once for 10 denoising steps
    assert (x[..., 16:] == 0).all() and (x[..., :16] != 0).any()
