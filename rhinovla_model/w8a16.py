"""The W8A16 layer the deployed model runs with: INT8 weights, one scale per output channel, 16-bit activations.

W8A16Linear keeps `qweight` (N, K) int8 and `scales` (N,) in memory (never a whole float weight) and picks
its kernel by the shape of the call, from a registry (`KERNELS`, `choose_kernel`):
    gemv       `torch._weight_int8pack_mm`: the int8 weight is streamed and dequantized inside the GEMM.
               A weight-streaming kernel whose time grows ~linearly with M: it wins while the call reads
               more weight bytes than it computes (M <= gemv_max_rows, decode-sized: the expert's 31
               tokens) and the weight is large enough that its bytes matter (K * N >= gemv_min_weight;
               below that the call is dispatch-bound and the extra casts would cost more than they save).
               CPU (`gemv`): bf16 activations, its fast path; CUDA (`gemv_fp32`): the in-tree CUDA kernel,
               which takes fp32 activations.
    tiles      prefill-sized calls (M > gemv_max_rows) and small weights: the weight is dequantized
               `tile_elems` elements at a time (whole output channels: q[n0:n1] * scales[n0:n1], in the
               activation dtype) and each tile's GEMM runs at once, so at most one tile of float weight
               exists, it stays in cache, and the GEMM runs at the dense rate of the activation dtype
               (fp32 on a CPU without VNNI: int8-activation GEMMs there are slower than fp32, see
               bench/results/w8a16_e2e.md). The same code on CUDA (cuBLAS per tile).
    reference  `reference=True` (tests, or a torch without `_weight_int8pack_mm`): the whole weight
               dequantized, one matmul.
Quantization: symmetric per output channel, scale = max|W[n, :]| / 127, q = round(W / scale) in [-127, 127];
the weight error is at most scale / 2 per element. Turning a model's layers into these is
`rhinovla_deploy.quant.quantize_` (the deploy step); running them is the model's business, so a
policy can load a quantized artifact without the deploy package. The CUDA path has not run on a GPU
here; its kernels' outputs are tested equal to the reference on CPU (tests/rhinovla_deploy/test_w8a16_quant.py).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn

HAS_INT8PACK_MM = hasattr(torch, "_weight_int8pack_mm")
K_ALIGN = 16  # _weight_int8pack_mm crashes (SIGSEGV, torch 2.11 CPU) unless K % 16 == 0: K is zero-padded


@dataclass(frozen=True)
class W8A16Config:
    """act_dtype: activation dtype of the CPU gemv kernel (bf16: what _weight_int8pack_mm runs fast);
    reference: the dequantize-then-matmul path (testing); gemv_max_rows / gemv_min_weight: where the
    gemv kernel is chosen (see the module docstring; from bench/results/w8a16.md: the fused kernel wins
    up to M = 32 and loses from M = 64 on); tile_elems: float weight elements per tile of the tiles kernel."""

    act_dtype: torch.dtype = torch.bfloat16
    reference: bool = False
    gemv_max_rows: int = 32
    gemv_min_weight: int = 1 << 16
    tile_elems: int = 1 << 20

    def to_dict(self) -> dict:
        return {**asdict(self), "act_dtype": str(self.act_dtype).removeprefix("torch.")}


def quantize_per_channel(w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(N, K) float -> (qweight (N, K) int8, scales (N,) float32); all-zero rows get scale 1."""
    w = w.detach().float()
    amax = w.abs().amax(dim=1)  # (N,)
    scales = torch.where(amax > 0, amax / 127.0, torch.ones_like(amax))
    q = torch.round(w / scales[:, None]).clamp_(-127, 127).to(torch.int8)
    return q, scales


KERNELS: dict[str, Callable[[W8A16Linear, torch.Tensor], torch.Tensor]] = {}
GEMV = {"cpu": "gemv", "cuda": "gemv_fp32"}  # the fused int8 GEMM of each device (the CUDA one takes fp32 activations)


