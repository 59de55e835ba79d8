"""Latency emulator: a traced graph (graphs.py) x a hardware profile (hardware.py) x a software stack
(stacks.py) x optimization switches.

    rep = emulate("rhinovla", "r1")                                   # vendor stack, all optimizations
    rep = emulate("pi05", "orin", stack="eager")                      # eager PyTorch, no optimizations
    rep = emulate(get_size("small"), "local")                         # a model size on the calibrated CPU
    rep["stages"]["action_expert"]["latency_ms"], rep["measurable"]["prefill"], rep["hz"]

Time: the ops run in trace order. A stack with host dispatch (eager) runs two clocks: the host issues
each op (calls x op_us) and the device runs its kernel once both it is free and the op is issued
(`device: cpu`: the same thread, so host and kernel add up; `accelerator`: kernels queue behind the
host, at most `queue_depth` of them: the launch of one more blocks the host until the oldest has
finished, so the host never runs more than a queue ahead into a later stage). Each op is charged
what it moved the timeline (max of the two clocks), to its stage, and the VLM op shares and the top
operators are those same charges (a host call hidden under a running kernel costs nothing).
Per inference: host_ms; per denoising step: step_us. The compiled stack adds one launch per
transformer block.
Optimizations (switches, independent; stacks.py says which a stack takes):
    compile            horizontal fusion (GEMMs reading the same tensor: q/k/v, gate/up) and vertical fusion
                       (norms, activations, casts, residuals absorbed; flash attention); intermediates stay
                       in the scratchpad when they fit
    w8a16              int8 weights + 16-bit scales, the W8A16 curve and dequantization (stacks.py)
    parallel_encoding  the views go through the vision encoder as one batch instead of one pass per view
    steps              the action expert (and its per-step projections, Euler update, step sync) x steps
`measurable` holds what `rhinovla-deploy measure` times on a real run: vision_encoder, prefill (the text
decoder), denoising_step (velocity + Euler update) and total. Each stage says whether its figure was
`fitted` (a figure the hardware's numbers were fitted to, named in the profile's info.fitted_figures) or
predicted; `assumed` lists the profile's numbers that are guesses.
"""

from __future__ import annotations

import dataclasses
import re
from collections import defaultdict, deque
from collections.abc import Iterable
from pathlib import Path

from rhinovla_deploy.errors import DeployError
from rhinovla_deploy.graphs import DEFAULTS, DTYPES, MODELS, Graph, build_graph, graph_from_config
from rhinovla_deploy.hardware import Hardware, load_hardware
from rhinovla_deploy.stacks import STACKS, OpCost
from rhinovla_deploy.trace import Op

OPTIMIZATIONS = ("compile", "w8a16", "parallel_encoding")
STAGES = ("vision_encoder", "vlm_backbone", "action_expert", "others")
MEASURABLE = ("vision_encoder", "prefill", "denoising_step", "total")
LADDER = (
    ("baseline", ()),
    ("compilation", ("compile",)),
    ("mixed_precision", ("compile", "w8a16")),
    ("parallel_encoding", ("compile", "w8a16", "parallel_encoding")),
)


def parse_optimizations(spec: str | Iterable[str] | None, stack: str | None = None) -> tuple[str, ...]:
    """'all' | 'none' | 'default' | 'compile,w8a16' | an iterable -> a tuple in canonical order."""
    allowed = STACKS[stack].allowed if stack else OPTIMIZATIONS
    if spec == "default" and stack:
        return STACKS[stack].default_optimizations
    if spec is None or spec == "all":
        return tuple(o for o in OPTIMIZATIONS if o in allowed)
    if spec == "none":
        return ()
    items = [s.strip() for s in (spec.split(",") if isinstance(spec, str) else spec) if s.strip()]
    bad = [s for s in items if s not in OPTIMIZATIONS]
    if bad:
        raise DeployError(f"unknown optimization(s) {bad}; known: {', '.join(OPTIMIZATIONS)} (or all, none)")
    off = [s for s in items if s not in allowed]
    if off:
        raise DeployError(f"optimization(s) {off} do not apply to the {stack} stack (it takes: {', '.join(allowed)}); "
                          "a compiled graph is `--stack compiled`")
    return tuple(o for o in OPTIMIZATIONS if o in items)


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
                f, n=f.n + o.n, flops=f.flops + o.flops, weight_elems=f.weight_elems + o.weight_elems,
                out_elems=f.out_elems + o.out_elems, out_bytes=f.out_bytes + o.out_bytes, calls=f.calls + o.calls)
        else:
            first[key] = len(out)
            out.append(o)
    return out


