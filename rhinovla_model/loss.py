"""Masked flow matching (SPEC section 5) and the Euler sampler.

Convention (SPEC): z = clean chunk (B, H, 72), a ~ N(0, I) noise, t in [0, 1],
    x_t = (1 - t) a + t z,   target u = z - a,   v = f(x_t, t, s, m_s, m_a, c_vlm, r)
    FM(v) = sum_{b,h,d} m(b,h,d) w(b,h,d) (v - u)^2 / (sum m w + eps)
with m = the sample's loss_mask (action mask AND not padded) and w = loss_weight (slot-group
weight; 0 on reserved slots). So t = 0 is pure noise and t = 1 the data; the sampler integrates
dx/dt = v from t = 0 to 1.
Total = FM(v) + base_weight * FM(v_base) + residual_weight * R, where v_base is the expert with
the instance LoRA off (the shared base must predict well on its own) and
R = sum m w (v - v_base)^2 / (sum m w + eps) keeps the adapter a small correction.
Flow time (SPEC section 6): t = 0.999 * (1 - B), B ~ Beta(1.5, 1), drawn as B = u^(1 / 1.5), u ~ U(0, 1)
(the Beta(a, 1) CDF is b^a), so it comes from a torch.Generator. The reference release (and openpi) draw
s = 0.001 + 0.999 * B in their own convention, where s = 1 is pure noise (x_s = s * noise + (1 - s) * data);
ours is its mirror t = 1 - s, so t spans [0, 0.999]: it may be pure noise (t = 0, where inference starts)
and never quite the clean chunk. The density of t, proportional to sqrt(1 - t / 0.999), leans toward the
NOISY end: mean 0.999 * 0.4 = 0.3996, P(t < 0.1) = 0.146, P(t > 0.9) = 0.031.
An entry (h, d) with no supervision weight carries neither a target nor noise: x_t and u are exactly 0
there. That covers a slot masked or weighted 0 in the whole chunk (reserved, an absent joint,
`loss_weights: {group: 0}`) and the frames padded beyond an episode's end: the reference release keeps
only chunks that fit inside their episode and multiplies its noise and target by the (H, D) action mask,
so it never puts noise where there is no target.
Data parallel: with `reduce` (a GlobalSum over the ranks) every masked mean is sum_ranks numerator /
(sum_ranks denominator + eps), the mean over the global batch (see `global_normalize`).
The `model` argument is a `rhinovla_model.model.RhinoVLA`, typed as nn.Module: the model imports
this module, so this module never imports the model (masks come from rhinovla_model.masks).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn as nn

from rhinovla_model.config import LossConfig
from rhinovla_model.masks import batch_masks


def sample_time(n: int, cfg: LossConfig, generator: torch.Generator | None = None) -> torch.Tensor:
    """(n,) float32 flow times t = time_scale * (1 - Beta(time_beta_alpha, 1)) in [0, time_scale]: t = 0 noise, 1 data."""
    u = torch.rand(n, generator=generator)
    return cfg.time_scale * (1.0 - u.pow(1.0 / cfg.time_beta_alpha))


def masked_fm(v: torch.Tensor, target: torch.Tensor, weight: torch.Tensor, eps: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(loss, per-sample numerator (B,), per-sample denominator (B,)); weight (B, H, 72) = m * w."""
    err = (v - target).pow(2) * weight  # (B, H, 72); exactly 0 where weight is 0
    num = err.sum(dim=(1, 2))  # (B,)
    den = weight.sum(dim=(1, 2))  # (B,)
    return num.sum() / (den.sum() + eps), num, den


@dataclass(frozen=True)
class GlobalSum:
    """Sum over the data-parallel ranks: all_reduce(x) returns sum_ranks x (same on every rank)."""

    all_reduce: Callable[[torch.Tensor], torch.Tensor]
    world_size: int


def global_normalize(nums: torch.Tensor, den: torch.Tensor, eps: float, reduce: GlobalSum | None = None) -> torch.Tensor:
    """(K,) masked means sum_ranks nums / (sum_ranks den + eps) of this rank's numerators nums (K,) and denominator den ().

    Without `reduce`: nums / (den + eps). With it, the value is the global mean on every rank, and this
    rank's gradient is world_size * d nums / (global den + eps), so DDP's MEAN of the ranks' gradients
    is exactly the gradient of the global loss (a per-rank mean would weight every rank equally,
    whatever its number of supervised entries).
    """
    if reduce is None:
        return nums / (den + eps)
    tot = reduce.all_reduce(torch.cat([nums.detach(), den.detach().reshape(1)]))  # (K + 1,) summed over ranks
    g_num, g_den = tot[:-1], tot[-1]
    local = nums * reduce.world_size  # (K,)
    return (local - local.detach() + g_num) / (g_den + eps)  # value: global mean; gradient: local / global den


