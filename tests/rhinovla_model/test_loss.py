from __future__ import annotations

import itertools

import torch

from rhinovla_data.contract.schema import slot_space
from rhinovla_model.fakes import fake_batch
from rhinovla_model.loss import GlobalSum, global_normalize, masked_fm, sample_actions, sample_time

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


def test_flow_time_leans_to_the_noisy_end():
    """SPEC section 6: t = 0.999 * (1 - Beta(1.5, 1)) in our convention (t = 0 noise), on [0, 0.999],
    the mirror of the release's 0.001 + 0.999 * Beta(1.5, 1) with t = 1 noise."""
    from rhinovla_model.config import LossConfig

    t = sample_time(200_000, LossConfig(), torch.Generator().manual_seed(0)).double()
    assert float(t.min()) >= 0.0 and float(t.max()) <= 0.999
    assert float(t.min()) < 1e-3 and float(t.max()) > 0.99  # it spans the interval: noise is reached, the clean end is not
    assert abs(float(t.mean()) - 0.999 * 0.4) < 3e-3  # 0.3996: Beta(1.5, 1) has mean 0.6

    def cdf(x):  # P(t < x) = 1 - (1 - x / 0.999)^1.5 on [0, 0.999]
        return 1 - max(0.0, 1 - x / 0.999) ** 1.5

    edges = torch.linspace(0, 1, 11, dtype=torch.float64)
    counts = torch.histogram(t, bins=edges).hist / len(t)  # 10 bins
    want = torch.tensor([cdf(float(b)) - cdf(float(a)) for a, b in itertools.pairwise(edges)], dtype=torch.float64)
    assert float((counts - want).abs().max()) < 5e-3, (counts, want)
    noisy, clean = float((t < 0.1).double().mean()), float((t > 0.9).double().mean())
    assert abs(noisy - 0.1463) < 5e-3 and abs(clean - 0.0312) < 3e-3 and noisy > 4 * clean

    # the same draw, mirrored, is the release's: s = 1 - t = 0.001 + 0.999 * B, B = u^(1/1.5)
    g = torch.Generator().manual_seed(5)
    u = torch.rand(1000, generator=torch.Generator().manual_seed(5))
    assert torch.allclose(1 - sample_time(1000, LossConfig(), g), 0.001 + 0.999 * u.pow(1 / 1.5), atol=1e-6)


def test_euler_integrates_from_noise_at_t0_to_clean_at_t1(tiny_model, tiny_cfg, monkeypatch):
    """With the exact velocity of x_t = (1 - t) a + t z, i.e. (z - x) / (1 - t), 10 Euler steps from the noise land on z."""
    b = fake_batch(tiny_cfg, 2, [0, 1])
    z = b["actions"]  # (B, H, 72), masked slots 0
    noise = torch.randn(z.shape, generator=torch.Generator().manual_seed(3))
    seen = []

    def exact(prefix, batch, x, t, **kw):
        seen.append((float(t[0]), x.clone()))
        return (z - x) / (1 - t[:, None, None])  # (B, H, 72)

    monkeypatch.setattr(tiny_model, "velocity", exact)
    x = sample_actions(tiny_model, b, num_steps=10, noise=noise)
    assert [round(ti, 6) for ti, _ in seen] == [round(i / 10, 6) for i in range(10)]  # t = 0, 0.1, ..., 0.9
    assert torch.equal(seen[0][1][..., :16], noise[..., :16])  # t = 0 is the noise
    assert torch.allclose(x, z, atol=1e-5)  # t = 1 is the clean chunk


def test_entries_without_a_target_get_no_noise(tiny_model, tiny_cfg, monkeypatch):
    """No noise where there is no target: a slot weighted 0 in the whole chunk, masked slots, and the
    frames padded beyond the episode's end (SPEC section 6, as the reference release does)."""
    b = fake_batch(tiny_cfg, 3, [0, 1, 0])
    b["loss_weight"][..., 3] = 0.0  # slot 3: active (loss_mask) but its group is weighted 0
    for i, n_pad in ((0, 4), (2, 29)):  # sample 0: last 4 steps padded; sample 2: only step 0 is real
        b["loss_weight"][i, -n_pad:] = 0.0
        b["loss_mask"][i, -n_pad:] = False
        b["action_pad"][i, -n_pad:] = True
    seen = []
    orig = tiny_model.velocity

    def record(prefix, batch, x_t, t, **kw):
        seen.append(x_t)
        return orig(prefix, batch, x_t, t, **kw)

    monkeypatch.setattr(tiny_model, "velocity", record)
    noise, t = _fixed(tiny_cfg, b)
    out = tiny_model(b, noise, t)
    x_t = seen[0]  # (B, H, 72)
    assert (x_t[..., 3] == 0).all()  # no noise where the slot has loss weight 0, like the masked slots
    assert (x_t[..., 16:] == 0).all()
    assert (x_t[1, :, :3] != 0).all() and (x_t[1, :, 4:16] != 0).all()  # an unpadded sample: noise on every supervised entry
    assert (x_t[0, -4:] == 0).all() and (x_t[2, 1:] == 0).all()  # padded frames: no noise, no target
    assert (x_t[0, :-4, :3] != 0).all() and (x_t[2, 0, :3] != 0).all()
    # the loss ignores them too: changing the padded frames' actions changes nothing
    b2 = {**b, "actions": b["actions"].clone()}
    b2["actions"][0, -4:] += 5.0
    b2["actions"][2, 1:] -= 3.0
    assert torch.equal(tiny_model(b2, noise, t).loss, out.loss)


