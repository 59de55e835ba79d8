"""The `local` hardware profile: built from microbenchmarks of the machine it runs on, never from the model.

    doc = build_profile(run_microbenchmarks("cpu"))       # a hardware document (hardware.py format)
    path = calibrate_local(device="cpu")                  # measure, fit, write ~/.cache/rhinovla/hardware/local.yaml

`measured` numbers come straight from microbench.py (bandwidths, cache size, host dispatch per call,
elementwise rates, the matrix peak = the best GEMM rate seen); `fitted` numbers are the shape curves
(GEMM, W8A16, SDPA, conv) fitted to the microbenchmark times listed in their `fitted_to`; `assumed`
are the structural zeros of a CPU (no kernel launch apart from dispatch, nothing to upload).
"""

from __future__ import annotations

import math
import platform
import statistics

import torch

from rhinovla_deploy.fitting import fit_log
from rhinovla_deploy.hardware import user_dir, write_hardware
from rhinovla_deploy.microbench import run_microbenchmarks
from rhinovla_deploy.stacks import curve

COMMAND = "rhinovla-deploy calibrate --hardware local"


def _gemm_fit(rows: list[dict], peak: float, floor: float, bw_cache: float, w_bytes: float) -> dict[str, float]:
    def pred(p, g):
        c = 2 * g["m"] * g["k"] * g["n"] / (peak * curve(p["e"], p["rh"], p["wh"], g["m"], g["k"] * g["n"]))
        mem = (g["k"] * g["n"] * w_bytes + (g["m"] * (g["k"] + g["n"])) * 4) / bw_cache
        return floor + max(c, mem)

    loss = lambda p: sum(math.log(pred(p, g) / g["s"]) ** 2 for g in rows)
    return fit_log({"e": 0.9, "rh": 8.0, "wh": 1e4}, loss, caps={"e": 1.0}, rounds=40)


