"""What the local prediction rests on, checked by structure, never by a clock (issue 30, item 5).

A timing bound in CI fails by load, not by code (this file's old 25% / 15% bounds failed at -30.7% on a
loaded machine). The agreement of predicted and measured times lives in bench/local_prediction.py, with
its spread. Here, on tiny and small (the sizes that bench validates):
  - traced call counts: the torch calls the trace records for the vision tower, the prefill and one
    expert step equal what the real merged model dispatches (CallCounter + module calls);
  - FLOP and byte totals: GEMM and attention FLOPs of the text decoder and of one expert step against a
    hand count from the config, and every stage's GEMM weight elements against the model's parameters;
  - the cost model on fixed inputs: a fixed eager CPU profile, where host dispatch and kernels add up,
    per-op times from the stack's formulas by hand, and stage totals equal to the sum of their ops.
"""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from rhinovla_deploy.emulator import emulate, run
from rhinovla_deploy.graphs import graph_from_config
from rhinovla_deploy.hardware import parse_hardware
from rhinovla_deploy.measure import prompt_tokens_of
from rhinovla_deploy.sizes import get_size
from rhinovla_deploy.stacks import curve
from rhinovla_deploy.trace import CallCounter

SIZES = ("tiny", "small")


@pytest.fixture(scope="module", params=SIZES)
def case(request):
    """(size, config, fp32 graph, merged float model, fixed batch) of one model size."""
    from rhinovla_deploy.deploy import fixed_batch, merged_model
    from rhinovla_model.model import RhinoVLA

    cfg = get_size(request.param)
    torch.manual_seed(0)
    m = merged_model(RhinoVLA(cfg, (0,)), 0)
    g = graph_from_config(cfg, dtype="float32", prompt_tokens=prompt_tokens_of(cfg))
    return request.param, cfg, g, m, fixed_batch(m, 0)


def _real_calls(model: nn.Module, fn) -> int:
    """torch calls + module calls of fn() on the real model (what an eager run pays dispatch for)."""
    counter, modules = CallCounter(), [0]
    hooks = [mod.register_forward_pre_hook(lambda *a: modules.__setitem__(0, modules[0] + 1)) for mod in model.modules()]
    try:
        with torch.no_grad(), counter:
            fn()
    finally:
        for h in hooks:
            h.remove()
    return counter.calls + modules[0]


def test_traced_calls_are_the_real_models(case):
    """Vision tower and expert step: within 5% of the real dispatch count (the meta trace skips a few
    data-dependent calls); the text decoder is traced through the model's own code path."""
    size, cfg, g, m, batch = case
    bb = m.backbone
    with torch.no_grad():
        views, depth, _ = m.views_of(batch)
        pv, grid = bb.pixels(views, depth)
        prefix = m.encode(batch)
    x, t = torch.zeros(1, cfg.expert.horizon, cfg.expert.slot_dim), torch.zeros(1)
    real = {"vision_encoder": _real_calls(bb.vlm.visual, lambda: bb.vlm.visual(pv, grid_thw=grid)),
            "expert_step": _real_calls(m, lambda: m.velocity(prefix, batch, x, t))}
    traced = {"vision_encoder": sum(o.calls for o in g.vision(True)),
              "expert_step": sum(o.calls for o in g.expert_step if not o.name.startswith("euler"))}
    for k in real:
        assert abs(traced[k] / real[k] - 1) < 0.05, (size, k, traced[k], real[k])
    # one traced op per module that computes: GEMMs = the Linear modules of each tower
    lin = lambda mod: sum(isinstance(x, nn.Linear) for x in mod.modules())
    assert sum(o.kind == "gemm" for o in g.vlm) == lin(bb.vlm.language_model.layers)
    assert sum(o.kind == "gemm" for o in g.vision(True)) == lin(bb.vlm.visual)
    assert sum(o.kind == "gemm" for o in g.expert_step) == lin(m.expert)


