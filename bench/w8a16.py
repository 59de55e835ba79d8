"""W8A16 fused GEMM vs fp32 / bf16 nn.Linear on this CPU, with the measured memory bandwidth.

    uv run python bench/w8a16.py                      # writes bench/results/w8a16.md
    uv run python bench/w8a16.py --repeats 9 --out /tmp/w8a16.md

Shapes are the model's projections (K -> N): Qwen3-VL text up_proj 2048 -> 6144 and down_proj
6144 -> 2048, Action Expert 1024 -> 3072 and 3072 -> 1024, at M = 1, 31 (the expert's 1 + 30 tokens),
64 and 256 rows. Columns:
    w8a16      rhinovla_deploy.quant.W8A16Linear, fused (torch._weight_int8pack_mm, bf16 activations)
    w8a16 ref  the same layer's reference path (dequantize to bf16, then matmul): what "unfused" costs
    fp32, bf16 nn.Linear with the weight in that dtype
Bandwidth: median of large torch copies (read + write bytes / time) in the same run; "bw-limited"
is weight bytes / bandwidth, the floor for a weight-streaming GEMM at small M.
The machine is shared (2 cores): every number is a median of `--repeats` timings, each timing the
mean of enough calls to last >= 20 ms.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import torch
from torch import nn

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from rhinovla_deploy.quant import HAS_INT8PACK_MM, W8A16Config, W8A16Linear

SHAPES = [("text up_proj", 2048, 6144), ("text down_proj", 6144, 2048), ("expert up", 1024, 3072), ("expert down", 3072, 1024)]
ROWS = [1, 31, 64, 256]


def _calls_for(fn, min_s: float) -> int:
    fn()
    once = []
    for _ in range(3):
        t = time.perf_counter()
        fn()
        once.append(time.perf_counter() - t)
    return max(1, int(min_s / max(min(once), 1e-6)))


def timeit_many(fns: dict, repeats: int, min_s: float = 0.03) -> dict[str, dict[str, float]]:
    """Round-robin: each repeat times every variant back to back (so they share the machine's load);
    returns {name: {median, min}} seconds per call."""
    calls = {k: _calls_for(f, min_s) for k, f in fns.items()}
    got: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeats):
        for k, f in fns.items():
            t = time.perf_counter()
            for _ in range(calls[k]):
                f()
            got[k].append((time.perf_counter() - t) / calls[k])
    return {k: {"median": statistics.median(v), "min": min(v)} for k, v in got.items()}


def bandwidth(repeats: int, mib: int = 256) -> dict[str, float]:
    """GB/s of a large copy (bytes read + bytes written): best and median of `repeats`."""
    src = torch.ones(mib * 1024 * 1024 // 4, dtype=torch.float32)
    dst = torch.empty_like(src)
    t = timeit_many({"copy": lambda: dst.copy_(src)}, repeats, min_s=0.05)["copy"]
    return {"best": 2 * src.numel() * 4 / t["min"] / 1e9, "median": 2 * src.numel() * 4 / t["median"] / 1e9}


def run(repeats: int) -> tuple[list[dict], list[dict]]:
    torch.manual_seed(0)
    bws = [bandwidth(repeats)]
    rows = []
    with torch.no_grad():
        for label, k, n in SHAPES:
            lin = nn.Linear(k, n, bias=False)
            lin16 = nn.Linear(k, n, bias=False).to(torch.bfloat16)
            lin16.weight.copy_(lin.weight)
            q = W8A16Linear.from_linear(lin, W8A16Config())
            qref = W8A16Linear.from_linear(lin, W8A16Config(reference=True))
            for m in ROWS:
                x32 = torch.randn(m, k)
                x16 = x32.to(torch.bfloat16)
                t = timeit_many({"w8a16": lambda: q(x16), "w8a16_ref": lambda: qref(x16),
                                 "fp32": lambda: lin(x32), "bf16": lambda: lin16(x16)}, repeats)
                rows.append(dict(shape=label, k=k, n=n, m=m, t=t))
            bws.append(bandwidth(max(3, repeats // 2)))
    return rows, bws


def markdown(rows: list[dict], bws: list[dict], repeats: int, threads: int, load: tuple[float, float]) -> str:
    us = lambda s: f"{s * 1e6:,.0f}"
    bw = max(b["best"] for b in bws)
    lines = [
        "# W8A16 GEMM on this CPU (bench/w8a16.py)", "",
        f"torch {torch.__version__}, {platform.machine()}, {threads} thread(s), `torch._weight_int8pack_mm` "
        f"{'present' if HAS_INT8PACK_MM else 'ABSENT (w8a16 = reference path)'}; {repeats} round-robin repeats per cell "
        "(the four variants are timed back to back in each repeat, so they see the same load). The machine is a "
        f"shared 2-core VM (1-min load average {load[0]:.1f} at the start, {load[1]:.1f} at the end): tables show the BEST of the repeats (closest to an idle "
        "machine); the median is in parentheses for the two 16-bit columns.", "",
        f"Measured copy bandwidth (read + write bytes / time, 256 MiB fp32 copy, {len(bws)} measurements spread over the run): "
        f"best {bw:.1f} GB/s, medians {', '.join(f'{b['median']:.1f}' for b in bws)} GB/s. "
        "bw-limited = weight bytes / best bandwidth (int8 | bf16 | fp32): the floor of a weight-streaming GEMM.", "",
        "| shape (K -> N) | M | w8a16 us | w8a16 ref us | bf16 us | fp32 us | w8a16 vs bf16 | w8a16 vs fp32 | fused vs ref "
        "| bw-limited us int8 / bf16 / fp32 | w8a16 weight GB/s |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        t = {k: v["min"] for k, v in r["t"].items()}
        med = {k: v["median"] for k, v in r["t"].items()}
        wb = r["k"] * r["n"]
        lim = [wb * b / (bw * 1e9) for b in (1, 2, 4)]
        lines.append(
            f"| {r['shape']} {r['k']} -> {r['n']} | {r['m']} | {us(t['w8a16'])} ({us(med['w8a16'])}) | {us(t['w8a16_ref'])} | "
            f"{us(t['bf16'])} ({us(med['bf16'])}) | {us(t['fp32'])} | {t['bf16'] / t['w8a16']:.2f}x | "
            f"{t['fp32'] / t['w8a16']:.2f}x | {t['w8a16_ref'] / t['w8a16']:.2f}x | {' / '.join(us(x) for x in lim)} | "
            f"{wb / t['w8a16'] / 1e9:.2f} |")
    wins = [r for r in rows if r["t"]["w8a16"]["min"] < r["t"]["bf16"]["min"]]
    win32 = [r for r in rows if r["t"]["w8a16"]["min"] < r["t"]["fp32"]["min"]]
    at1 = [r["t"]["bf16"]["min"] / r["t"]["w8a16"]["min"] for r in rows if r["m"] == 1]
    big = [r["t"]["bf16"]["min"] / r["t"]["w8a16"]["min"] for r in rows if r["m"] >= 31]
    lines += ["", f"**Summary.** W8A16 beats bf16 in {len(wins)} of {len(rows)} cells (M = {sorted({r['m'] for r in wins})}) "
              f"and fp32 in {len(win32)}; at M = 1 it is {min(at1):.1f}-{max(at1):.1f}x faster than bf16 (the GEMV only "
              f"streams weights, and int8 halves them); at M >= 31 it is {1 / max(big):.1f}-{1 / min(big):.1f}x SLOWER than bf16: "
              "this CPU kernel (`_weight_int8pack_mm`) is a weight-streaming GEMV whose time grows ~linearly with M, while "
              "oneDNN's bf16 GEMM reuses each weight across rows. So on CPU the fused path only pays for the M = 1 "
              "projections (the expert's AdaRMS modulations); the emulator's R1 W8A16 gain is a model of a fused NPU "
              "kernel, not something this benchmark demonstrates."]
    lines += ["", "Ratios > 1 mean W8A16 is faster (from the best times). `fused vs ref` is the fused kernel against",
              "dequantize-then-matmul of the same int8 weights. `w8a16 weight GB/s` = int8 weight bytes / time: how close",
              "the fused kernel gets to the bandwidth floor.", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeats", type=int, default=7)
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1: the 2 cores are shared)")
    p.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "w8a16.md"))
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    load0 = os.getloadavg()[0]
    rows, bws = run(a.repeats)
    md = markdown(rows, bws, a.repeats, a.threads, (load0, os.getloadavg()[0]))
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(md, encoding="utf-8")
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