def _context(g: Graph, hw: Hardware) -> dict:
    wbytes = DTYPES[g.dtype].itemsize
    per_stage: dict[str, float] = defaultdict(float)
    for o in g.vision(True) + g.preprocess + g.vlm + g.expert_step:
        per_stage[o.stage] += o.weight_elems * wbytes
    cache = hw.cache_mib * 1024 * 1024
    return {"wbytes": wbytes, "resident": {s: b <= cache for s, b in per_stage.items()}}


def op_cost(op: Op, hw: Hardware, opts: tuple[str, ...], stack: str | None = None, ctx: dict | None = None) -> OpCost:
    st = hw.stack(stack)
    ctx = ctx or {"wbytes": 2, "resident": {}}
    return STACKS[st.name].cost(op, hw, st, opts, ctx)


def _graph_for(model, views, horizon, prompt_tokens, dtype) -> Graph:
    from rhinovla_model.config import ModelConfig

    if isinstance(model, ModelConfig):
        return graph_from_config(model, views, horizon, prompt_tokens, dtype)
    m = str(model)
    if m in MODELS:
        return build_graph(m, views, horizon, prompt_tokens, dtype)
    p = Path(m)
    if p.is_dir():
        from rhinovla_model import checkpoint as ck
        from rhinovla_model.errors import ModelError

        try:
            cfg, _ = ck.read_config(ck.resolve_checkpoint(p))
        except ModelError as err:
            raise DeployError(f"--model {m}: not a run dir the emulator can read: {err}") from err
        return graph_from_config(cfg, views, horizon, prompt_tokens, dtype)
    raise DeployError(f"unknown model {m!r}; known models: {', '.join(MODELS)} (or a RUN_DIR)")


def _group(name: str) -> str:
    return re.sub(r"\.\d+\.", ".*.", name)


def emulate(
    model="rhinovla",
    hardware: str | Path | Hardware = "r1",
    *,
    stack: str | None = None,
    steps: int | None = None,
    views: int | None = None,
    horizon: int | None = None,
    prompt_tokens: int | None = None,
    dtype: str | None = None,
    optimizations: str | Iterable[str] | None = "default",
    ladder: bool = False,
    top: int = 15,
) -> dict:
    """Predicted latency report (the JSON contract of `rhinovla-deploy emulate`)."""
    hw = hardware if isinstance(hardware, Hardware) else load_hardware(hardware)
    st = hw.stack(stack).name
    opts = parse_optimizations(optimizations, st)
    key = str(model) if str(model) in MODELS else "rhinovla"
    steps = DEFAULTS[key]["steps"] if steps is None else steps
    if not isinstance(steps, int) or steps < 1:
        raise DeployError(f"steps = {steps!r} (expected an integer >= 1: denoising steps of the sampler)")
    g = _graph_for(model, views, horizon, prompt_tokens, dtype or hw.dtype)
    rep = run(g, hw, st, opts, steps, top)
    if "parallel_encoding" in opts:  # what batching the views saves: the vision stage with the views one by one
        seq = tuple(o for o in opts if o != "parallel_encoding")
        rep["sequential_vision_ms"] = run(g, hw, st, seq, steps, 0)["stages"]["vision_encoder"]["latency_ms"]
    if ladder and "compile" not in STACKS[st].allowed:
        raise DeployError(f"--ladder steps through compile, which the {st} stack has not (use --stack vendor or compiled)")
    rep["ladder"] = [{"name": name, "optimizations": list(o), **_summary(run(g, hw, st, o, steps, 0))}
                     for name, o in LADDER] if ladder else []
    return rep


