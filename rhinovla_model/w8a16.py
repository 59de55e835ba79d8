"""The W8A16 layer the deployed model runs with: INT8 weights, one scale per output channel, 16-bit activations.

W8A16Linear keeps `qweight` (N, K) int8 and `scales` (N,) and never materialises a 16-bit weight
on the fused path: on CPU it calls `torch._weight_int8pack_mm(x_bf16 (M, K), qweight, scales_bf16)`,
which dequantizes inside the GEMM. `reference=True` (or a torch without that kernel) takes the
reference path: dequantize `qweight * scales` to the activation dtype and run a plain matmul.
Quantization: symmetric per output channel, scale = max|W[n, :]| / 127, q = round(W / scale) in [-127, 127];
the weight error is at most scale / 2 per element. Turning a model's layers into these is
`rhinovla_deploy.quant.quantize_` (the deploy step); running them is the model's business, so a
policy can load a quantized artifact without the deploy package.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

HAS_INT8PACK_MM = hasattr(torch, "_weight_int8pack_mm")
K_ALIGN = 16  # _weight_int8pack_mm crashes (SIGSEGV, torch 2.11 CPU) unless K % 16 == 0: K is zero-padded


@dataclass(frozen=True)
class W8A16Config:
    """act_dtype: activation dtype of the fused GEMM (bf16 on CPU: what _weight_int8pack_mm takes);
    reference: use the dequantize-then-matmul path (testing, or no fused kernel)."""

    act_dtype: torch.dtype = torch.bfloat16
    reference: bool = False


def quantize_per_channel(w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(N, K) float -> (qweight (N, K) int8, scales (N,) float32); all-zero rows get scale 1."""
    w = w.detach().float()
    amax = w.abs().amax(dim=1)  # (N,)
    scales = torch.where(amax > 0, amax / 127.0, torch.ones_like(amax))
    q = torch.round(w / scales[:, None]).clamp_(-127, 127).to(torch.int8)
    return q, scales


class W8A16Linear(nn.Module):
    def __init__(self, qweight: torch.Tensor, scales: torch.Tensor, bias: torch.Tensor | None, config: W8A16Config):
        super().__init__()
        self.out_features, self.in_features = qweight.shape
        self.config = config
        pad = -self.in_features % K_ALIGN
        # (N, K + pad) int8; the zero columns meet zero-padded activations, so they add exactly 0
        self.register_buffer("qweight", F.pad(qweight, (0, pad)).contiguous())
        self.register_buffer("scales", scales.to(config.act_dtype).contiguous())  # (N,)
        self.bias = None if bias is None else nn.Parameter(bias.detach().clone(), requires_grad=False)

    @classmethod
    def from_linear(cls, lin: nn.Linear, config: W8A16Config) -> W8A16Linear:
        q, s = quantize_per_channel(lin.weight)
        return cls(q, s, lin.bias, config)

    def dequantize(self) -> torch.Tensor:
        """(N, K) float32: the weight this layer computes with."""
        return self.qweight[:, : self.in_features].float() * self.scales.float()[:, None]

    @property
    def fused(self) -> bool:
        return HAS_INT8PACK_MM and not self.config.reference and self.qweight.device.type == "cpu"

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        shape = x.shape
        a = x.reshape(-1, self.in_features).to(self.config.act_dtype)  # (M, K) 16-bit activations
        if self.fused:
            if self.qweight.shape[1] != self.in_features:
                a = F.pad(a, (0, self.qweight.shape[1] - self.in_features))
            y = torch._weight_int8pack_mm(a.contiguous(), self.qweight, self.scales)  # (M, N), dequant inside the GEMM
        else:
            w = self.qweight[:, : self.in_features].to(a.dtype) * self.scales[:, None]  # reference: materialised weight
            y = a @ w.t()
        y = y.to(x.dtype).reshape(*shape[:-1], self.out_features)
        return y if self.bias is None else y + self.bias.to(y.dtype)

    def extra_repr(self) -> str:
        return f"in_features={self.in_features}, out_features={self.out_features}, fused={self.fused}"
