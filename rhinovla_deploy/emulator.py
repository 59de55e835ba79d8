"""Latency emulator: a traced graph (graphs.py) x a hardware spec (hardware.py) x optimization switches.

    rep = emulate("rhinovla", "r1")                                  # all optimizations, released settings
    rep = emulate("pi05", "orin", optimizations=())                  # unoptimized
    rep["stages"]["action_expert"]["latency_ms"], rep["hz"]

Cost of one operator (no overlap between operators; time in seconds):
    t = max(compute, memory) + kernels * launch
    compute  GEMM       flops / (fp16_peak * gemm_efficiency_max * M/(M + rows_half) * W/(W + weight_half))
                        (M = rows = tokens, W = K*N weight elements: small GEMMs leave cores idle)
             attention  flops / (fp16_peak * attention_efficiency * Sq/(Sq + rows_half))
             norm/elementwise/embedding: memory only
    memory   bytes / (dram_gbs * memory_efficiency); bytes = weights + activations that leave the chip
Optimizations (switches, independent):
    compile            horizontal fusion: GEMMs reading the same tensor (q/k/v, gate/up) run as one GEMM;
                       fusion: norms, activations, RoPE, residuals, gates are absorbed into the neighbouring
                       kernels; an intermediate (and a GEMM's input/output) stays in the scratchpad when it
                       fits, else it still goes through DRAM; flash-style attention tiling (no S x S scores in
                       DRAM, 1 kernel instead of 3); per-kernel overhead compiled_launch_us instead of eager
    w8a16              weights 1 byte + one FP16 scale per output channel; compute stays FP16. Fused (with
                       compile) the dequantisation is free; without it a separate dequant kernel writes an FP16
                       copy that the GEMM reads back (slower than FP16 weights: shows why the fusion matters)
    parallel_encoding  the views go through the vision encoder as one batch (M = views x tokens) instead of
                       one pass per view (weights re-read, small-M efficiency, launches x views)
    steps              the action expert (and its per-step projections, Euler update, step sync) x steps
Activations are FP16 (2 bytes) throughout; weights FP16 unless w8a16.
"""

from __future__ import annotations

import dataclasses
import re
from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from rhinovla_deploy.errors import DeployError
from rhinovla_deploy.graphs import DEFAULTS, MODELS, Graph, build_graph, graph_from_config
from rhinovla_deploy.hardware import Hardware, load_hardware
from rhinovla_deploy.trace import Op

OPTIMIZATIONS = ("compile", "w8a16", "parallel_encoding")
STAGES = ("vision_encoder", "vlm_backbone", "action_expert", "others")
LADDER = (
    ("baseline", ()),
    ("compilation", ("compile",)),
    ("mixed_precision", ("compile", "w8a16")),
    ("parallel_encoding", ("compile", "w8a16", "parallel_encoding")),
)
ACT_BYTES = 2  # FP16 activations
MIB = 1024 * 1024


def parse_optimizations(spec: str | Iterable[str] | None) -> tuple[str, ...]:
    """'all' | 'none' | 'compile,w8a16' | an iterable -> a tuple in canonical order."""
    if spec is None or spec == "all":
        return OPTIMIZATIONS
    if spec == "none":
        return ()
    items = [s.strip() for s in (spec.split(",") if isinstance(spec, str) else spec) if s.strip()]
    bad = [s for s in items if s not in OPTIMIZATIONS]
    if bad:
        raise DeployError(f"unknown optimization(s) {bad}; known: {', '.join(OPTIMIZATIONS)} (or all, none)")
    return tuple(o for o in OPTIMIZATIONS if o in items)


@dataclass
class OpCost:
    op: Op
    compute_s: float
    memory_s: float
    launch_s: float
    kernels: int

    @property
    def time_s(self) -> float:
        return self.op.repeat * (max(self.compute_s, self.memory_s) + self.launch_s)

    @property
    def bound(self) -> str:
        if self.launch_s >= max(self.compute_s, self.memory_s):
            return "overhead"
        return "compute" if self.compute_s >= self.memory_s else "memory"


def gemm_efficiency(hw: Hardware, rows: float, weight_elems: float) -> float:
    e = hw.gemm_efficiency_max
    if hw.gemm_rows_half > 0:
        e *= rows / (rows + hw.gemm_rows_half)
    if hw.gemm_weight_half > 0:
        e *= weight_elems / (weight_elems + hw.gemm_weight_half)
    return e


