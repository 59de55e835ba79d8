"""The Action Expert: a small Qwen-style transformer that turns a noisy action chunk into a velocity.

Read top to bottom: RMSNorm, AdaRMS (both take their statistics in fp32 and cast back, so fp16 /
bf16 activations of any magnitude normalize correctly), rotary helpers, the routed instance LoRA linear, the
SwiGLU MLP, attention over [backbone prefix K/V ; own K/V], one layer, the expert.

Tokens (B = batch, H = horizon, D = expert hidden, 72 = slots):
    token 0        state:   W_s s + Z_s m_s          (Z_* zero-initialised: masks start as no-ops)
    tokens 1..H    actions: W_a x_t + Z_a m_a
Each layer: AdaRMS(x; c) -> attention -> x += tanh(g1) * attn;  AdaRMS(x; c) -> MLP -> x += tanh(g2) * mlp,
with AdaRMS(x; c) = RMSNorm(x) * (1 + scale(c)) + shift(c) and (scale, shift, g) = Linear(c), c the
flow-time embedding. The modulation linears start at weight 0 and gate bias `gate_bias_init`
(tanh(1) = 0.76), so at init every block is a plain pre-norm block whose residuals flow.
Expert layer j attends to the prefix K/V of backbone layer (L - n_expert + j) plus the expert's own
K/V (all suffix tokens see each other and every non-padding prefix token). Positions continue the
backbone's (`Prefix.next_pos`); with equal t/h/w components Qwen3-VL's M-RoPE is ordinary RoPE,
so the expert applies 1-D RoPE with the backbone's theta and rotate-half convention.
The instance LoRA sits in gate/up/down of every layer's MLP, hard-routed per sample by
instance_id (adapters stacked (n_slots, ...) and gathered per sample, so different robots share
one batch); attention, norms and the output projection are shared. `merged(instance_id)`
folds one adapter into the MLP weights and returns an adapter-free expert: the deploy graph.
`grad_checkpointing = True` recomputes each layer in backward (training only, non-reentrant).
"""

from __future__ import annotations

import copy
import math

import torch
import torch.nn as nn
import torch.nn.functional as F
from torch.utils.checkpoint import checkpoint

from rhinovla_model.config import ExpertConfig
from rhinovla_model.errors import ModelError


def rms_norm(x: torch.Tensor, eps: float) -> torch.Tensor:
    """x / rms(x) in fp32, whatever x's dtype: (..., D) -> (..., D) float32.

    The statistics must not be taken in 16 bits: in fp16, x.pow(2) overflows to inf for |x| > 256
    (and the sum over D sooner), so rsqrt gives 0 and the norm collapses the activation; bf16 keeps
    the range but loses the mean's precision. Callers cast the result back (as transformers' and
    openpi's RMSNorms do).
    """
    xf = x.float()
    return xf * torch.rsqrt(xf.pow(2).mean(-1, keepdim=True) + eps)


class RMSNorm(nn.Module):
    def __init__(self, dim: int, eps: float):
        super().__init__()
        self.weight = nn.Parameter(torch.ones(dim))
        self.eps = eps

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return rms_norm(x, self.eps).to(x.dtype) * self.weight