def test_flops_and_bytes_against_a_hand_count(case):
    size, cfg, g, m, batch = case
    t, e = cfg.text, cfg.expert
    L = prompt_tokens_of(cfg) + 3 * (cfg.image_tokens + 2)  # prompt bytes + per view: vision start, 64 pads, vision end
    assert g.info["prefix_tokens"] == L
    q, kv = t.num_attention_heads * t.head_dim, t.num_key_value_heads * t.head_dim
    per_layer = t.hidden_size * (q + 2 * kv) + q * t.hidden_size + 3 * t.hidden_size * t.intermediate_size
    gemm = lambda ops: sum(o.flops for o in ops if o.kind == "gemm")
    attn = lambda ops: sum(o.flops for o in ops if o.kind == "attention")
    assert gemm(g.vlm) == 2 * L * t.num_hidden_layers * per_layer
    assert attn(g.vlm) == t.num_hidden_layers * 4 * t.num_attention_heads * L * L * t.head_dim
    # one expert step: 1 state token + H action tokens, attending to the prefix plus themselves
    d, f, h, k = e.hidden_size, e.intermediate_size, e.horizon, e.slot_dim
    eq, ekv, s = e.num_heads * e.head_dim, e.num_kv_heads * e.head_dim, h + 1
    layer = 2 * (2 * d * 3 * d) + 2 * s * (d * (eq + 2 * ekv) + eq * d + 3 * d * f)  # 2 AdaRMS mods, attention, MLP
    io = 2 * (3 * k * d + h * k * d) + 2 * 2 * d * d + 2 * d * 2 * d + 2 * h * d * k  # in/mask projections, time MLP, final mod, out
    assert gemm(g.expert_step) == e.num_layers * layer + io
    assert attn(g.expert_step) == e.num_layers * 4 * e.num_heads * s * (L + s) * e.head_dim
    # bytes: each stage's GEMM weights are exactly the model's Linear / Conv parameters, at 4 bytes (fp32)
    params = lambda mod, types: sum(p.numel() for x in mod.modules() if isinstance(x, types) for p in x.parameters(recurse=False))
    weights = lambda ops: sum(o.weight_elems for o in ops if o.kind in ("gemm", "conv"))
    assert weights(g.vlm) == params(m.backbone.vlm.language_model.layers, nn.Linear)
    assert weights(g.vision(True)) == params(m.backbone.vlm.visual, (nn.Linear, nn.Conv3d))
    assert weights(g.expert_step) == params(m.expert, nn.Linear)
    up = next(o for o in g.vlm if o.name.endswith("layers.0.mlp.up_proj"))
    assert (up.in_bytes, up.out_bytes) == (4 * L * t.hidden_size, 4 * L * t.intermediate_size)


CPU = {  # a fixed eager CPU profile: every number chosen, none measured
    "name": "fixed", "device": "cpu", "dtype": "float32", "default_stack": "eager",
    **{k: {"value": v, "source": "assumed", "note": "fixed test input"} for k, v in dict(int8_tops=0, fp16_tflops=0.1, cores=1, dram_gbs=10, memory_efficiency=1.0,
                                                             cache_mib=1, cache_gbs=40).items()},
    "stacks": {"eager": {k: {"value": v, "source": "assumed", "note": "fixed test input"} for k, v in dict(
        gemm_efficiency_max=0.8, gemm_rows_half=8, gemm_weight_half=4096, gemm_overlap_loss=0.5, conv_efficiency=0.5,
        attention_efficiency=0.5, attention_rows_half=16, attention_hd_half=16, w8a16_efficiency_max=0.6, w8a16_rows_half=8,
        w8a16_weight_half=4096, dequant_gelems=0, dequant_rows=1, simple_gelems=2, transcendental_gelems=0.5, copy_gelems=3,
        norm_gelems=1, op_us=10, queue_depth=1, launch_us=0, host_ms=0.5, step_us=20).items()}},
}


