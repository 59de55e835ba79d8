"""W8A16 fused GEMM vs bf16 vs fp32 nn.Linear on this CPU, against a real memory floor.

    uv run python bench/w8a16.py                      # writes bench/results/w8a16.md
    uv run python bench/w8a16.py --repeats 3 --out /tmp/w8a16.md

Shapes are the model's projections (K -> N): Qwen3-VL text up_proj 2048 -> 6144 and down_proj 6144 -> 2048,
Action Expert 1024 -> 3072 and 3072 -> 1024, at M = 1, 8, 32, 64 and 256 rows. Columns:
    w8a16   the fused kernel forced (W8A16Linear's `gemv`: torch._weight_int8pack_mm, bf16 activations)
    auto    rhinovla_deploy.quant.W8A16Linear as the model runs it: its kernel chosen by shape (gemv up to
            M = 32, tiles above: int8 dequantized a tile at a time, fp32 GEMM); the whole-model result is
            bench/w8a16_e2e.py
    bf16, fp32  nn.Linear with the weight in that dtype
The floor is what a weight-streaming GEMM cannot beat: weight bytes / the DRAM READ bandwidth, measured
read-only (torch.sum) on a buffer 4x the last-level cache (rhinovla_deploy.microbench, the calibration's
own measurement). Every kernel is timed over a WORKING SET larger than 2x that cache: each call takes
the next of enough distinct weights, so no weight is still in cache when it is read again.
`share of floor` = floor / time: 100% = the kernel streams its weights at the DRAM read rate.
The machine is shared (2 cores): every number is the best of `--repeats` round-robin repeats (the three
variants back to back in each), each the mean of enough calls to last >= 30 ms.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import torch
from torch import nn

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from rhinovla_deploy.microbench import last_level_cache_bytes, read_bandwidth
from rhinovla_deploy.quant import HAS_INT8PACK_MM, W8A16Config, W8A16Linear
from rhinovla_model.w8a16 import KERNELS

SHAPES = [("text up_proj", 2048, 6144), ("text down_proj", 6144, 2048), ("expert up", 1024, 3072), ("expert down", 3072, 1024)]
ROWS = [1, 8, 32, 64, 256]
BYTES = {"w8a16": 1, "bf16": 2, "fp32": 4}


class Cycle:
    """Calls layer i, i+1, ... of `layers` in turn (the working set is all of them), through `kernel` when given."""

    def __init__(self, layers: list, x: torch.Tensor, kernel=None):
        self.layers, self.x, self.i, self.kernel = layers, x, 0, kernel

    def __call__(self):
        self.i = (self.i + 1) % len(self.layers)
        layer = self.layers[self.i]
        return layer(self.x) if self.kernel is None else self.kernel(layer, self.x)


def _copies(weight_bytes: int, llc: int) -> int:
    return max(2, -(-2 * llc // weight_bytes))


def build(k: int, n: int, llc: int) -> dict[str, list]:
    torch.manual_seed(0)
    out = {"w8a16": [], "bf16": [], "fp32": []}
    for name, b in BYTES.items():
        for _ in range(_copies(k * n * b, llc)):
            lin = nn.Linear(k, n, bias=False)
            if name == "w8a16":
                out[name].append(W8A16Linear.from_linear(lin, W8A16Config()))
            else:
                out[name].append(lin.to(torch.bfloat16) if name == "bf16" else lin)
    return out


def timeit_round_robin(fns: dict, repeats: int, min_s: float = 0.03) -> dict[str, float]:
    calls = {}
    for key, f in fns.items():
        t = time.perf_counter()
        f()
        calls[key] = max(1, int(min_s / max(time.perf_counter() - t, 1e-6)))
    best = dict.fromkeys(fns, float("inf"))
    for _ in range(repeats):
        for key, f in fns.items():
            t = time.perf_counter()
            for _ in range(calls[key]):
                f()
            best[key] = min(best[key], (time.perf_counter() - t) / calls[key])
    return best


def run(repeats: int) -> tuple[list[dict], dict]:
    llc = last_level_cache_bytes()
    floor = {"dram_gbs": read_bandwidth(max(4 * llc, 256 << 20), "cpu", repeats), "cache_gbs": read_bandwidth(llc // 4, "cpu", repeats),
             "llc_mib": llc / 2 ** 20}
    rows = []
    with torch.no_grad():
        for label, k, n in SHAPES:
            layers = build(k, n, llc)
            for m in ROWS:
                x32 = torch.randn(m, k)
                x16 = x32.to(torch.bfloat16)
                fns = {"w8a16": Cycle(layers["w8a16"], x16, KERNELS["gemv"]), "auto": Cycle(layers["w8a16"], x32),
                       "bf16": Cycle(layers["bf16"], x16), "fp32": Cycle(layers["fp32"], x32)}
                rows.append(dict(shape=label, k=k, n=n, m=m, t=timeit_round_robin(fns, repeats),
                                 copies={key: len(v) for key, v in layers.items()}))
    floor["dram_gbs_end"] = read_bandwidth(max(4 * llc, 256 << 20), "cpu", repeats)
    return rows, floor


def markdown(rows: list[dict], floor: dict, repeats: int, threads: int, load: tuple[float, float]) -> str:
    us = lambda s: f"{s * 1e6:,.0f}"
    bw = max(floor["dram_gbs"], floor["dram_gbs_end"]) * 1e9
    lines = [
        "# W8A16 GEMM on this CPU against the DRAM floor (bench/w8a16.py)", "",
        f"torch {torch.__version__}, {platform.machine()}, {threads} thread(s), `torch._weight_int8pack_mm` "
        f"{'present' if HAS_INT8PACK_MM else 'ABSENT (w8a16 = reference path)'}; best of {repeats} round-robin repeats per cell. "
        f"Shared 2-core VM (1-min load average {load[0]:.1f} at the start, {load[1]:.1f} at the end).", "",
        f"Floor: DRAM read-only bandwidth {floor['dram_gbs']:.1f} GB/s (start) / {floor['dram_gbs_end']:.1f} GB/s (end), torch.sum over "
        f"{max(4 * floor['llc_mib'], 256):.0f} MiB (4x the {floor['llc_mib']:.1f} MiB last-level cache); in cache {floor['cache_gbs']:.1f} GB/s. "
        f"floor = weight bytes / {bw / 1e9:.1f} GB/s. Each kernel cycles through distinct weights totalling > 2x the cache "
        "(copies per variant in the last column), so every call reads its weight from DRAM.", "",
        "| shape (K -> N) | M | w8a16 us | bf16 us | fp32 us | floor us int8 / bf16 / fp32 | share of floor w8a16 / bf16 / fp32 "
        "| w8a16 vs bf16 | w8a16 vs fp32 | auto us | auto vs fp32 | copies |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        t = r["t"]
        fl = {key: r["k"] * r["n"] * b / bw for key, b in BYTES.items()}
        lines.append(
            f"| {r['shape']} {r['k']} -> {r['n']} | {r['m']} | {us(t['w8a16'])} | {us(t['bf16'])} | {us(t['fp32'])} | "
            f"{' / '.join(us(fl[key]) for key in BYTES)} | {' / '.join(f'{100 * fl[key] / t[key]:.0f}%' for key in BYTES)} | "
            f"{t['bf16'] / t['w8a16']:.2f}x | {t['fp32'] / t['w8a16']:.2f}x | {us(t['auto'])} | {t['fp32'] / t['auto']:.2f}x | "
            f"{r['copies']['w8a16']}/{r['copies']['bf16']}/{r['copies']['fp32']} |")
    at1 = [r for r in rows if r["m"] == 1]
    share = lambda r, key: r["k"] * r["n"] * BYTES[key] / bw / r["t"][key]
    s1 = [share(r, "w8a16") for r in at1]
    top = max((share(r, key), key, r) for r in rows for key in BYTES)
    wins = lambda other: sorted({r["m"] for r in rows if r["t"]["w8a16"] < r["t"][other]})
    lines += ["", f"**Summary.** At M = 1 the fused kernel reaches {100 * min(s1):.0f}-{100 * max(s1):.0f}% of its own (int8) "
              f"DRAM floor and is {min(r['t']['bf16'] / r['t']['w8a16'] for r in at1):.2f}-"
              f"{max(r['t']['bf16'] / r['t']['w8a16'] for r in at1):.2f}x faster than bf16 and "
              f"{min(r['t']['fp32'] / r['t']['w8a16'] for r in at1):.2f}-{max(r['t']['fp32'] / r['t']['w8a16'] for r in at1):.2f}x "
              f"faster than fp32. W8A16 beats bf16 at M = {wins('bf16') or 'none'} and fp32 at M = {wins('fp32') or 'none'} (in at least one shape): "
              "`_weight_int8pack_mm` is a weight-streaming kernel whose time grows ~linearly with M, while fp32 oneDNN reuses "
              "each weight across rows. With a new weight on every call (as in a model's forward) bf16 nn.Linear is slower "
              "than fp32 on this CPU. The highest share of its floor is "
              f"{100 * top[0]:.0f}% ({top[1]}, {top[2]['shape']}, M = {top[2]['m']}), with every weight cold: a single-thread torch.sum "
              "is not the fastest reader of DRAM (oneDNN's fp32 GEMV prefetches further ahead), so the floor is this machine's "
              "streaming-read rate as torch.sum measures it, within about 10%, not a hard bound. `auto` (the kernel W8A16Linear "
              f"chooses by shape) is at least as fast as fp32 in {sum(r['t']['auto'] <= r['t']['fp32'] for r in rows)} of {len(rows)} cells "
              f"(worst {min(r['t']['fp32'] / r['t']['auto'] for r in rows):.2f}x).", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1: the 2 cores are shared)")
    p.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "w8a16.md"))
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    load0 = os.getloadavg()[0]
    rows, floor = run(a.repeats)
    md = markdown(rows, floor, a.repeats, a.threads, (load0, os.getloadavg()[0]))
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(md, encoding="utf-8")
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
