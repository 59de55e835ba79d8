"""Software stacks: how one traced operator costs time on a device, for each way of running the graph.

    cost = STACKS["eager"].cost(op, hw, opts)          # OpCost(host_s, compute_s, memory_s, launch_s, kernels)
    STACKS["vendor"].fields                            # the numbers a hardware profile gives this stack

Registry style (as quant.py): a `StackConfig` per stack names its fields and its handler; the emulator
never branches on stack names.
    eager     PyTorch eager: every torch call pays host dispatch (op_us: Python + dispatcher, calibrated
              on a plain-PyTorch block); every kernel runs unfused (elementwise ops, dtype casts, copies,
              the ops inside a norm one by one); attention is SDPA; GEMM, conv, SDPA and elementwise
              rates are shape-dependent curves. On a CPU host dispatch and kernels run in series; on an
              accelerator kernels queue behind the host (the emulator's two clocks).
    compiled  a compiled graph (torch.compile / CUDA graphs): elementwise ops, norms and casts fused into
              their neighbours, sibling GEMMs merged, flash attention; one launch per transformer block
              (`launch_us`), no per-op host dispatch.
    vendor    a vendor runtime (the R1 toolchain, TensorRT): one kernel per op with `launch_us` each, no
              per-op host dispatch; the `compile` optimization fuses as `compiled` does, kernel by kernel.
Kernel cost (seconds), shared by the stacks:
    GEMM      compute = flops / (peak * e_max * M/(M + rows_half) * W/(W + weight_half))  (W = K*N)
              memory  = (weights + activations that leave the chip) / bandwidth
              t = max(compute, memory) + overlap_loss * min(compute, memory)
    W8A16     weights 1 byte + a 16-bit scale per output channel; compute on the stack's W8A16 curve
              (its own e_max / rows_half / weight_half: the int8 path's efficiency by shape), or the
              dequantization W * ceil(M / dequant_rows) / dequant_rate when that is longer (the fused kernel
              dequantizes one tile while the MACs run on the previous one); unfused (no compile on a
              non-eager stack), a dequant kernel writes a 16-bit weight copy the GEMM reads back.
    conv      a GEMM of the same M, K, N at conv_efficiency x its efficiency
    attention flops / (peak * attention_efficiency * Sq/(Sq + attention_rows_half) * hd^2/(hd^2 + attention_hd_half^2))
    kernels   elements / class rate (simple, transcendental, copy, norm) or bytes / bandwidth (eager);
              memory only on vendor / compiled (fused away when the intermediate fits on chip)
Bandwidth: cache_gbs for data that fits cache_mib (cache_gbs 0: DRAM), else dram_gbs * memory_efficiency.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from rhinovla_deploy.hardware import STACK_KINDS, Hardware, Stack

if TYPE_CHECKING:  # annotations only: the tracer imports torch, which `rhinovla-deploy --help` must not
    from rhinovla_deploy.trace import Op

MIB = 1024 * 1024


@dataclass
class OpCost:
    op: Op
    compute_s: float
    memory_s: float
    launch_s: float
    kernels: int
    host_s: float = 0.0
    overlap_loss: float = 0.0

    @property
    def kernel_s(self) -> float:
        """Device time of one copy of the op (launch included)."""
        return max(self.compute_s, self.memory_s) + self.overlap_loss * min(self.compute_s, self.memory_s) + self.launch_s

    @property
    def time_s(self) -> float:
        """Time of the op in series (host dispatch then kernel), x its repeats."""
        return self.op.repeat * (self.host_s + self.kernel_s)

    @property
    def bound(self) -> str:
        over = self.launch_s + self.host_s
        if over >= max(self.compute_s, self.memory_s):
            return "overhead"
        return "compute" if self.compute_s >= self.memory_s else "memory"


def curve(e_max: float, rows_half: float, weight_half: float, rows: float, weight_elems: float) -> float:
    e = e_max
    if rows_half > 0:
        e *= rows / (rows + rows_half)
    if weight_half > 0:
        e *= weight_elems / (weight_elems + weight_half)
    return e


def gemm_efficiency(st: Stack, rows: float, weight_elems: float) -> float:
    return curve(st.gemm_efficiency_max, st.gemm_rows_half, st.gemm_weight_half, rows, weight_elems)


def attention_efficiency(st: Stack, rows: float, head_dim: float) -> float:
    """Sq/(Sq + rows_half) x hd^2/(hd^2 + hd_half^2): short heads leave the SIMD lanes of the QK^T / PV tiles idle."""
    return curve(st.attention_efficiency, st.attention_rows_half, st.attention_hd_half ** 2, rows, head_dim ** 2)


def bandwidth(hw: Hardware, nbytes: float) -> float:
    """bytes/s for a stream of `nbytes`: the cache rate when it fits (and one is given), else DRAM."""
    if hw.cache_gbs > 0 and nbytes <= hw.cache_mib * MIB:
        return hw.cache_gbs * 1e9
    return hw.dram_gbs * 1e9 * hw.memory_efficiency


def gemm_cost(op: Op, hw: Hardware, st: Stack, *, w8: bool, fused: bool, on_chip: bool, weights_resident: bool,
              weight_bytes_per_elem: int) -> tuple[float, float, int]:
    """(compute_s, memory_s, kernels) of a GEMM / matmul / conv."""
    peak = hw.fp16_tflops * 1e12
    w_elems = op.weight_elems
    kn = op.k * op.n
    if op.kind == "conv":
        eff = gemm_efficiency(st, op.m, kn) * (st.conv_efficiency if st.has("conv_efficiency") else 1.0)
    elif w8 and w_elems:
        eff = curve(st.w8a16_efficiency_max, st.w8a16_rows_half, st.w8a16_weight_half, op.m, kn)
    else:
        eff = gemm_efficiency(st, op.m, kn)
    compute = op.flops / (peak * eff)
    act = 0 if on_chip else op.in_bytes + op.out_bytes
    kernels = 1
    if w8 and w_elems:
        wbytes = w_elems * 1 + op.n * 2  # int8 + a 16-bit scale per output channel
        if st.dequant_gelems > 0:  # once per weight tile per row tile, overlapped with the MACs of the previous tile
            compute = max(compute, w_elems * math.ceil(op.m / st.dequant_rows) / (st.dequant_gelems * 1e9))
        if not fused:  # dequant kernel: read int8, write 16-bit, the GEMM reads the 16-bit copy again
            wbytes = w_elems * (1 + 2 + 2) + op.n * 2
            kernels = 2
    else:
        wbytes = w_elems * weight_bytes_per_elem
    wbw = bandwidth(hw, 0 if weights_resident else math.inf)
    return compute, wbytes / wbw + act / bandwidth(hw, act), kernels


def attention_cost(op: Op, hw: Hardware, st: Stack, *, flash: bool, on_chip: bool) -> tuple[float, float, int]:
    peak = hw.fp16_tflops * 1e12
    compute = op.flops / (peak * attention_efficiency(st, op.m, op.k))
    act = 0 if on_chip else op.in_bytes + op.out_bytes
    if flash:  # flash-style tiling: scores never leave the chip, one kernel
        return compute, act / bandwidth(hw, act), 1
    scores = op.batch * op.heads * op.m * op.s_k * op.elem_bytes
    # QK^T writes scores, softmax reads + writes them, PV reads them: 4 passes, 3 kernels
    return compute, (act + 4 * scores) / bandwidth(hw, act + 4 * scores), 3


@dataclass(frozen=True)
class StackConfig:
    name: str
    fields: tuple[str, ...]
    cost: Callable[[Op, Hardware, Stack, tuple[str, ...], dict], OpCost]
    host_dispatch: bool  # pays op_us per torch call (the emulator runs a host clock)
    default_optimizations: tuple[str, ...]
    allowed: tuple[str, ...]  # optimizations that mean something on this stack


def _eager(op: Op, hw: Hardware, st: Stack, opts: tuple[str, ...], ctx: dict) -> OpCost:
    host = op.calls * st.op_us * 1e-6
    launch = st.launch_us * 1e-6
    if op.kind == "host" or op.kind == "norm":  # a norm module's work is its inner ops, each dispatched on its own
        return OpCost(op, 0.0, 0.0, 0.0, 0, host)
    if op.kind in ("gemm", "conv"):
        c, m, k = gemm_cost(op, hw, st, w8="w8a16" in opts, fused=True, on_chip=False,
                            weights_resident=ctx["resident"].get(op.stage, False), weight_bytes_per_elem=ctx["wbytes"])
        return OpCost(op, c, m, k * launch, k, host, st.gemm_overlap_loss)
    if op.kind == "attention":
        c, m, k = attention_cost(op, hw, st, flash=True, on_chip=False)
        return OpCost(op, c, m, launch, 1, host)
    rate = {"transcendental": st.transcendental_gelems, "copy": st.copy_gelems, "norm": st.norm_gelems}.get(op.op_class, st.simple_gelems)
    nbytes = op.in_bytes + op.out_bytes + op.weight_elems * ctx["wbytes"]
    return OpCost(op, op.out_elems / (rate * 1e9), nbytes / bandwidth(hw, nbytes), launch, 1, host)


def _fused_cost(op: Op, hw: Hardware, st: Stack, opts: tuple[str, ...], ctx: dict, *, fused: bool, per_kernel_launch: bool) -> OpCost:
    launch = st.launch_us * 1e-6 if per_kernel_launch else 0.0
    spad = hw.cache_mib * MIB
    on_chip = fused and op.in_bytes + op.out_bytes <= spad
    if op.kind == "host" or (op.in_norm and op.kind != "norm"):  # host glue; a norm's inner ops are the norm op
        return OpCost(op, 0.0, 0.0, 0.0, 0)
    if op.kind in ("gemm", "conv"):
        c, m, k = gemm_cost(op, hw, st, w8="w8a16" in opts, fused=fused, on_chip=on_chip, weights_resident=False,
                            weight_bytes_per_elem=ctx["wbytes"])
        return OpCost(op, c, m, k * launch, k, 0.0, st.gemm_overlap_loss)
    if op.kind == "attention":
        c, m, k = attention_cost(op, hw, st, flash=fused, on_chip=on_chip)
        return OpCost(op, c, m, k * launch, k)
    if fused:  # norms, activations, casts, residuals: absorbed into the neighbouring kernels
        nbytes = 0 if on_chip else op.in_bytes + op.out_bytes
        return OpCost(op, 0.0, nbytes / bandwidth(hw, nbytes), 0.0, 0)
    nbytes = op.in_bytes + op.out_bytes + op.weight_elems * ctx["wbytes"]
    return OpCost(op, 0.0, nbytes / bandwidth(hw, nbytes), launch, 1)


def _vendor(op, hw, st, opts, ctx):
    return _fused_cost(op, hw, st, opts, ctx, fused="compile" in opts, per_kernel_launch=True)


def _compiled(op, hw, st, opts, ctx):
    return _fused_cost(op, hw, st, opts, ctx, fused=True, per_kernel_launch=False)


STACKS: dict[str, StackConfig] = {
    "eager": StackConfig("eager", STACK_KINDS["eager"], _eager, True, ("parallel_encoding",), ("w8a16", "parallel_encoding")),
    "compiled": StackConfig("compiled", STACK_KINDS["compiled"], _compiled, False, ("compile", "w8a16", "parallel_encoding"),
                            ("compile", "w8a16", "parallel_encoding")),
    "vendor": StackConfig("vendor", STACK_KINDS["vendor"], _vendor, False, ("compile", "w8a16", "parallel_encoding"),
                          ("compile", "w8a16", "parallel_encoding")),
}