def _summary(r: dict) -> dict:
    return {"hz": r["hz"], "total_ms": r["total_ms"], "stages": {k: v["latency_ms"] for k, v in r["stages"].items()}}


def run_key(g: Graph, stack: str, opts: tuple[str, ...], steps: int) -> str:
    """How a profile's info.fitted_figures names one run: model/preset/stack/optimizations/views/steps."""
    return f"{g.model}/{g.info.get('preset', g.model)}/{stack}/{','.join(opts) or 'none'}/views={g.views}/steps={steps}"


def fitted_stages(hw: Hardware, g: Graph, stack: str, opts: tuple[str, ...], steps: int) -> set[str]:
    """Stages of this run whose figures the profile was fitted to (info.fitted_figures: run key -> stages)."""
    return set((hw.info.get("fitted_figures") or {}).get(run_key(g, stack, opts, steps), ()))


_OPS_CACHE: dict = {}


def _ops(g: Graph, batched: bool, fused: bool, host: bool) -> tuple[list[Op], list[Op]]:
    """The op lists of one run (cached per graph): fused siblings merged; host glue only where it costs."""
    key = (id(g), batched, fused, host)
    if key not in _OPS_CACHE:
        once, per = g.vision(batched) + g.preprocess + g.vlm, g.expert_step
        if fused:
            once, per = fuse_siblings(once), fuse_siblings(per)
        blocks = [{(o.stage, _block(o.name)) for o in ops if o.kind != "host"} for ops in (once, per)]
        if not host:  # in series and free of host glue: identical ops of different layers cost the same
            once, per = _collapse([o for o in once if o.kind != "host"]), _collapse([o for o in per if o.kind != "host"])
        _OPS_CACHE[key] = (g, once, per, blocks)  # g kept alive so its id stays unique
    return _OPS_CACHE[key][1:]


def _collapse(ops: list[Op]) -> list[Op]:
    """Ops equal but for their layer index become one op with the repeats added (exact for a serial stack)."""
    out: dict[tuple, Op] = {}
    for o in ops:
        d = dataclasses.asdict(o)
        d.pop("src")
        d.pop("repeat")
        d["name"] = _group(o.name)
        key = tuple(d.values())
        if key in out:
            out[key] = dataclasses.replace(out[key], repeat=out[key].repeat + o.repeat)
        else:
            out[key] = o
    return list(out.values())


