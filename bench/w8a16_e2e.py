"""W8A16 end to end on this CPU: the whole inference of the deploy graph, W8A16 vs fp32 vs bf16, per model size.

    uv run python bench/w8a16_e2e.py                                  # tiny, small, medium -> bench/results/w8a16_e2e.md
    uv run python bench/w8a16_e2e.py --sizes tiny --repeats 2 --out /tmp/e2e.md      # a quick check that it runs

Issue 30: the deploy artifact must never be slower end to end than fp32 or bf16 on CPU at any preset, with its
weights int8 in memory. Each size (rhinovla_deploy.sizes: tiny = rhinovla_model's preset, small, medium; `full`
needs a local Qwen3-VL for its tokenizer and 10 GB of fp32 weights, so its GEMM shapes are in bench/w8a16.py
instead) is built at random init, merged for instance 0 (the deploy graph) and run three ways on the same
fixed observation and noise (rhinovla_deploy.deploy.fixed_batch, 3 views, 5 Euler steps):
    fp32    the merged float model
    bf16    the same under torch.autocast("cpu", bfloat16) (how a float checkpoint runs in bf16 on CPU)
    w8a16   rhinovla_deploy.quant.quantize_ of it (W8A16Linear: each call's kernel chosen by its shape)
Times are the best of `--repeats` round-robin rounds (the three back to back in each), each round one
sample_actions call per variant; `spread` is (median - best) / best. The kernel mix is counted on one call:
how many W8A16 calls took the fused gemv and how many the tiles.
"""

from __future__ import annotations

import argparse
import copy
import os
import platform
import statistics
import sys
import time
from collections import Counter
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from rhinovla_deploy.deploy import QUANT_PREFIXES, fixed_batch, merged_model  # noqa: E402
from rhinovla_deploy.quant import W8A16Config, W8A16Linear, quantize_, weight_bytes  # noqa: E402
from rhinovla_deploy.sizes import get_size  # noqa: E402
from rhinovla_model import w8a16  # noqa: E402
from rhinovla_model.loss import sample_actions  # noqa: E402
from rhinovla_model.model import RhinoVLA  # noqa: E402


def variants(size: str) -> tuple[dict, dict, dict]:
    torch.manual_seed(0)
    ref = merged_model(RhinoVLA(get_size(size), (0,)), 0)
    q = quantize_(copy.deepcopy(ref), W8A16Config(), filter_fn=lambda n, m: n.startswith(QUANT_PREFIXES))
    batch = fixed_batch(ref, 0)
    noise = torch.randn(1, ref.cfg.expert.horizon, ref.cfg.expert.slot_dim, generator=torch.Generator().manual_seed(1))

    def run(model, bf16=False):
        def call():
            with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
                return sample_actions(model, batch, 5, noise=noise.clone())
        return call

    fns = {"fp32": run(ref), "bf16": run(ref, bf16=True), "w8a16": run(q)}
    mix: Counter = Counter()
    orig = dict(w8a16.KERNELS)
    for name, fn in orig.items():
        w8a16.KERNELS[name] = lambda layer, x, name=name, fn=fn: mix.update([name]) or fn(layer, x)
    err = float((fns["w8a16"]() - fns["fp32"]()).abs().max())
    w8a16.KERNELS.update(orig)
    info = {"kernels": dict(mix), "max_abs_diff_vs_fp32": err, "weight_bytes": weight_bytes(q)["total"],
            "fp32_weight_bytes": 2 * weight_bytes(ref)["total"], "layers": sum(isinstance(m, W8A16Linear) for m in q.modules())}
    return fns, info, {"prefix_tokens": None}


def round_robin(fns: dict, repeats: int) -> dict[str, list[float]]:
    for f in fns.values():  # warm-up
        f()
    out = {k: [] for k in fns}
    for _ in range(repeats):
        for k, f in fns.items():
            t = time.perf_counter()
            f()
            out[k].append(time.perf_counter() - t)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sizes", default="tiny,small,medium")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1: the 2 cores are shared)")
    p.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "w8a16_e2e.md"))
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    load0 = os.getloadavg()[0]
    rows = []
    for size in a.sizes.split(","):
        fns, info, _ = variants(size)
        t = round_robin(fns, a.repeats)
        rows.append((size, {k: min(v) for k, v in t.items()}, {k: statistics.median(v) / min(v) - 1 for k, v in t.items()}, info))
    lines = ["# W8A16 end to end on this CPU (bench/w8a16_e2e.py)", "",
             f"torch {torch.__version__}, {platform.machine()}, {a.threads} thread(s), best of {a.repeats} round-robin rounds of one "
             f"sample_actions call (3 views, 5 Euler steps) per variant; 1-min load average {load0:.1f} at the start, "
             f"{os.getloadavg()[0]:.1f} at the end. W8A16 config: {W8A16Config().to_dict()}.", "",
             "| size | fp32 ms | bf16 ms | w8a16 ms | w8a16 vs fp32 | w8a16 vs bf16 | spread fp32 / bf16 / w8a16 | W8A16 calls gemv / tiles "
             "| weight MB int8 / fp32 | max abs diff vs fp32 |", "|---|---|---|---|---|---|---|---|---|---|"]
    for size, best, spread, info in rows:
        ms = {k: 1e3 * v for k, v in best.items()}
        k = info["kernels"]
        lines.append(f"| {size} | {ms['fp32']:.1f} | {ms['bf16']:.1f} | {ms['w8a16']:.1f} | {best['fp32'] / best['w8a16']:.2f}x | "
                     f"{best['bf16'] / best['w8a16']:.2f}x | {' / '.join(f'{100 * spread[x]:.0f}%' for x in ('fp32', 'bf16', 'w8a16'))} | "
                     f"{k.get('gemv', 0)} / {k.get('tiles', 0)} | {info['weight_bytes'] / 1e6:.1f} / {info['fp32_weight_bytes'] / 1e6:.1f} | "
                     f"{info['max_abs_diff_vs_fp32']:.2e} |")
    slower = [(s, x) for s, best, _, _ in rows for x in ("fp32", "bf16") if best["w8a16"] > best[x]]
    lines += ["", "**Summary.** " + ("W8A16 is not slower than fp32 or bf16 at any size measured." if not slower else
              "W8A16 is SLOWER than " + ", ".join(f"{x} at {s}" for s, x in slower) + " in this run (see the spread: a loaded machine "
              "moves these by tens of percent; rerun on an idle one)."), ""]
    md = "\n".join(lines)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(md, encoding="utf-8")
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