@dataclass
class LossOutput:
    loss: torch.Tensor  # scalar, what is optimised
    fm: torch.Tensor  # FM(v)
    fm_base: torch.Tensor  # FM(v_base)
    residual: torch.Tensor  # R
    per_sample: torch.Tensor  # (B,) FM(v) of each sample (for per-instance logging)
    weight_sum: torch.Tensor  # (B,) sum m w of each sample


def supervision_weight(batch: dict[str, Any]) -> torch.Tensor:
    """(B, H, 72) m * w: loss_mask AND the model's action mask (reserved off), times loss_weight."""
    _, am = batch_masks(batch)
    m = batch["loss_mask"].bool() & am[:, None, :]
    return torch.where(m, batch["loss_weight"].float(), torch.zeros(()))


def flow_matching_loss(
    model: nn.Module,
    batch: dict[str, Any],
    cfg: LossConfig,
    generator: torch.Generator | None = None,
    *,
    noise: torch.Tensor | None = None,
    t: torch.Tensor | None = None,
    reduce: GlobalSum | None = None,
) -> LossOutput:
    z = batch["actions"].float()  # (B, H, 72)
    b = z.shape[0]
    weight = supervision_weight(batch)  # (B, H, 72)
    z = torch.where(weight > 0, z, torch.zeros(()))  # unsupervised entries carry no target at all
    a = torch.randn(z.shape, generator=generator) if noise is None else noise  # (B, H, 72)
    a = torch.where(weight > 0, a, torch.zeros(()))  # no noise without a target: weight-0 slots, padded frames
    t = sample_time(b, cfg, generator) if t is None else t  # (B,)
    x_t = (1 - t[:, None, None]) * a + t[:, None, None] * z  # (B, H, 72)
    u = z - a  # (B, H, 72)
    dev = next(model.expert.parameters()).device
    x_t, u, weight, t = x_t.to(dev), u.to(dev), weight.to(dev), t.to(dev)
    prefix = model.encode(batch)
    v = model.velocity(prefix, batch, x_t, t).float()  # (B, H, 72); fp32 for the loss (bf16 autocast)
    _, num, den = masked_fm(v, u, weight, cfg.eps)
    nums = [num.sum()]
    if cfg.base_weight > 0 or cfg.residual_weight > 0:
        v_base = model.velocity(prefix, batch, x_t, t, adapters=False).float()  # (B, H, 72)
        nums += [masked_fm(v_base, u, weight, cfg.eps)[1].sum(), masked_fm(v, v_base, weight, cfg.eps)[1].sum()]
    means = global_normalize(torch.stack(nums), den.sum(), cfg.eps, reduce)  # (1,) or (3,): FM(v)[, FM(v_base), R]
    fm = means[0]
    fm_base = residual = torch.zeros((), device=dev)
    total = fm
    if len(nums) == 3:
        fm_base, residual = means[1], means[2]
        total = fm + cfg.base_weight * fm_base + cfg.residual_weight * residual
    return LossOutput(total, fm.detach(), fm_base.detach(), residual.detach(), (num / (den + cfg.eps)).detach(), den.detach())


@torch.no_grad()
def sample_actions(
    model: nn.Module,
    batch: dict[str, Any],
    num_steps: int = 10,
    generator: torch.Generator | None = None,
    noise: torch.Tensor | None = None,
) -> torch.Tensor:
    """Normalized action chunk (B, H, 72) by `num_steps` Euler steps from t = 0 (noise) to 1.

    The prefix is computed once; masked action slots are re-zeroed after every step.
    """
    _, am = batch_masks(batch)
    b, h, k = len(batch["prompt"]), model.cfg.expert.horizon, model.cfg.expert.slot_dim
    dev = next(model.expert.parameters()).device
    keep = am.to(dev)[:, None, :]  # (B, 1, 72)
    x = (torch.randn(b, h, k, generator=generator) if noise is None else noise).to(dev)  # (B, H, 72)
    x = torch.where(keep, x, torch.zeros((), device=dev))
    prefix = model.encode(batch)
    dt = 1.0 / num_steps
    for i in range(num_steps):
        t = torch.full((b,), i * dt, device=dev)
        x = x + dt * model.velocity(prefix, batch, x, t)  # (B, H, 72)
        x = torch.where(keep, x, torch.zeros((), device=dev))
    return x