def run(g: Graph, hw: Hardware, stack: str, opts: tuple[str, ...], steps: int, top: int = 15) -> dict:
    st = hw.stack(stack)
    cfg = STACKS[stack]
    fused = "compile" in opts or stack == "compiled"
    once, per, blocks = _ops(g, "parallel_encoding" in opts, fused, cfg.host_dispatch)
    ctx = _context(g, hw)
    c_once = [cfg.cost(o, hw, st, opts, ctx) for o in once]
    c_per = [cfg.cost(o, hw, st, opts, ctx) for o in per]
    stage_s = dict.fromkeys(STAGES, 0.0)
    step_s = 0.0
    async_ = cfg.host_dispatch and hw.device == "accelerator"
    depth = int(st.queue_depth) if async_ else 0
    clock = {"h": 0.0, "d": 0.0}
    queue: deque[float] = deque()  # device finish times of the kernels issued (the last `depth` of them)

    def advance(c: OpCost) -> float:
        """Run one op on the clocks; returns how much it moved the timeline (what its stage is charged)."""
        before = max(clock["h"], clock["d"])
        for _ in range(c.op.repeat):
            if async_:
                clock["h"] += c.host_s
                if c.kernels:
                    if len(queue) >= depth:  # the launch blocks until the oldest queued kernel has finished
                        clock["h"] = max(clock["h"], queue.popleft())
                    clock["d"] = max(clock["d"], clock["h"]) + c.kernel_s
                    queue.append(clock["d"])
            else:
                clock["h"] = clock["d"] = max(clock["h"], clock["d"]) + c.host_s + c.kernel_s
        return max(clock["h"], clock["d"]) - before

    charged: dict[int, float] = defaultdict(float)  # id(cost) -> seconds it moved the timeline, whole inference
    for c in c_once:
        dt = advance(c)
        stage_s[c.op.stage] += dt
        charged[id(c)] += dt
    sim_steps = steps if async_ else 1  # in series every step costs the same: simulate one, multiply
    for _ in range(sim_steps):
        for c in c_per:
            dt = advance(c) * (steps if not async_ else 1)
            stage_s[c.op.stage] += dt
            step_s += dt
            charged[id(c)] += dt
    if stack == "compiled":  # one launch per fused block
        launch = st.launch_us * 1e-6
        for bl, mult in ((blocks[0], 1), (blocks[1], steps)):
            for s_, _ in bl:
                stage_s[s_] += mult * launch
                step_s += mult * launch if mult == steps else 0.0
    stage_s["others"] += st.host_ms * 1e-3 + steps * st.step_us * 1e-6
    step_s += steps * st.step_us * 1e-6
    total = sum(stage_s.values())
    costs = c_once + c_per
    flops = sum(c.op.repeat * c.op.flops for c in c_once) + steps * sum(c.op.repeat * c.op.flops for c in c_per)
    # VLM op shares: of the time each op moved the timeline (in series: host + kernel; with the kernels
    # queued behind the host, a host call hidden under a running kernel costs nothing, and vice versa)
    vlm = [c for c in c_once if c.op.stage == "vlm_backbone"]
    vlm_total = sum(charged[id(c)] for c in vlm) or 1.0
    shares = {"mlp": 0.0, "attn_proj": 0.0, "other": 0.0}
    for c in vlm:
        shares[c.op.category if c.op.category in ("mlp", "attn_proj") else "other"] += charged[id(c)] / vlm_total
    groups: dict[str, dict] = defaultdict(lambda: dict(latency_ms=0.0, flops=0.0, count=0, bound=defaultdict(float)))
    for c in costs if top else ():
        if c.op.kind == "host" and c.host_s == 0:
            continue
        mult = steps if c.op.per_step else 1
        gr = groups[_group(c.op.name)]
        gr.update(stage=c.op.stage, kind=c.op.kind)
        gr["latency_ms"] += charged[id(c)] * 1e3
        gr["flops"] += mult * c.op.repeat * c.op.flops
        gr["count"] += mult * c.op.repeat
        gr["bound"][c.bound] += c.time_s
    top_ops = sorted(groups.items(), key=lambda kv: -kv[1]["latency_ms"])[: top or None] if top else []
    fitted = fitted_stages(hw, g, stack, opts, steps)
    effective = hw.fp16_tflops * st.gemm_efficiency_max
    return {
        "hardware": hw.name,
        "model": g.model,
        "stack": stack,
        "settings": {"views": g.views, "horizon": g.horizon, "steps": steps, "prompt_tokens": g.prompt_tokens, "dtype": g.dtype,
                     "optimizations": list(opts), **g.info},
        "stages": {k: {"latency_ms": v * 1e3, "share": v / total, "fitted": k in fitted} for k, v in stage_s.items()},
        "total_ms": total * 1e3,
        "total_fitted": set(STAGES) <= fitted,
        "hz": 1.0 / total,
        "measurable": {"vision_encoder": stage_s["vision_encoder"] * 1e3, "prefill": stage_s["vlm_backbone"] * 1e3,
                       "denoising_step": step_s / steps * 1e3, "total": total * 1e3},
        "assumed": hw.assumed(stack),
        "gflops": flops / 1e9,
        "vlm_op_shares": shares,
        "required_tflops": {str(hz): flops * hz / 1e12 for hz in (5, 10, 20)},
        "effective_tflops": effective,
        "achieved_tflops": flops / total / 1e12,
        "host_calls": sum(c.op.calls * c.op.repeat for c in c_once) + steps * sum(c.op.calls for c in c_per),
        "ops": [{"name": n, "stage": d["stage"], "kind": d["kind"], "latency_ms": d["latency_ms"], "gflops": d["flops"] / 1e9,
                 "count": d["count"], "bound": max(d["bound"], key=d["bound"].get)} for n, d in top_ops],
    }