def test_global_normalize_is_the_global_batch_mean_under_ddp_averaging():
    """Two fake ranks with very different supervised counts: the loss is the global masked mean on
    both, and the MEAN of their gradients (what DDP applies) is the gradient of the one-batch loss."""
    g = torch.Generator().manual_seed(0)
    v = torch.randn(4, 30, 72, generator=g, requires_grad=True)
    u = torch.randn(4, 30, 72, generator=g)
    w = torch.zeros(4, 30, 72)
    w[:2, :, :40] = 1.0
    w[2:, :, :5] = 2.0  # rank 1 holds far fewer supervised entries
    full, _, _ = masked_fm(v, u, w, 1e-6)
    (want,) = torch.autograd.grad(full, v)
    shard = [slice(0, 2), slice(2, 4)]

    def local(r):  # this rank's numerator (1,) and denominator ()
        _, num, den = masked_fm(v[shard[r]], u[shard[r]], w[shard[r]], 1e-6)
        return num.sum().reshape(1), den.sum()

    sent = [torch.cat([n.detach(), d.detach().reshape(1)]) for n, d in (local(0), local(1))]
    losses, grads = [], []
    for r in range(2):
        fake = GlobalSum(lambda x, r=r: x + sent[1 - r], world_size=2)  # all-reduce(sum): own + the other rank's
        loss = global_normalize(*local(r), 1e-6, fake)[0]
        losses.append(loss)
        grads.append(torch.autograd.grad(loss, v)[0])
    assert all(torch.allclose(x, full) for x in losses)
    assert torch.allclose((grads[0] + grads[1]) / 2, want, atol=1e-9)
    per_rank = [global_normalize(*local(r), 1e-6)[0] for r in range(2)]  # the old, per-rank normalization
    assert not torch.allclose((per_rank[0] + per_rank[1]) / 2, full, rtol=1e-2)


def test_model_loss_with_a_global_sum_equals_the_one_batch_loss(tiny_cfg):
    """The model's loss (FM + base + residual) over 2 fake ranks == the loss of their union batch, gradients included."""
    from rhinovla_data.train.loader import collate
    from rhinovla_model.fakes import fake_sample
    from rhinovla_model.model import RhinoVLA

    g = torch.Generator().manual_seed(0)
    samples = [fake_sample(tiny_cfg, iid, g, n_views=2 if i % 2 == 0 else 1) for i, iid in enumerate([0, 1, 10, 0])]
    for smp in samples[2:]:  # rank 1: 4 active slots instead of 16 (a different denominator)
        smp["loss_mask"][:, 4:16] = False
        smp["loss_weight"][:, 4:16] = 0.0
    full_b, shards = collate(samples), [collate(samples[:2]), collate(samples[2:])]
    noise = torch.randn(4, 30, 72, generator=g)
    t = sample_time(4, tiny_cfg.loss, g)
    torch.manual_seed(0)
    model = RhinoVLA(tiny_cfg, (0, 1, 10))
    params = model.trainable_parameters()
    model.expert.layers[0].mlp.up_proj.lora_B.data.normal_(0, 0.1, generator=g)  # adapters on: residual != 0
    full = model(full_b, noise, t)
    want = torch.autograd.grad(full.loss, list(params.values()))
    sent = []

    def record(x):  # an all-reduce over one rank, keeping what this rank sends: numerators and denominator
        sent.append(x)
        return x

    for r in range(2):
        model(shards[r], noise[2 * r: 2 * r + 2], t[2 * r: 2 * r + 2], reduce=GlobalSum(record, 1))
    assert float(sent[0][-1]) > 3 * float(sent[1][-1])
    grads = []
    for r in range(2):
        out = model(shards[r], noise[2 * r: 2 * r + 2], t[2 * r: 2 * r + 2], reduce=GlobalSum(lambda x, r=r: x + sent[1 - r], 2))
        assert torch.allclose(out.loss, full.loss, rtol=1e-5) and torch.allclose(out.fm, full.fm, rtol=1e-5)
        grads.append(torch.autograd.grad(out.loss, list(params.values())))
    for name, a, b, w in zip(params, *grads, want, strict=True):
        assert torch.allclose((a + b) / 2, w, rtol=1e-3, atol=1e-6), name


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
