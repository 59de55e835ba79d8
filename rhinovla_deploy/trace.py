"""Trace an nn.Module's forward on the META device into a flat list of operators.

    ops = trace_module(model.visual, args, kwargs, stage_of=lambda name: "vision_encoder")

Nothing is typed in by hand: forward hooks on nn.Linear / nn.Conv* / nn.Embedding / *Norm modules
record GEMMs and norms from the tensors that actually flow, and a TorchFunctionMode records
attention (F.scaled_dot_product_attention, with its real q/k/v shapes, so Qwen3-VL's per-image
block-diagonal vision attention and the expert's [prefix ; own] keys come out right) and the
elementwise ops (activations, residual adds, RoPE, gating) between them. On META the forward
allocates nothing and computes nothing, so the full-size 2.1B + 0.4B graph traces in seconds.

Costs are stored in element counts; the emulator turns them into bytes for a given precision:
    GEMM     flops = 2 * M * K * N   (M = tokens = B * S, K = d_in, N = d_out), weights K * N
    attention flops = 4 * B * Hq * Sq * Sk * hd  (QK^T and PV); scores B * Hq * Sq * Sk
    norm / elementwise: flops ~ elements; traffic = inputs + output
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import torch
from torch import nn
from torch.overrides import TorchFunctionMode

from rhinovla_deploy.errors import DeployError

# torch functions counted as elementwise / reduction kernels (names as func.__name__, dunder-stripped)
_ELEMENTWISE = {
    "add", "sub", "mul", "div", "true_divide", "neg", "silu", "gelu", "tanh", "sigmoid", "exp", "rsqrt", "pow",
    "mean", "sum", "softmax", "cat", "where", "relu", "square", "sqrt", "addcmul", "radd", "rmul", "rsub",
    "iadd", "imul", "truediv", "rtruediv", "clamp", "masked_fill", "cos", "sin",
}


@dataclass
class Op:
    """One operator of the traced graph. Element counts, not bytes (precision is the emulator's choice)."""

    name: str  # module path, e.g. "language_model.layers.3.mlp.up_proj"
    stage: str  # vision_encoder | vlm_backbone | action_expert | others
    kind: str  # gemm | attention | norm | elementwise | embedding
    category: str  # mlp | attn_proj | attention | norm | other (VLM op shares)
    flops: float
    weight_elems: int = 0  # parameters read (GEMM weights, norm gains)
    in_elems: int = 0  # activations read
    out_elems: int = 0  # activations written
    m: int = 0  # GEMM rows (tokens), attention Sq
    k: int = 0
    n: int = 0
    s_k: int = 0  # attention key length
    heads: int = 0
    batch: int = 1  # independent sequences (images in vision attention)
    src: int = -1  # serial of the input tensor (GEMMs reading the same tensor can be fused into one)
    per_step: bool = False  # repeated every denoising step
    repeat: int = 1  # identical copies (sequential view encoding)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _numel(x) -> int:
    return int(x.numel()) if isinstance(x, torch.Tensor) else 0


def category_of(name: str, kind: str) -> str:
    """mlp / attn_proj / attention / norm / other, from the module path (Qwen/Gemma/SigLIP names)."""
    leaf = name.rsplit(".", 1)[-1]
    if kind == "gemm":
        if leaf in ("gate_proj", "up_proj", "down_proj", "fc1", "fc2", "linear_fc1", "linear_fc2") or ".mlp." in f".{name}.":
            return "mlp"
        if leaf in ("q_proj", "k_proj", "v_proj", "o_proj", "qkv", "proj", "out_proj") or ".attn" in f".{name}" or "self_attn" in name:
            return "attn_proj"
        return "other"
    if kind == "attention":
        return "attention"
    if kind == "norm":
        return "norm"
    return "other"


@dataclass
class _State:
    stack: list[str] = field(default_factory=list)
    norm_depth: int = 0
    ops: list[Op] = field(default_factory=list)
    serial: dict[int, int] = field(default_factory=dict)
    keep: list = field(default_factory=list)  # holds traced inputs so their id() stays unique

    def src(self, x: torch.Tensor) -> int:
        if id(x) not in self.serial:
            self.serial[id(x)] = len(self.serial)
            self.keep.append(x)
        return self.serial[id(x)]


class _Recorder(TorchFunctionMode):
    def __init__(self, state: _State, stage_of: Callable[[str], str], per_step: bool):
        super().__init__()
        self.s, self.stage_of, self.per_step = state, stage_of, per_step

    def __torch_function__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        out = func(*args, **kwargs)
        name = getattr(func, "__name__", "").strip("_")
        if self.s.norm_depth or not self.s.stack:
            return out
        where = self.s.stack[-1]
        if name == "scaled_dot_product_attention":
            q, k = args[0], args[1]  # (B, Hq, Sq, hd), (B, Hkv, Sk, hd)
            b, hq, sq, hd = q.shape
            sk = k.shape[-2]
            self.s.ops.append(Op(
                name=f"{where}.sdpa", stage=self.stage_of(where), kind="attention", category="attention",
                flops=4.0 * b * hq * sq * sk * hd, in_elems=_numel(q) + _numel(args[1]) + _numel(args[2]),
                out_elems=_numel(out), m=sq, k=hd, s_k=sk, heads=hq, batch=b, per_step=self.per_step,
            ))
        elif name in _ELEMENTWISE and isinstance(out, torch.Tensor) and out.dtype.is_floating_point:
            ins = sum(_numel(a) for a in args if isinstance(a, torch.Tensor))
            ins += sum(_numel(a) for a in (args[0] if name == "cat" and args and isinstance(args[0], (list, tuple)) else ()))
            self.s.ops.append(Op(
                name=f"{where}.{name}", stage=self.stage_of(where), kind="elementwise", category="other",
                flops=float(_numel(out)), in_elems=ins, out_elems=_numel(out), m=_numel(out), per_step=self.per_step,
            ))
        return out


def _is_norm(mod: nn.Module) -> bool:
    return isinstance(mod, (nn.LayerNorm, nn.GroupNorm)) or "Norm" in type(mod).__name__ and not isinstance(mod, nn.ModuleList)


def trace_module(
    module: nn.Module,
    args: tuple = (),
    kwargs: dict | None = None,
    *,
    stage_of: Callable[[str], str],
    prefix: str = "",
    per_step: bool = False,
) -> tuple[list[Op], Any]:
    """Run `module(*args, **kwargs)` (META tensors) with hooks; returns (ops in execution order, output)."""
    st = _State()
    handles = []

    def full(name: str) -> str:
        return f"{prefix}.{name}" if prefix and name else (prefix or name)

    def pre(mod, inp, name=None):
        st.stack.append(full(name))
        if _is_norm(mod):
            st.norm_depth += 1

    def post(mod, inp, out, name=None):
        st.stack.pop()
        nm = full(name)
        x = inp[0] if inp else None
        y = out[0] if isinstance(out, tuple) else out
        if _is_norm(mod):
            st.norm_depth -= 1
            if st.norm_depth == 0 and isinstance(x, torch.Tensor):
                w = sum(p.numel() for p in mod.parameters(recurse=False))
                st.ops.append(Op(name=nm, stage=stage_of(nm), kind="norm", category="norm", flops=5.0 * x.numel(),
                                 weight_elems=w, in_elems=x.numel(), out_elems=_numel(y), m=x.numel(), per_step=per_step))
            return
        if st.norm_depth:
            return
        if isinstance(mod, nn.Linear) and isinstance(x, torch.Tensor):
            m = x.numel() // mod.in_features
            st.ops.append(Op(name=nm, stage=stage_of(nm), kind="gemm", category=category_of(nm, "gemm"),
                             flops=2.0 * m * mod.in_features * mod.out_features,
                             weight_elems=mod.weight.numel() + (mod.bias.numel() if mod.bias is not None else 0),
                             in_elems=x.numel(), out_elems=_numel(y), m=m, k=mod.in_features, n=mod.out_features,
                             src=st.src(x), per_step=per_step))
        elif isinstance(mod, (nn.Conv2d, nn.Conv3d)) and isinstance(y, torch.Tensor):
            kdim = mod.in_channels // mod.groups * math.prod(mod.kernel_size)
            m = y.numel() // mod.out_channels
            st.ops.append(Op(name=nm, stage=stage_of(nm), kind="gemm", category="other", flops=2.0 * m * kdim * mod.out_channels,
                             weight_elems=mod.weight.numel(), in_elems=_numel(x), out_elems=y.numel(), m=m, k=kdim,
                             n=mod.out_channels, per_step=per_step))
        elif isinstance(mod, nn.Embedding) and isinstance(y, torch.Tensor):
            st.ops.append(Op(name=nm, stage=stage_of(nm), kind="embedding", category="other", flops=0.0,
                             in_elems=y.numel(), out_elems=y.numel(), m=y.numel() // mod.embedding_dim, per_step=per_step))

    for name, mod in module.named_modules():
        handles.append(mod.register_forward_pre_hook(lambda m, i, name=name: pre(m, i, name)))
        handles.append(mod.register_forward_hook(lambda m, i, o, name=name: post(m, i, o, name)))
    try:
        with torch.no_grad(), _Recorder(st, stage_of, per_step):
            out = module(*args, **(kwargs or {}))
    except Exception as err:
        raise DeployError(f"tracing {type(module).__name__} on the meta device failed: {type(err).__name__}: {err}") from err
    finally:
        for h in handles:
            h.remove()
    return st.ops, out