def register_kernel(name: str):
    def deco(fn):
        KERNELS[name] = fn
        return fn

    return deco


def choose_kernel(device_type: str, m: int, k: int, n: int, config: W8A16Config) -> str:
    """The kernel for an (M, K) x (K, N) call on `device_type` (cpu | cuda | ...)."""
    if config.reference:
        return "reference"
    if HAS_INT8PACK_MM and device_type in GEMV and m <= config.gemv_max_rows and k * n >= config.gemv_min_weight:
        return GEMV[device_type]
    return "tiles"


class W8A16Linear(nn.Module):
    def __init__(self, qweight: torch.Tensor, scales: torch.Tensor, bias: torch.Tensor | None, config: W8A16Config):
        super().__init__()
        self.out_features, self.in_features = qweight.shape
        self.config = config
        pad = -self.in_features % K_ALIGN
        # (N, K + pad) int8; the zero columns meet zero-padded activations, so they add exactly 0
        self.register_buffer("qweight", F.pad(qweight, (0, pad)).contiguous())
        self.register_buffer("scales", scales.float().contiguous())  # (N,) fp32
        self.register_buffer("_scales_act", scales.to(config.act_dtype).contiguous(), persistent=False)  # (N,) the CPU gemv's
        self.register_buffer("_scales_col", scales.float()[:, None].contiguous(), persistent=False)  # (N, 1) the tiles'
        self.bias = None if bias is None else nn.Parameter(bias.detach().clone(), requires_grad=False)
        self._plan: dict[tuple[str, bool], str] = {}  # (device, M <= gemv_max_rows) -> kernel: decided once per layer

    @classmethod
    def from_linear(cls, lin: nn.Linear, config: W8A16Config) -> W8A16Linear:
        q, s = quantize_per_channel(lin.weight)
        return cls(q, s, lin.bias, config)

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)
        self._scales_act = self.scales.to(self.config.act_dtype)  # derived from the loaded scales
        self._scales_col = self.scales.float()[:, None].contiguous()

    def dequantize(self) -> torch.Tensor:
        """(N, K) float32: the weight this layer computes with (the reference path; tests)."""
        return self.qweight[:, : self.in_features].float() * self.scales[:, None]

    def kernel_for(self, m: int) -> str:
        """The kernel a call with M rows (tokens) runs (choose_kernel)."""
        return choose_kernel(self.qweight.device.type, m, self.in_features, self.out_features, self.config)

    @property
    def fused(self) -> bool:
        """Whether a decode-sized call (M = 1) runs the fused int8 GEMM."""
        return self.kernel_for(1) in GEMV.values()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        small = x.numel() <= self.config.gemv_max_rows * self.in_features  # M <= gemv_max_rows
        key = (self.qweight.device.type, small)
        if key not in self._plan:  # choose_kernel depends on M only through `small`
            self._plan[key] = self.kernel_for(x.numel() // self.in_features)
        return KERNELS[self._plan[key]](self, x)

    def extra_repr(self) -> str:
        c = self.config
        return (f"in_features={self.in_features}, out_features={self.out_features}, kernels: gemv for M <= {c.gemv_max_rows}"
                f"{'' if self.fused else ' (not for this weight / device)'}, tiles otherwise")


def _int8pack(layer: W8A16Linear, x: torch.Tensor, act: torch.dtype, scales: torch.Tensor) -> torch.Tensor:
    shape, k_pad = x.shape, layer.qweight.shape[1]
    a = x.reshape(-1, layer.in_features).to(act)  # (M, K)
    if k_pad != layer.in_features:
        a = F.pad(a, (0, k_pad - layer.in_features))
    y = torch._weight_int8pack_mm(a.contiguous(), layer.qweight, scales)  # (M, N), dequantized inside the GEMM
    y = y.to(x.dtype).reshape(*shape[:-1], layer.out_features)
    return y if layer.bias is None else y + layer.bias.to(y.dtype)


@register_kernel("gemv")
def _gemv(layer: W8A16Linear, x: torch.Tensor) -> torch.Tensor:
    """CPU: 16-bit activations (config.act_dtype) and scales, its vectorised path."""
    return _int8pack(layer, x, layer.config.act_dtype, layer._scales_act)


@register_kernel("gemv_fp32")
def _gemv_fp32(layer: W8A16Linear, x: torch.Tensor) -> torch.Tensor:
    """CUDA: the in-tree kernel takes fp32 activations and fp32 scales (runs on CPU too, slowly: the tests)."""
    return _int8pack(layer, x, torch.float32, layer.scales)


SCRATCH_MIN_BYTES = 1 << 17  # glibc's default mmap threshold (128 KiB): larger blocks are fresh pages every call
_SCRATCH = threading.local()  # per thread: {(device, dtype): 1-D float workspace of at most tile_elems elements}


def _scratch(numel: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """A reused 1-D workspace of >= numel elements (one per thread, device and dtype, shared by every layer).
    Why: a fresh tile of >= 128 KiB is an allocation glibc serves with fresh mmap pages, so every call paid
    its page faults (probe, 1 thread, loaded machine: M=1, 512 -> 1536 took 43 ms with a fresh tile, 2.2 ms
    with the workspace); the workspace's pages are faulted once. It is transient float weight: at most one
    tile (tile_elems elements, 4 MiB fp32 by default) per thread and dtype, whatever the model's size."""
    pool = _SCRATCH.__dict__.setdefault("pool", {})
    key = (device, dtype)
    buf = pool.get(key)
    if buf is None or buf.numel() < numel:
        buf = pool[key] = torch.empty(numel, dtype=dtype, device=device)
    return buf


@register_kernel("tiles")
def _tiles(layer: W8A16Linear, x: torch.Tensor) -> torch.Tensor:
    """Dequantize at most tile_elems weight elements at a time (tiles of >= SCRATCH_MIN_BYTES into a reused
    per-thread workspace, _scratch: bounded by tile_elems, not by the model) and run each tile's GEMM at the activation dtype's
    dense rate. Under autograd each tile gets its own tensor (the workspace would be overwritten while saved)."""
    k, n = layer.in_features, layer.out_features
    q = layer.qweight if layer.qweight.shape[1] == k else layer.qweight[:, :k]  # (N, K) int8 (a view when padded)
    s, b = layer._scales_col, layer.bias  # (N, 1) fp32, (N,)
    if x.dtype != torch.float32:
        s, b = s.to(x.dtype), None if b is None else b.to(x.dtype)
    rows = min(n, max(1, layer.config.tile_elems // k))  # output channels per tile
    # the workspace pays where a fresh tile would be mmap-served (large tiles); small tiles come from the heap faster
    reuse = rows * k * x.element_size() >= SCRATCH_MIN_BYTES and not (torch.is_grad_enabled() and x.requires_grad)
    buf = _scratch(rows * k, x.dtype, x.device) if reuse else None

    def tile(i: int) -> torch.Tensor:  # (rows_i, K) float: q[i:i+rows] * s[i:i+rows]
        qi, si = q[i : i + rows], s[i : i + rows]
        return torch.mul(qi, si, out=buf[: qi.shape[0] * k].view(qi.shape[0], k)) if reuse else qi * si

    if rows >= n:  # one tile, the whole (small) weight: the dequantizing multiply, then the GEMM with its bias
        return F.linear(x, tile(0), b)
    outs = [F.linear(x, tile(i), None if b is None else b[i : i + rows]) for i in range(0, n, rows)]
    return torch.cat(outs, dim=-1)  # (..., N)


@register_kernel("reference")
def _reference(layer: W8A16Linear, x: torch.Tensor) -> torch.Tensor:
    a = x.to(layer.config.act_dtype)
    w = layer.qweight[:, : layer.in_features].to(a.dtype) * layer.scales.to(a.dtype)[:, None]  # materialised weight
    y = (a @ w.t()).to(x.dtype)
    return y if layer.bias is None else y + layer.bias.to(y.dtype)
