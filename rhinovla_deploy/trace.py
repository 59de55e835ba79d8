"""Trace an nn.Module's forward into a flat list of operators, in the dtype it runs in.

    ops = trace_module(model.visual, args, kwargs, stage_of=lambda name: "vision_encoder")

Nothing is typed in by hand: forward hooks on nn.Linear / nn.Conv* / nn.Embedding / *Norm modules
record GEMMs and norms from the tensors that actually flow, and a TorchFunctionMode records every
torch call in between: attention (F.scaled_dot_product_attention with its real q/k/v shapes),
matmuls, and every call that writes a new tensor (activations, residual adds, RoPE, gating, masks,
dtype casts, copies, cat, in-place updates: a "kernel"), while calls that only make views or read
metadata are counted as host dispatches (`host` ops). On META the forward allocates nothing and
computes nothing, so the full-size 2.1B + 0.4B graph traces in seconds; data glue (token ids, RoPE
indices) is traced on real CPU tensors by the same recorder.

Costs are stored in element counts and bytes (at the traced dtype: a bf16 trace has 2-byte
activations and shows the fp32 upcasts of its norms as `copy` kernels):
    GEMM      flops = 2 * M * K * N   (M = tokens = B * S, K = d_in, N = d_out), weights K * N
    attention flops = 4 * B * Hq * Sq * Sk * hd  (QK^T and PV)
    kernel    elements written; class simple | transcendental | copy | norm (the emulator's rate)
    `calls`   torch API calls the op stands for: what an eager stack pays host dispatch for
Ops inside a norm module are recorded with `in_norm=True` (an eager stack runs them one by one; a
fused stack runs the norm op that stands for them).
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

# metadata reads: no dispatch worth counting (the eager calibration counts calls with the same rule)
METADATA = {"__get__", "__set__", "size", "dim", "numel", "__len__", "is_floating_point", "is_contiguous", "stride",
            "storage_offset", "element_size", "data_ptr", "__format__", "__repr__", "__hash__", "get_device",
            "is_complex", "ndimension", "nelement", "_is_view", "untyped_storage"}
TRANSCENDENTAL = {"exp", "silu", "gelu", "tanh", "sigmoid", "sin", "cos", "rsqrt", "sqrt", "pow", "softmax", "erf", "log",
                  "log_softmax", "rpow", "reciprocal", "exp_", "tanh_", "sigmoid_"}
COPIES = {"to", "float", "half", "bfloat16", "double", "type", "contiguous", "clone", "copy_", "cat", "stack", "masked_scatter",
          "index_select", "repeat_interleave", "gather", "reshape", "flatten", "repeat", "expand_as", "new_zeros", "setitem"}
NORMS = {"layer_norm", "group_norm", "rms_norm"}
MATMULS = {"matmul", "mm", "bmm", "einsum", "rmatmul"}


@dataclass
class Op:
    """One operator of the traced graph (precision of weights is the emulator's choice)."""

    name: str  # module path, e.g. "language_model.layers.3.mlp.up_proj"
    stage: str  # vision_encoder | vlm_backbone | action_expert | others
    kind: str  # gemm | conv | attention | norm | elementwise | embedding | host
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
    calls: int = 0  # torch API calls (eager host dispatches) this op stands for
    in_bytes: int = 0  # activation bytes read, at the traced dtype
    out_bytes: int = 0  # activation bytes written
    op_class: str = ""  # kernels: simple | transcendental | copy | norm
    in_norm: bool = False  # runs inside a norm module (fused stacks cost the norm op instead)
    elem_bytes: int = 4  # bytes per element of the op's activations (weights of a GEMM: the model's dtype)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _numel(x) -> int:
    return int(x.numel()) if isinstance(x, torch.Tensor) else 0


def _tensors(args, kwargs=None) -> list[torch.Tensor]:
    out = []
    for a in list(args) + list((kwargs or {}).values()):
        if isinstance(a, torch.Tensor):
            out.append(a)
        elif isinstance(a, (list, tuple)):
            out += [t for t in a if isinstance(t, torch.Tensor)]
    return out


def _nbytes(ts) -> int:
    return sum(int(t.numel()) * t.element_size() for t in ts)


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
class _Frame:
    name: str
    leaf: bool  # Linear / Conv / Embedding: its own calls belong to the op its hook records
    calls: int = 0


@dataclass
class _State:
    stack: list[_Frame] = field(default_factory=list)
    norm_depth: int = 0
    ops: list[Op] = field(default_factory=list)
    serial: dict[int, int] = field(default_factory=dict)
    keep: list = field(default_factory=list)  # holds traced inputs so their id() stays unique

    def src(self, x: torch.Tensor) -> int:
        if id(x) not in self.serial:
            self.serial[id(x)] = len(self.serial)
            self.keep.append(x)
        return self.serial[id(x)]


def _is_kernel(name: str, ins: list[torch.Tensor], out) -> bool:
    """A call that writes a tensor (not a view of an input, not an input returned as is)."""
    if name.endswith("_") and not name.endswith("__") or name in ("setitem", "iadd", "imul", "isub", "itruediv"):
        return True
    outs = [out] if isinstance(out, torch.Tensor) else [o for o in out if isinstance(o, torch.Tensor)] \
        if isinstance(out, (list, tuple)) else []
    if not outs:
        return False
    for o in outs:
        if any(o is i for i in ins):
            continue
        base = o._base if o._is_view() else None
        if base is not None and any(base is i or base is i._base for i in ins):
            continue
        return True
    return False


def kernel_class(name: str) -> str:
    if name in NORMS:
        return "norm"
    if name in TRANSCENDENTAL:
        return "transcendental"
    if name in COPIES:
        return "copy"
    return "simple"


class CallCounter(TorchFunctionMode):
    """Counts torch API calls with the tracer's rule (metadata reads excluded): the eager calibration's unit."""

    def __init__(self):
        super().__init__()
        self.calls = 0

    def __torch_function__(self, func, types, args=(), kwargs=None):
        if getattr(func, "__name__", "") not in METADATA:
            self.calls += 1
        return func(*args, **(kwargs or {}))


class _Recorder(TorchFunctionMode):
    def __init__(self, state: _State, stage_of: Callable[[str], str], per_step: bool):
        super().__init__()
        self.s, self.stage_of, self.per_step = state, stage_of, per_step

    def __torch_function__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        out = func(*args, **kwargs)
        raw = getattr(func, "__name__", "")
        if raw in METADATA or not self.s.stack:
            return out
        frame = self.s.stack[-1]
        if frame.leaf:  # F.linear / conv / embedding of the module whose hook records the op
            frame.calls += 1
            return out
        name = raw.strip("_")
        where, st = frame.name, self.stage_of(frame.name)
        ins = _tensors(args, kwargs)
        common = dict(stage=st, per_step=self.per_step, calls=1, in_norm=self.s.norm_depth > 0)
        if name == "scaled_dot_product_attention":
            q, k = args[0], args[1]  # (B, Hq, Sq, hd), (B, Hkv, Sk, hd)
            b, hq, sq, hd = q.shape
            sk = k.shape[-2]
            self.s.ops.append(Op(
                name=f"{where}.sdpa", kind="attention", category="attention", flops=4.0 * b * hq * sq * sk * hd,
                in_elems=_numel(q) + _numel(args[1]) + _numel(args[2]), out_elems=_numel(out), m=sq, k=hd, s_k=sk, heads=hq,
                batch=b, in_bytes=_nbytes(ins[:3]), out_bytes=_nbytes([out]), elem_bytes=q.element_size(), **common))
        elif name in MATMULS and isinstance(out, torch.Tensor) and len(ins) >= 2 and ins[0].dim() >= 1:
            a = ins[0]
            kk = int(a.shape[-1])
            m = max(1, int(a.numel()) // max(kk, 1))
            nn_ = int(out.shape[-1]) if out.dim() else 1
            self.s.ops.append(Op(
                name=f"{where}.{name}", kind="gemm", category="other", flops=2.0 * m * kk * nn_, in_elems=sum(map(_numel, ins)),
                out_elems=_numel(out), m=m, k=kk, n=nn_, in_bytes=_nbytes(ins), out_bytes=_nbytes([out]),
                elem_bytes=out.element_size(), **common))
        elif _is_kernel(raw, ins, out):
            outs = [out] if isinstance(out, torch.Tensor) else [o for o in out if isinstance(o, torch.Tensor)] \
                if isinstance(out, (list, tuple)) else ins[:1]  # in-place: the updated input
            n_out = sum(map(_numel, outs))
            self.s.ops.append(Op(
                name=f"{where}.{name}", kind="elementwise", category="other", flops=float(n_out), in_elems=sum(map(_numel, ins)),
                out_elems=n_out, m=n_out, in_bytes=_nbytes(ins), out_bytes=_nbytes(outs), op_class=kernel_class(name),
                elem_bytes=max([o.element_size() for o in outs] or [4]), **common))
        else:
            frame.calls += 1  # a view / index / metadata op: host dispatch only
        return out


def _is_norm(mod: nn.Module) -> bool:
    return isinstance(mod, (nn.LayerNorm, nn.GroupNorm)) or "Norm" in type(mod).__name__ and not isinstance(mod, nn.ModuleList)


def _is_leaf(mod: nn.Module) -> bool:
    return isinstance(mod, (nn.Linear, nn.Conv2d, nn.Conv3d, nn.Embedding))


def trace_module(
    module: nn.Module,
    args: tuple = (),
    kwargs: dict | None = None,
    *,
    stage_of: Callable[[str], str],
    prefix: str = "",
    per_step: bool = False,
) -> tuple[list[Op], Any]:
    """Run `module(*args, **kwargs)` (META or small CPU tensors) with hooks; returns (ops in execution order, output)."""
    st = _State()
    handles = []

    def full(name: str) -> str:
        return f"{prefix}.{name}" if prefix and name else (prefix or name)

    def pre(mod, inp, name=None):
        st.stack.append(_Frame(full(name), _is_leaf(mod), calls=1))  # the module call itself is a dispatch
        if _is_norm(mod):
            st.norm_depth += 1

    def post(mod, inp, out, name=None):
        frame = st.stack.pop()
        nm = frame.name
        x = inp[0] if inp else None
        y = out[0] if isinstance(out, tuple) else out
        common = dict(stage=stage_of(nm), per_step=per_step)
        if _is_norm(mod):
            st.norm_depth -= 1
            if isinstance(x, torch.Tensor):
                w = sum(p.numel() for p in mod.parameters(recurse=False))
                st.ops.append(Op(name=nm, kind="norm", category="norm", flops=5.0 * x.numel(), weight_elems=w, in_elems=x.numel(),
                                 out_elems=_numel(y), m=x.numel(), in_bytes=_nbytes([x]), out_bytes=_nbytes([y] if isinstance(y, torch.Tensor) else []),
                                 elem_bytes=x.element_size(), in_norm=st.norm_depth > 0, **common))
        if isinstance(mod, nn.Linear) and isinstance(x, torch.Tensor):
            m = x.numel() // mod.in_features
            st.ops.append(Op(name=nm, kind="gemm", category=category_of(nm, "gemm"),
                             flops=2.0 * m * mod.in_features * mod.out_features,
                             weight_elems=mod.weight.numel() + (mod.bias.numel() if mod.bias is not None else 0),
                             in_elems=x.numel(), out_elems=_numel(y), m=m, k=mod.in_features, n=mod.out_features,
                             src=st.src(x), calls=frame.calls, in_bytes=_nbytes([x]), out_bytes=_nbytes([y]),
                             elem_bytes=x.element_size(), in_norm=st.norm_depth > 0, **common))
        elif isinstance(mod, (nn.Conv2d, nn.Conv3d)) and isinstance(y, torch.Tensor):
            kdim = mod.in_channels // mod.groups * math.prod(mod.kernel_size)
            m = y.numel() // mod.out_channels
            st.ops.append(Op(name=nm, kind="conv", category="other", flops=2.0 * m * kdim * mod.out_channels,
                             weight_elems=mod.weight.numel() + (mod.bias.numel() if mod.bias is not None else 0),
                             in_elems=_numel(x), out_elems=y.numel(), m=m, k=kdim,
                             n=mod.out_channels, calls=frame.calls, in_bytes=_nbytes([x]), out_bytes=_nbytes([y]),
                             elem_bytes=y.element_size(), **common))
        elif isinstance(mod, nn.Embedding) and isinstance(y, torch.Tensor):
            st.ops.append(Op(name=nm, kind="embedding", category="other", flops=0.0, in_elems=y.numel(), out_elems=y.numel(),
                             m=y.numel() // mod.embedding_dim, calls=frame.calls, in_bytes=_nbytes([y]), out_bytes=_nbytes([y]),
                             elem_bytes=y.element_size(), **common))
        elif not frame.leaf and frame.calls:
            st.ops.append(Op(name=f"{nm}.host" if nm else "host", kind="host", category="other", flops=0.0, calls=frame.calls,
                             in_norm=st.norm_depth > 0 or _is_norm(mod), **common))

    for name, mod in module.named_modules():
        handles.append(mod.register_forward_pre_hook(lambda m, i, name=name: pre(m, i, name)))
        handles.append(mod.register_forward_hook(lambda m, i, o, name=name: post(m, i, o, name)))
    try:
        with torch.no_grad(), _Recorder(st, stage_of, per_step):
            out = module(*args, **(kwargs or {}))
    except Exception as err:
        raise DeployError(f"tracing {type(module).__name__} failed: {type(err).__name__}: {err}") from err
    finally:
        for h in handles:
            h.remove()
    return st.ops, out