def build_profile(mb: dict, name: str = "local") -> dict:
    dev, dtype = mb["device"], mb["dtype"]
    cmd = f"{COMMAND}{' --device ' + dev if dev != 'cpu' else ''} ({mb['threads']} thread(s), {dtype})"
    floor = mb["call_floor_s"]
    peak = max(g["gflops"] for g in mb["gemm"]) * 1e9
    bw_cache = mb["cache_gbs"] * 1e9
    el = mb["elementwise"]
    m = lambda v, note: {"value": float(v), "source": "measured", "note": note, "command": cmd}
    f = lambda v, note, to: {"value": float(v), "source": "fitted", "note": note, "fitted_to": to}
    a = lambda v, note: {"value": float(v), "source": "assumed", "note": note}
    wb = 4 if dtype == "float32" else 2
    g = _gemm_fit(mb["gemm"], peak, floor, bw_cache, wb)
    gemm_to = [f"F.linear M={r['m']} K={r['k']} N={r['n']}: {r['s'] * 1e6:.1f} us" for r in mb["gemm"]]
    if mb["w8a16"]:
        w8 = _gemm_fit([dict(r) for r in mb["w8a16"]], peak, floor, bw_cache, 1)
        w8_to = [f"_weight_int8pack_mm M={r['m']} K={r['k']} N={r['n']}: {r['s'] * 1e6:.1f} us" for r in mb["w8a16"]]
        w8n = {"w8a16_efficiency_max": f(w8["e"], "int8-weight GEMM (dequantization inside) fraction of the peak", w8_to),
               "w8a16_rows_half": f(w8["rh"], "rows at half efficiency", w8_to),
               "w8a16_weight_half": f(w8["wh"], "weight elements at half efficiency", w8_to)}
    else:
        w8n = {k: a(v, f"no fused W8A16 kernel on {dev}: the 16-bit GEMM curve") for k, v in
               (("w8a16_efficiency_max", g["e"]), ("w8a16_rows_half", g["rh"]), ("w8a16_weight_half", g["wh"]))}
    gemm_eff = lambda mm, kn: curve(g["e"], g["rh"], g["wh"], mm, kn)

    def cold_pred(ol, r):  # weights streamed from DRAM (a working set over the last-level cache)
        c = 2 * r["m"] * r["k"] * r["n"] / (peak * gemm_eff(r["m"], r["k"] * r["n"]))
        mem = r["k"] * r["n"] * wb / (mb["dram_gbs"] * 1e9)
        return floor + max(c, mem) + ol * min(c, mem)

    cold = mb["gemm_cold"]
    ol = min((i / 50 for i in range(51)), key=lambda x: sum(math.log(cold_pred(x, r) / r["s"]) ** 2 for r in cold))
    cold_to = [f"F.linear M={r['m']} K={r['k']} N={r['n']}, {r['weights']} distinct weights ({r['working_set_mib']:.0f} MiB): "
               f"{r['s'] * 1e6:.0f} us" for r in cold]
    conv_ratio = statistics.median(
        (2 * c["p"] * c["c"] * 2 * c["patch"] ** 2 * c["out"] / (peak * gemm_eff(c["p"], c["c"] * 2 * c["patch"] ** 2 * c["out"])))
        / max(c["s"] - floor, 1e-9) for c in mb["conv"])
    sd = mb["sdpa"]
    att_loss = lambda p: sum(math.log((floor + 4 * r["h"] * r["sq"] * r["sk"] * r["hd"]
                                       / (peak * curve(p["e"], p["rh"], p["hh"] ** 2, r["sq"], r["hd"] ** 2))) / r["s"]) ** 2 for r in sd)
    att = fit_log({"e": 0.5, "rh": 16.0, "hh": 16.0}, att_loss, caps={"e": 1.0}, rounds=40)
    sd_to = [f"SDPA heads={r['h']} Sq={r['sq']} Sk={r['sk']} hd={r['hd']}: {r['s'] * 1e6:.1f} us" for r in sd]
    rate = lambda k: el["n"] / max(el[k] - floor, 1e-9) / 1e9
    el_note = f"{el['n']} elements in cache, minus one call's dispatch"
    stack = {
        "gemm_efficiency_max": f(g["e"], "GEMM fraction of the peak at large M and K*N", gemm_to),
        "gemm_rows_half": f(g["rh"], "GEMM rows at half efficiency", gemm_to),
        "gemm_weight_half": f(g["wh"], "GEMM weight elements at half efficiency", gemm_to),
        "gemm_overlap_loss": f(ol, "share of min(compute, weight streaming) not hidden, GEMMs with cold weights", cold_to),
        "conv_efficiency": f(conv_ratio, "Conv3d patch embedding (mkldnn) vs the GEMM curve at the same M, K, N",
                             [f"Conv3d {c['p']} patches x {c['c']}x2x{c['patch']}x{c['patch']} -> {c['out']}: {c['s'] * 1e6:.0f} us"
                              for c in mb["conv"]]),
        "attention_efficiency": f(att["e"], "SDPA fraction of the peak at large Sq", sd_to),
        "attention_rows_half": f(att["rh"], "SDPA query rows at half efficiency", sd_to),
        "attention_hd_half": f(att["hh"], "SDPA head dim at half efficiency", sd_to),
        **w8n,
        "dequant_gelems": a(0.0, "0: the dequantization is inside the measured W8A16 curve"),
        "dequant_rows": a(1.0, "unused while dequant_gelems is 0"),
        "simple_gelems": m(rate("simple"), f"a * b, {el_note}"),
        "transcendental_gelems": m(rate("transcendental"), f"F.silu, {el_note}"),
        "copy_gelems": m(rate("copy"), f"dtype cast, {el_note}"),
        "norm_gelems": m(rate("norm"), f"F.layer_norm, {el_note}"),
        "op_us": m(mb["op_us"], f"transformers LlamaModel, 6 layers at width 16, 4 tokens: {mb['op_block_s'] * 1e6:.0f} us / {mb['op_calls']} calls"),
        "queue_depth": a(1.0 if dev == "cpu" else 1024.0, "a CPU runs host and kernels on one thread (in series; unused)" if dev == "cpu"
                         else "CUDA's launch queue: about 1024 pending kernels before a launch blocks the host"),
        "launch_us": a(0.0, "a CPU has no kernel launch besides the dispatch in op_us" if dev == "cpu" else
                       "kernel launch is inside the measured op_us"),
        "host_ms": a(0.0, "no upload / download: inputs are already in host memory" if dev == "cpu" else "inputs already on device"),
        "step_us": a(0.0, "the sampler loop's own calls are traced (euler_update)"),
    }
    return {
        "name": name,
        "description": f"this machine ({platform.processor() or platform.machine()}, {dev}), calibrated by microbenchmarks",
        "device": "cpu" if dev == "cpu" else "accelerator",
        "dtype": dtype,
        "default_stack": "eager",
        "info": {"torch": str(torch.__version__), "threads": mb["threads"], "fitted_figures": {}, "microbenchmarks": {
            k: v for k, v in mb.items() if k in ("dram_gbs", "cache_gbs", "op_us", "call_floor_s", "llc_bytes")}},
        "int8_tops": a(0.0, "not used: W8A16 runs on the measured int8-weight curve"),
        "fp16_tflops": m(peak / 1e12, f"matrix peak in {dtype}: the best F.linear rate over the GEMM shapes"),
        "cores": m(mb["threads"], "torch threads used"),
        "dram_gbs": m(mb["dram_gbs"], f"read-only torch.sum over {max(4 * mb['llc_bytes'], 256 << 20) >> 20} MiB (4x the last-level cache)"),
        "memory_efficiency": m(1.0, "dram_gbs is itself the rate a streaming kernel reaches"),
        "cache_mib": m(mb["llc_bytes"] / 2 ** 20, "last-level cache size (sysfs / CUDA L2)"),
        "cache_gbs": m(mb["cache_gbs"], "read-only torch.sum over a quarter of the last-level cache"),
        "stacks": {"eager": stack},
    }


def calibrate_local(device: str = "cpu", dtype: str = "float32", out=None, quick: bool = False, repeats: int = 5,
                    threads: int | None = 1) -> tuple[dict, dict]:
    """Measure this machine, fit the curves, write the profile (default: hardware.user_dir()/local.yaml)."""
    if threads:
        torch.set_num_threads(threads)
    mb = run_microbenchmarks(device, getattr(torch, dtype), quick=quick, repeats=repeats)
    doc = build_profile(mb)
    write_hardware(doc, out or user_dir() / "local.yaml")
    return doc, mb