def op_cost(op: Op, hw: Hardware, opts: tuple[str, ...]) -> OpCost:
    fused, w8 = "compile" in opts, "w8a16" in opts
    peak = hw.fp16_tflops * 1e12
    bw = hw.dram_gbs * 1e9 * hw.memory_efficiency
    launch = hw.launch_us * 1e-6
    spad = hw.scratchpad_mib * MIB
    act_in, act_out = op.in_elems * ACT_BYTES, op.out_elems * ACT_BYTES
    on_chip = fused and act_in + act_out <= spad
    if op.kind == "gemm":
        w_elems = op.weight_elems
        compute = op.flops / (peak * gemm_efficiency(hw, op.m, op.k * op.n))
        if w8:
            wbytes = w_elems * 1 + op.n * 2  # int8 + fp16 scale per output channel
            kernels = 1
            if not fused:  # dequant kernel: read int8, write fp16, GEMM reads fp16 again
                wbytes = w_elems * (1 + 2 + 2) + op.n * 2
                kernels = 2
        else:
            wbytes, kernels = w_elems * 2, 1
        abytes = 0 if on_chip else act_in + act_out
        return OpCost(op, compute, (wbytes + abytes) / bw, kernels * launch, kernels)
    if op.kind == "attention":
        rows_eff = op.m / (op.m + hw.gemm_rows_half) if hw.gemm_rows_half > 0 else 1.0
        compute = op.flops / (peak * hw.attention_efficiency * rows_eff)
        if fused:  # flash-style tiling: scores never leave the chip
            return OpCost(op, compute, (0 if on_chip else act_in + act_out) / bw, launch, 1)
        scores = op.batch * op.heads * op.m * op.s_k * ACT_BYTES
        # QK^T writes scores, softmax reads + writes them, PV reads them: 4 passes, 3 kernels
        return OpCost(op, compute, (act_in + act_out + 4 * scores) / bw, 3 * launch, 3)
    # norm / elementwise / embedding: memory-bound; fused away when the intermediate fits on chip
    if fused:
        return OpCost(op, 0.0, 0.0 if on_chip else (act_in + act_out) / bw, 0.0, 0)
    wbytes = op.weight_elems * 2
    return OpCost(op, 0.0, (act_in + act_out + wbytes) / bw, launch, 1)


def _block(name: str) -> str:
    """The transformer block an op belongs to: the path up to its last layer index (`expert.layers.3`)."""
    parts = name.split(".")
    idx = [i for i, p in enumerate(parts) if p.isdigit()]
    return ".".join(parts[: idx[-1] + 1]) if idx else name.rsplit(".", 1)[0]


def fuse_siblings(ops: list[Op]) -> list[Op]:
    """Horizontal fusion (compile): GEMMs of one block that read the same tensor (q/k/v, gate/up, the
    two AdaRMS modulations of c) become one GEMM with the output widths concatenated."""
    out: list[Op] = []
    first: dict[tuple, int] = {}
    for o in ops:
        if o.kind != "gemm" or o.src < 0:
            out.append(o)
            continue
        key = (_block(o.name), o.src, o.m, o.k, o.per_step, o.repeat)
        if key in first:
            f = out[first[key]]
            out[first[key]] = dataclasses.replace(
                f, n=f.n + o.n, flops=f.flops + o.flops,
                weight_elems=f.weight_elems + o.weight_elems, out_elems=f.out_elems + o.out_elems)
        else:
            first[key] = len(out)
            out.append(o)
    return out


def _graph_for(model: str | Path, views: int | None, horizon: int | None, prompt_tokens: int | None) -> Graph:
    m = str(model)
    if m in MODELS:
        return build_graph(m, views, horizon, prompt_tokens)
    p = Path(m)
    if p.is_dir():
        from rhinovla_model import checkpoint as ck
        from rhinovla_model.errors import ModelError

        try:
            cfg, _ = ck.read_config(ck.resolve_checkpoint(p))
        except ModelError as err:
            raise DeployError(f"--model {m}: not a run dir the emulator can read: {err}") from err
        return graph_from_config(cfg, views, horizon, prompt_tokens)
    raise DeployError(f"unknown model {m!r}; known models: {', '.join(MODELS)} (or a RUN_DIR)")