class AdaRMS(nn.Module):
    """RMSNorm(x) * (1 + scale) + shift, plus a gate for the tanh-gated residual, all from c."""

    def __init__(self, dim: int, cond_dim: int, eps: float, gated: bool, gate_bias: float):
        super().__init__()
        self.eps, self.gated = eps, gated
        self.mod = nn.Linear(cond_dim, (3 if gated else 2) * dim)
        nn.init.zeros_(self.mod.weight)
        nn.init.zeros_(self.mod.bias)
        if gated:
            with torch.no_grad():
                self.mod.bias[2 * dim :] = gate_bias

    def forward(self, x: torch.Tensor, c: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        m = self.mod(c)[:, None, :]  # (B, 1, 3D)
        if self.gated:
            scale, shift, gate = m.chunk(3, dim=-1)  # (B, 1, D) each
        else:
            (scale, shift), gate = m.chunk(2, dim=-1), None
        y = rms_norm(x, self.eps) * (1 + scale.float()) + shift.float()  # (B, T, D) fp32: modulated before the cast back
        return y.to(x.dtype), None if gate is None else torch.tanh(gate)


def rotate_half(x: torch.Tensor) -> torch.Tensor:
    a, b = x.chunk(2, dim=-1)
    return torch.cat((-b, a), dim=-1)


def rope(positions: torch.Tensor, head_dim: int, theta: float) -> tuple[torch.Tensor, torch.Tensor]:
    """positions (B, T) -> cos, sin (B, 1, T, head_dim), HF's cat(freqs, freqs) layout."""
    inv = 1.0 / (theta ** (torch.arange(0, head_dim, 2, dtype=torch.float32, device=positions.device) / head_dim))
    f = positions.float()[..., None] * inv  # (B, T, hd/2)
    emb = torch.cat((f, f), dim=-1)  # (B, T, hd)
    return emb.cos()[:, None], emb.sin()[:, None]


class InstanceLoRALinear(nn.Module):
    """y = W x + (alpha / r) B[i] A[i] x, with adapter i = slot of the sample's instance_id."""

    def __init__(self, d_in: int, d_out: int, n_slots: int, rank: int, alpha: float):
        super().__init__()
        self.base = nn.Linear(d_in, d_out, bias=False)
        self.scaling = alpha / rank if rank else 0.0
        self.lora_A = nn.Parameter(torch.randn(n_slots, rank, d_in) / math.sqrt(d_in))  # (S, r, in)
        self.lora_B = nn.Parameter(torch.zeros(n_slots, d_out, rank))  # (S, out, r): starts as a no-op

    def forward(self, x: torch.Tensor, slot: torch.Tensor | None) -> torch.Tensor:
        y = self.base(x)  # (B, T, out)
        if slot is None or self.lora_A.shape[0] == 0:
            return y
        a = self.lora_A[slot]  # (B, r, in): one adapter per sample
        b = self.lora_B[slot]  # (B, out, r)
        h = torch.einsum("bti,bri->btr", x, a)  # (B, T, r)
        return y + self.scaling * torch.einsum("btr,bor->bto", h, b)  # (B, T, out)

    @torch.no_grad()
    def merge_(self, slot: int) -> None:
        self.base.weight += self.scaling * self.lora_B[slot] @ self.lora_A[slot]  # (out, in)


class MLP(nn.Module):
    """Qwen SwiGLU: down(silu(gate(x)) * up(x)), each projection with the routed instance LoRA."""

    def __init__(self, cfg: ExpertConfig, n_slots: int):
        super().__init__()
        d, f, r, a = cfg.hidden_size, cfg.intermediate_size, cfg.instance_lora_rank, cfg.instance_lora_alpha
        self.gate_proj = InstanceLoRALinear(d, f, n_slots, r, a)
        self.up_proj = InstanceLoRALinear(d, f, n_slots, r, a)
        self.down_proj = InstanceLoRALinear(f, d, n_slots, r, a)

    def forward(self, x: torch.Tensor, slot: torch.Tensor | None) -> torch.Tensor:
        h = F.silu(self.gate_proj(x, slot)) * self.up_proj(x, slot)  # (B, T, F)
        return self.down_proj(h, slot)  # (B, T, D)


class Attention(nn.Module):
    """Qwen3 attention: Q/K RMSNorm per head, GQA, RoPE; keys = [prefix ; own]."""

    def __init__(self, cfg: ExpertConfig):
        super().__init__()
        d, nh, nkv, hd = cfg.hidden_size, cfg.num_heads, cfg.num_kv_heads, cfg.head_dim
        self.nh, self.nkv, self.hd = nh, nkv, hd
        self.q_proj = nn.Linear(d, nh * hd, bias=False)
        self.k_proj = nn.Linear(d, nkv * hd, bias=False)
        self.v_proj = nn.Linear(d, nkv * hd, bias=False)
        self.o_proj = nn.Linear(nh * hd, d, bias=False)
        self.q_norm = RMSNorm(hd, cfg.rms_norm_eps)
        self.k_norm = RMSNorm(hd, cfg.rms_norm_eps)

    def forward(self, x, cos, sin, prefix_k, prefix_v, mask) -> torch.Tensor:
        b, t, _ = x.shape
        q = self.q_norm(self.q_proj(x).view(b, t, self.nh, self.hd)).transpose(1, 2)  # (B, nh, T, hd)
        k = self.k_norm(self.k_proj(x).view(b, t, self.nkv, self.hd)).transpose(1, 2)  # (B, nkv, T, hd)
        v = self.v_proj(x).view(b, t, self.nkv, self.hd).transpose(1, 2)  # (B, nkv, T, hd)
        q, k = q * cos + rotate_half(q) * sin, k * cos + rotate_half(k) * sin
        k = torch.cat([prefix_k.to(k.dtype), k], dim=2)  # (B, nkv, Lp + T, hd)
        v = torch.cat([prefix_v.to(v.dtype), v], dim=2)  # (B, nkv, Lp + T, hd)
        o = F.scaled_dot_product_attention(q, k, v, attn_mask=mask, enable_gqa=True)  # (B, nh, T, hd)
        return self.o_proj(o.transpose(1, 2).reshape(b, t, self.nh * self.hd))  # (B, T, D)


class ExpertLayer(nn.Module):
    def __init__(self, cfg: ExpertConfig, n_slots: int):
        super().__init__()
        d = cfg.hidden_size
        self.attn_norm = AdaRMS(d, d, cfg.rms_norm_eps, gated=True, gate_bias=cfg.gate_bias_init)
        self.attn = Attention(cfg)
        self.mlp_norm = AdaRMS(d, d, cfg.rms_norm_eps, gated=True, gate_bias=cfg.gate_bias_init)
        self.mlp = MLP(cfg, n_slots)

    def forward(self, x, c, cos, sin, prefix_k, prefix_v, mask, slot) -> torch.Tensor:
        h, g = self.attn_norm(x, c)  # (B, T, D), (B, 1, D)
        x = x + g * self.attn(h, cos, sin, prefix_k, prefix_v, mask)  # (B, T, D)
        h, g = self.mlp_norm(x, c)
        return x + g * self.mlp(h, slot)  # (B, T, D)


def time_embedding(t: torch.Tensor, dim: int, min_period: float = 4e-3, max_period: float = 4.0) -> torch.Tensor:
    """t (B,) in [0, 1] -> (B, dim) sin/cos features with periods from min_period to max_period."""
    frac = torch.linspace(0.0, 1.0, dim // 2, dtype=torch.float32, device=t.device)
    period = min_period * (max_period / min_period) ** frac  # (dim/2,)
    ang = 2 * math.pi * t.float()[:, None] / period  # (B, dim/2)
    return torch.cat([ang.sin(), ang.cos()], dim=-1)


class ActionExpert(nn.Module):
    def __init__(self, cfg: ExpertConfig, instance_ids: tuple[int, ...], rope_theta: float):
        super().__init__()
        self.cfg, self.rope_theta = cfg, rope_theta
        self.instance_ids = tuple(int(i) for i in instance_ids)
        self.merged_instance: int | None = None
        self.grad_checkpointing = False
        d, k = cfg.hidden_size, cfg.slot_dim
        self.state_in = nn.Linear(k, d)
        self.state_mask_in = nn.Linear(k, d)
        self.action_in = nn.Linear(k, d)
        self.action_mask_in = nn.Linear(k, d)
        for zero in (self.state_mask_in, self.action_mask_in):
            nn.init.zeros_(zero.weight)
            nn.init.zeros_(zero.bias)
        self.time_mlp = nn.Sequential(nn.Linear(d, d), nn.SiLU(), nn.Linear(d, d), nn.SiLU())
        self.layers = nn.ModuleList(ExpertLayer(cfg, len(self.instance_ids)) for _ in range(cfg.num_layers))
        self.final_norm = AdaRMS(d, d, cfg.rms_norm_eps, gated=False, gate_bias=0.0)
        self.out = nn.Linear(d, k)
        self.register_buffer("_slot_of", self._slot_table(), persistent=False)

    def _slot_table(self) -> torch.Tensor:
        n = max(self.instance_ids, default=-1) + 1
        table = torch.full((max(n, 1),), -1, dtype=torch.long)
        for s, iid in enumerate(self.instance_ids):
            table[iid] = s
        return table

    def slots(self, instance_id: torch.Tensor) -> torch.Tensor:
        """(B,) instance ids -> (B,) adapter slots; refuses ids without an adapter."""
        iid = instance_id.long()
        ok = (iid >= 0) & (iid < len(self._slot_of))
        slot = torch.where(ok, self._slot_of.to(iid.device)[iid.clamp(0, len(self._slot_of) - 1)], -1)
        if (slot < 0).any():
            bad = sorted({int(i) for i in iid[slot < 0].tolist()})
            raise ModelError(
                f"instance_id {bad} has no adapter slot in this expert (slots exist for instance ids "
                f"{list(self.instance_ids)}; rule: every robot is routed to its own instance LoRA, add its id at pre-training)"
            )
        return slot

    def forward(
        self,
        prefix_k: list[torch.Tensor],
        prefix_v: list[torch.Tensor],
        prefix_mask: torch.Tensor,
        next_pos: torch.Tensor,
        x_t: torch.Tensor,
        t: torch.Tensor,
        state: torch.Tensor,
        state_mask: torch.Tensor,
        action_mask: torch.Tensor,
        instance_id: torch.Tensor | None,
    ) -> torch.Tensor:
        """Velocity (B, H, 72); masked action slots exactly 0. instance_id None = adapters off (base)."""
        b, h, k = x_t.shape
        assert k == self.cfg.slot_dim, f"x_t has {k} slots, expected {self.cfg.slot_dim}"
        assert len(prefix_k) == len(self.layers), f"{len(prefix_k)} prefix layers for {len(self.layers)} expert layers"
        if self.merged_instance is not None and instance_id is not None and (instance_id != self.merged_instance).any():
            raise ModelError(f"this expert has instance {self.merged_instance}'s adapter merged in; got instance_id {instance_id.tolist()}")
        slot = None if instance_id is None or self.merged_instance is not None else self.slots(instance_id)
        zero = torch.zeros((), dtype=x_t.dtype, device=x_t.device)
        sm, am = state_mask.to(x_t.dtype), action_mask.to(x_t.dtype)  # (B, 72)
        state = torch.where(state_mask.bool(), state.to(x_t.dtype), zero)  # masked values never enter (not even NaN)
        x_in = torch.where(action_mask.bool()[:, None, :], x_t, zero)  # (B, H, 72)
        s_tok = self.state_in(state) + self.state_mask_in(sm)  # (B, D)
        a_tok = self.action_in(x_in) + self.action_mask_in(am)[:, None]  # (B, H, D)
        x = torch.cat([s_tok[:, None], a_tok], dim=1)  # (B, 1 + H, D)
        c = self.time_mlp(time_embedding(t, self.cfg.hidden_size).to(x.dtype))  # (B, D)
        pos = next_pos[:, None] + torch.arange(1 + h, device=x.device)  # (B, 1 + H)
        cos, sin = rope(pos, self.cfg.head_dim, self.rope_theta)  # (B, 1, 1 + H, hd)
        cos, sin = cos.to(x.dtype), sin.to(x.dtype)
        own = torch.ones(b, 1 + h, dtype=torch.bool, device=x.device)
        mask = torch.cat([prefix_mask.bool(), own], dim=1)[:, None, None, :]  # (B, 1, 1, Lp + 1 + H)
        recompute = self.grad_checkpointing and self.training and torch.is_grad_enabled()
        for layer, pk, pv in zip(self.layers, prefix_k, prefix_v, strict=True):
            if recompute:
                x = checkpoint(layer, x, c, cos, sin, pk, pv, mask, slot, use_reentrant=False)  # (B, 1 + H, D)
            else:
                x = layer(x, c, cos, sin, pk, pv, mask, slot)  # (B, 1 + H, D)
        y, _ = self.final_norm(x, c)
        v = self.out(y[:, 1:])  # (B, H, 72)
        return torch.where(action_mask.bool()[:, None, :], v, torch.zeros((), dtype=v.dtype, device=v.device))

    @torch.no_grad()
    def merged(self, instance_id: int) -> ActionExpert:
        """A copy with instance `instance_id`'s adapter folded into gate/up/down; no adapters left."""
        slot = int(self.slots(torch.tensor([instance_id]))[0])
        out = copy.deepcopy(self)
        for layer in out.layers:
            for proj in (layer.mlp.gate_proj, layer.mlp.up_proj, layer.mlp.down_proj):
                proj.merge_(slot)
                proj.lora_A = nn.Parameter(proj.lora_A[:0].clone())
                proj.lora_B = nn.Parameter(proj.lora_B[:0].clone())
        out.merged_instance = int(instance_id)
        return out

    def adapter_parameters(self) -> list[nn.Parameter]:
        return [p for n, p in self.named_parameters() if "lora_" in n]

    def base_parameters(self) -> list[nn.Parameter]:
        return [p for n, p in self.named_parameters() if "lora_" not in n]
