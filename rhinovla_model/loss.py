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
Flow time: t = 0.999 * u^(1 / 1.5), u ~ U(0, 1), which is exactly Beta(1.5, 1) * 0.999 (the Beta(a, 1)
CDF is t^a) and can be drawn from a torch.Generator; under this convention its density
(proportional to sqrt(t)) leans toward the clean end. The 0.999 keeps t < 1 so x_t is never noise-free.
The `model` argument is a `rhinovla_model.model.RhinoVLA`, typed as nn.Module: the model imports
this module, so this module never imports the model (masks come from rhinovla_model.masks).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
import torch.nn as nn

from rhinovla_model.config import LossConfig
from rhinovla_model.masks import batch_masks


def sample_time(n: int, cfg: LossConfig, generator: torch.Generator | None = None) -> torch.Tensor:
    """(n,) float32 flow times ~ Beta(time_beta_alpha, 1) * time_scale."""
    u = torch.rand(n, generator=generator)
    return cfg.time_scale * u.pow(1.0 / cfg.time_beta_alpha)


def masked_fm(v: torch.Tensor, target: torch.Tensor, weight: torch.Tensor, eps: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(loss, per-sample numerator (B,), per-sample denominator (B,)); weight (B, H, 72) = m * w."""
    err = (v - target).pow(2) * weight  # (B, H, 72); exactly 0 where weight is 0
    num = err.sum(dim=(1, 2))  # (B,)
    den = weight.sum(dim=(1, 2))  # (B,)
    return num.sum() / (den.sum() + eps), num, den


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
) -> LossOutput:
    z = batch["actions"].float()  # (B, H, 72)
    b = z.shape[0]
    weight = supervision_weight(batch)  # (B, H, 72)
    z = torch.where(weight > 0, z, torch.zeros(()))  # unsupervised slots carry no target at all
    a = torch.randn(z.shape, generator=generator) if noise is None else noise  # (B, H, 72)
    t = sample_time(b, cfg, generator) if t is None else t  # (B,)
    x_t = (1 - t[:, None, None]) * a + t[:, None, None] * z  # (B, H, 72)
    u = z - a  # (B, H, 72)
    dev = next(model.expert.parameters()).device
    x_t, u, weight, t = x_t.to(dev), u.to(dev), weight.to(dev), t.to(dev)
    prefix = model.encode(batch)
    v = model.velocity(prefix, batch, x_t, t)  # (B, H, 72)
    fm, num, den = masked_fm(v, u, weight, cfg.eps)
    total = fm
    fm_base = residual = torch.zeros((), device=dev)
    if cfg.base_weight > 0 or cfg.residual_weight > 0:
        v_base = model.velocity(prefix, batch, x_t, t, adapters=False)  # (B, H, 72)
        fm_base, _, _ = masked_fm(v_base, u, weight, cfg.eps)
        residual, _, _ = masked_fm(v, v_base, weight, cfg.eps)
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