def _group(name: str) -> str:
    return re.sub(r"\.\d+\.", ".*.", name)


def emulate(
    model: str | Path = "rhinovla",
    hardware: str | Path | Hardware = "r1",
    *,
    steps: int | None = None,
    views: int | None = None,
    horizon: int | None = None,
    prompt_tokens: int | None = None,
    optimizations: str | Iterable[str] | None = "all",
    ladder: bool = False,
    top: int = 15,
) -> dict:
    """Predicted latency report (the JSON contract of `rhinovla-deploy emulate`)."""
    hw = hardware if isinstance(hardware, Hardware) else load_hardware(hardware)
    opts = parse_optimizations(optimizations)
    key = str(model) if str(model) in MODELS else "rhinovla"
    steps = DEFAULTS[key]["steps"] if steps is None else steps
    if not isinstance(steps, int) or steps < 1:
        raise DeployError(f"steps = {steps!r} (expected an integer >= 1: denoising steps of the sampler)")
    g = _graph_for(model, views, horizon, prompt_tokens)
    rep = _run(g, hw, opts, steps, top)
    rep["ladder"] = [{"name": name, "optimizations": list(o), **_summary(_run(g, hw, o, steps, 0))}
                     for name, o in LADDER] if ladder else []
    return rep


def _summary(r: dict) -> dict:
    return {"hz": r["hz"], "total_ms": r["total_ms"], "stages": {k: v["latency_ms"] for k, v in r["stages"].items()}}


def _run(g: Graph, hw: Hardware, opts: tuple[str, ...], steps: int, top: int) -> dict:
    ops = g.vision("parallel_encoding" in opts) + g.preprocess + g.vlm + g.expert_step
    if "compile" in opts:
        ops = fuse_siblings(ops)
    costs = [op_cost(o, hw, opts) for o in ops]
    stage_s = dict.fromkeys(STAGES, 0.0)
    flops = 0.0
    for c in costs:
        mult = steps if c.op.per_step else 1
        stage_s[c.op.stage] += mult * c.time_s
        flops += mult * c.op.repeat * c.op.flops
    stage_s["others"] += hw.host_ms * 1e-3 + steps * hw.step_us * 1e-6
    total = sum(stage_s.values())
    vlm = [c for c in costs if c.op.stage == "vlm_backbone"]
    vlm_total = sum(c.time_s for c in vlm) or 1.0
    shares = {"mlp": 0.0, "attn_proj": 0.0, "other": 0.0}
    for c in vlm:
        shares[c.op.category if c.op.category in ("mlp", "attn_proj") else "other"] += c.time_s / vlm_total
    groups: dict[str, dict] = defaultdict(lambda: dict(latency_ms=0.0, flops=0.0, count=0, bound=defaultdict(float)))
    for c in costs:
        mult = steps if c.op.per_step else 1
        gr = groups[_group(c.op.name)]
        gr.update(stage=c.op.stage, kind=c.op.kind)
        gr["latency_ms"] += mult * c.time_s * 1e3
        gr["flops"] += mult * c.op.repeat * c.op.flops
        gr["count"] += mult * c.op.repeat
        gr["bound"][c.bound] += c.time_s
    top_ops = sorted(groups.items(), key=lambda kv: -kv[1]["latency_ms"])[: top or None] if top else []
    effective = hw.fp16_tflops * hw.gemm_efficiency_max
    return {
        "hardware": hw.name,
        "model": g.model,
        "settings": {"views": g.views, "horizon": g.horizon, "steps": steps, "prompt_tokens": g.prompt_tokens,
                     "optimizations": list(opts), **g.info},
        "stages": {k: {"latency_ms": v * 1e3, "share": v / total} for k, v in stage_s.items()},
        "total_ms": total * 1e3,
        "hz": 1.0 / total,
        "gflops": flops / 1e9,
        "vlm_op_shares": shares,
        "required_tflops": {str(hz): flops * hz / 1e12 for hz in (5, 10, 20)},
        "effective_tflops": effective,
        "achieved_tflops": flops / total / 1e12,
        "ops": [{"name": n, "stage": d["stage"], "kind": d["kind"], "latency_ms": d["latency_ms"], "gflops": d["flops"] / 1e9,
                 "count": d["count"], "bound": max(d["bound"], key=d["bound"].get)} for n, d in top_ops],
    }