def test_the_cost_model_on_fixed_inputs():
    hw = parse_hardware(CPU, "<fixed>")
    st = hw.stack("eager")
    g = graph_from_config(get_size("tiny"), dtype="float32", prompt_tokens=32)
    peak, bw = 0.1e12, lambda n: (40e9 if n <= 1 << 20 else 10e9)
    # per op, by hand: GEMM = max(compute, memory) + overlap * min; weights stream from DRAM (not resident: the
    # vlm's 0.6 MiB of fp32 weights fit the 1 MiB cache, so they are read at the cache rate)
    up = next(o for o in g.vlm if o.name.endswith("layers.0.mlp.up_proj"))
    c = up.flops / (peak * curve(0.8, 8, 4096, up.m, up.k * up.n))
    act = up.in_bytes + up.out_bytes
    mem = up.weight_elems * 4 / 40e9 + act / bw(act)
    want_up = up.calls * 10e-6 + max(c, mem) + 0.5 * min(c, mem)
    sd = next(o for o in g.vlm if o.kind == "attention")
    want_sd = sd.calls * 10e-6 + max(sd.flops / (peak * 0.5 * sd.m / (sd.m + 16) * sd.k ** 2 / (sd.k ** 2 + 16 ** 2)),
                                      (sd.in_bytes + sd.out_bytes) / bw(sd.in_bytes + sd.out_bytes))
    el = next(o for o in g.vlm if o.kind == "elementwise" and o.op_class == "transcendental")
    want_el = el.calls * 10e-6 + max(el.out_elems / 0.5e9, (el.in_bytes + el.out_bytes) / bw(el.in_bytes + el.out_bytes))
    ho = next(o for o in g.vlm if o.kind == "host")
    from rhinovla_deploy.emulator import _context, op_cost

    ctx = _context(g, hw)
    assert ctx["resident"]["vlm_backbone"]  # the precondition of the hand count above
    for op, want in ((up, want_up), (sd, want_sd), (el, want_el), (ho, ho.calls * 10e-6)):
        assert op_cost(op, hw, (), "eager", ctx).time_s == pytest.approx(want, rel=1e-9), op.name
    # on a CPU host and kernel add up: each stage is the sum of its ops' times (+ host_ms, step_us in others);
    # no parallel_encoding: the vision tower runs once per view (its ops x 3)
    r = run(g, hw, "eager", (), steps=3, top=0)
    once = {s: sum(op_cost(o, hw, (), "eager", ctx).time_s for o in g.vision(False) + g.preprocess + g.vlm if o.stage == s)
            for s in ("vision_encoder", "vlm_backbone")}
    step = {s: sum(op_cost(o, hw, (), "eager", ctx).time_s for o in g.expert_step if o.stage == s) for s in ("action_expert", "others")}
    pre = sum(op_cost(o, hw, (), "eager", ctx).time_s for o in g.preprocess)
    assert r["stages"]["vision_encoder"]["latency_ms"] == pytest.approx(1e3 * once["vision_encoder"], rel=1e-9)
    assert r["stages"]["vlm_backbone"]["latency_ms"] == pytest.approx(1e3 * once["vlm_backbone"], rel=1e-9)
    assert r["stages"]["action_expert"]["latency_ms"] == pytest.approx(1e3 * 3 * step["action_expert"], rel=1e-9)
    assert r["stages"]["others"]["latency_ms"] == pytest.approx(1e3 * (pre + 3 * step["others"] + 0.5e-3 + 3 * 20e-6), rel=1e-9)
    assert r["measurable"]["denoising_step"] == pytest.approx(1e3 * (step["action_expert"] + step["others"] + 20e-6), rel=1e-9)
    assert r["total_ms"] == pytest.approx(sum(v["latency_ms"] for v in r["stages"].values()))
    # more steps cost exactly the step's time more
    r5 = emulate(get_size("tiny"), hw, stack="eager", steps=5, prompt_tokens=32, optimizations="none")
    assert r5["total_ms"] - r["total_ms"] == pytest.approx(2 * r["measurable"]["denoising_step"], rel=1e-9)
    assert math.isfinite(r["hz"])


@pytest.mark.slow
def test_cli_calibrate_emulate_measure(tmp_path, capsys):
    import json

    from rhinovla_cli.deploy import main

    prof = tmp_path / "local.yaml"
    assert main(["calibrate", "--hardware", "local", "--quick", "--repeats", "2", "--out", str(prof)]) == 0
    assert main(["emulate", "--hardware", str(prof), "--model", "rhinovla", "--preset", "tiny", "--json", str(tmp_path / "e.json")]) == 0
    rep = json.loads((tmp_path / "e.json").read_text())
    assert rep["stack"] == "eager" and not any(s["fitted"] for s in rep["stages"].values())
    assert main(["measure", "--preset", "tiny", "--hardware", str(prof), "--repeats", "2", "--json", str(tmp_path / "m.json")]) == 0
    doc = json.loads((tmp_path / "m.json").read_text())
    assert {r["stage"] for r in doc["rows"]} == {"vision_encoder", "prefill", "denoising_step", "total"}
    assert "| model size | stage | predicted (ms) | measured (ms) | error | spread |" in capsys.readouterr().out
