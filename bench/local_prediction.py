"""The local profile predicts the real model on this machine: predicted vs measured per stage, with the spread.

    uv run python bench/local_prediction.py                          # tiny, small, medium; writes bench/results/local_prediction.md
    uv run python bench/local_prediction.py --sizes tiny --passes 1 --out /tmp/lp.md     # a quick check that it runs

Moved out of the test suite (issue 30): a timing bound in CI fails by load, not by code. This is what
tests/rhinovla_deploy/test_local_prediction.py checked with a clock before (25% per stage, 15% end to end),
now a report on an idle machine. `rhinovla_deploy.validate.validate_local` calibrates this machine from
microbenchmarks only (never the model), measures each size in `--passes` interleaved passes (microbenchmarks,
then every size, per pass) and keeps the best of every figure; `spread` is (median - best) / best of one
stage's round-robin rounds, `pass spread` the slowest pass over the best, `calibration spread` the same for
host dispatch / the median GEMM. A row is within its bound when |error| <= bound + min(noise, cap), noise
the larger of its pass spread and the calibration spread (the old test's rule, kept for comparison).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from rhinovla_deploy.report import comparison_markdown  # noqa: E402
from rhinovla_deploy.validate import validate_local  # noqa: E402

BOUND = {"total": 0.15}  # per stage otherwise 0.25
CAP = {"total": 0.15}  # per stage otherwise 0.25


def verdicts(v: dict) -> list[str]:
    out = []
    for r in v["rows"]:
        noise = min(max(r["pass_spread"], v["calibration_spread"]), CAP.get(r["stage"], 0.25))
        bound = BOUND.get(r["stage"], 0.25) + noise
        ok = abs(r["error"]) <= bound
        out.append(f"| {r['size']} | {r['stage']} | {100 * r['error']:+.1f}% | {100 * bound:.0f}% | {'yes' if ok else 'NO'} |")
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sizes", default="tiny,small,medium", help="comma list of sizes.py sizes")
    p.add_argument("--passes", type=int, default=3, help="interleaved passes (best of each figure)")
    p.add_argument("--repeats", type=int, default=3, help="round-robin rounds per stage per pass")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "local_prediction.md"))
    a = p.parse_args(argv)
    load0 = os.getloadavg()[0]
    v = validate_local(tuple(a.sizes.split(",")), passes=a.passes, repeats=a.repeats, threads=a.threads)
    lines = ["# Local profile: predicted vs measured (bench/local_prediction.py)", "",
             f"torch {torch.__version__}, {platform.machine()}, {a.threads} thread(s), {a.passes} interleaved pass(es), "
             f"{a.repeats} rounds per stage; 1-min load average {load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end. "
             f"Calibration spread {100 * v['calibration_spread']:.0f}%.", "",
             comparison_markdown(v["rows"]),
             "| model size | stage | error | bound (with noise) | within |", "|---|---|---|---|---|", *verdicts(v), ""]
    md = "\n".join(lines)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(md, encoding="utf-8")
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
