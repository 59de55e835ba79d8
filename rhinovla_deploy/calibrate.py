"""Fit a hardware spec's few `calibrated` efficiency numbers to published measurements.

    uv run python -m rhinovla_deploy.calibrate            # R1 vs the paper's table (SPEC section 7)

The fitted numbers are written by hand into schemas/hardware/r1.yaml (labelled `assumption`,
note `calibrated`): the same for every model on that hardware. No per-stage factor exists:
the fit only moves device-wide efficiency curves and overheads, and the targets are the paper's
RhinoVLA numbers. Search: multiplicative coordinate descent in log space (no scipy needed).
"""

from __future__ import annotations

import math

from rhinovla_deploy.emulator import LADDER, _run
from rhinovla_deploy.graphs import build_graph
from rhinovla_deploy.hardware import Hardware, load_hardware

# the paper's R1 numbers for RhinoVLA (3 views, 5 steps, H = 30), SPEC section 7
PAPER_R1 = {"vision_encoder": 24.31, "vlm_backbone": 20.78, "action_expert": 36.71, "others": 3.74, "total": 85.54}
PAPER_R1_BASELINE_HZ = 5.84
PAPER_R1_SEQUENTIAL_VISION_MS = 34.52
# attention_efficiency is held at its assumed 0.15: fitted freely it falls to ~0.04 (it then soaks up the
# small-GEMM slowness of the expert), which is not a believable attention kernel
FITTED = ("gemm_efficiency_max", "gemm_rows_half", "gemm_weight_half", "launch_us", "host_ms")


def predictions(hw: Hardware) -> dict[str, float]:
    g = build_graph("rhinovla")
    full = _run(g, hw, LADDER[-1][1], 5, 0)
    base = _run(g, hw, (), 5, 0)
    seq = _run(g, hw, ("compile", "w8a16"), 5, 0)
    out = {k: v["latency_ms"] for k, v in full["stages"].items()}
    out["total"] = full["total_ms"]
    out["baseline_ms"] = base["total_ms"]
    out["sequential_vision_ms"] = seq["stages"]["vision_encoder"]["latency_ms"]
    return out


def targets() -> dict[str, float]:
    return {**PAPER_R1, "baseline_ms": 1000.0 / PAPER_R1_BASELINE_HZ, "sequential_vision_ms": PAPER_R1_SEQUENTIAL_VISION_MS}


def loss(hw: Hardware) -> float:
    p, t = predictions(hw), targets()
    return sum(math.log(p[k] / t[k]) ** 2 for k in t)


def fit(hw: Hardware, rounds: int = 30) -> Hardware:
    best, best_l = hw, loss(hw)
    step = 1.6
    for _ in range(rounds):
        for f in FITTED:
            for mult in (step, 1 / step):
                v = best.values[f] * mult
                if f in ("gemm_efficiency_max", "attention_efficiency"):
                    v = min(v, 1.0)
                cand = best.replace(**{f: v})
                cl = loss(cand)
                if cl < best_l:
                    best, best_l = cand, cl
        step = 1 + (step - 1) * 0.7
    return best


def main() -> None:
    hw = fit(load_hardware("r1"))
    p, t = predictions(hw), targets()
    for f in FITTED:
        print(f"{f}: {hw.values[f]:.4g}")
    for k in t:
        print(f"{k:22s} paper {t[k]:8.2f}  emulator {p[k]:8.2f}  {100 * (p[k] / t[k] - 1):+6.1f}%")


if __name__ == "__main__":
    main()
