"""W8A16 weight-only quantization: INT8 weights with one scale per output channel, 16-bit activations.

    quantize_(model, W8A16Config())                                   # every nn.Linear, in place
    quantize_(model, W8A16Config(), filter_fn=lambda name, m: name.startswith("expert."))

Registry style (as torchao's `quantize_`): the config's type selects its handler
(`@register_quantize_handler(W8A16Config)`), the handler turns one nn.Linear into its quantized
replacement; no if/else over config kinds.

W8A16Linear keeps `qweight` (N, K) int8 and `scales` (N,) and never materialises a 16-bit weight
on the fused path: on CPU it calls `torch._weight_int8pack_mm(x_bf16 (M, K), qweight, scales_bf16)`,
which dequantizes inside the GEMM. `reference=True` (or a torch without that kernel) takes the
reference path: dequantize `qweight * scales` to the activation dtype and run a plain matmul; the
tests check fused == reference within bf16 tolerance.
Quantization: symmetric per output channel, scale = max|W[n, :]| / 127, q = round(W / scale) in [-127, 127];
the weight error is at most scale / 2 per element.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from rhinovla_deploy.errors import DeployError

HAS_INT8PACK_MM = hasattr(torch, "_weight_int8pack_mm")
K_ALIGN = 16  # _weight_int8pack_mm crashes (SIGSEGV, torch 2.11 CPU) unless K % 16 == 0: K is zero-padded


@dataclass(frozen=True)
class W8A16Config:
    """act_dtype: activation dtype of the fused GEMM (bf16 on CPU: what _weight_int8pack_mm takes);
    reference: use the dequantize-then-matmul path (testing, or no fused kernel)."""

    act_dtype: torch.dtype = torch.bfloat16
    reference: bool = False


_HANDLERS: dict[type, Callable[[nn.Module, object], nn.Module]] = {}


def register_quantize_handler(config_type: type):
    def deco(fn):
        _HANDLERS[config_type] = fn
        return fn

    return deco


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


@register_quantize_handler(W8A16Config)
def _w8a16(module: nn.Module, config: W8A16Config) -> nn.Module:
    return W8A16Linear.from_linear(module, config)


def quantize_(model: nn.Module, config, filter_fn: Callable[[str, nn.Module], bool] | None = None) -> nn.Module:
    """Replace, in place, every nn.Linear of `model` (that `filter_fn(name, module)` accepts) by the
    handler registered for type(config). Returns the model."""
    handler = _HANDLERS.get(type(config))
    if handler is None:
        raise DeployError(f"no quantization handler for {type(config).__name__}; registered: "
                          f"{', '.join(t.__name__ for t in _HANDLERS)}")
    targets = [(n, m) for n, m in model.named_modules() if isinstance(m, nn.Linear) and (filter_fn is None or filter_fn(n, m))]
    for name, mod in targets:
        parent_name, _, leaf = name.rpartition(".")
        parent = model.get_submodule(parent_name) if parent_name else model
        setattr(parent, leaf, handler(mod, config))
    return model


def weight_bytes(model: nn.Module) -> dict[str, int]:
    """Bytes of the GEMM weights: float Linear weights at 2 bytes (their 16-bit deploy size) and
    W8A16 layers at 1 byte + 2 bytes per scale. Biases and non-GEMM parameters are left out."""
    fp16, int8 = 0, 0
    for m in model.modules():
        if isinstance(m, nn.Linear):
            fp16 += m.weight.numel() * 2
        elif isinstance(m, W8A16Linear):
            int8 += m.qweight.numel() + m.scales.numel() * 2
    return {"fp16_linear_bytes": fp16, "w8a16_linear_bytes": int8, "total": fp16 + int8}
