"""Does training learn anything? The tiny preset trained on the demo mixture, then judged on its held-out episodes.

    uv run python bench/train_eval.py                              # 400 steps -> bench/results/train_eval.md
    uv run python bench/train_eval.py --steps 30 --out /tmp/te.md  # a quick check that it runs

Trains `rhinovla-train --preset tiny` (rhinovla_model.train.run) on configs/mix.yaml's demo datasets (built
into --data-dir on first use) with the default 20% of each dataset's episodes held out, then runs
`rhinovla-train eval` (rhinovla_model.evaluate) on those held-out episodes: the model's open-loop MAE / MSE
per slot group against holding the last state and the dataset mean action. Too slow for the test suite on
2 shared cores (a few hundred steps); the mechanics on a short run are
tests/rhinovla_model/test_train_judge.py::test_eval_scores_the_model_against_both_baselines.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from rhinovla_cli.demos import build_demo  # noqa: E402
from rhinovla_model.evaluate import evaluate, markdown  # noqa: E402
from rhinovla_model.train import TrainOptions, run  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=400)
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--lr", type=float, default=None, help="default: the tiny preset's")
    p.add_argument("--warmup-steps", type=int, default=20)
    p.add_argument("--data-dir", default=str(Path(tempfile.gettempdir()) / "rhinovla-bench-demo"))
    p.add_argument("--run-dir", default=None, help="default: a temporary dir, removed at the end")
    p.add_argument("--out", default=str(REPO / "bench" / "results" / "train_eval.md"))
    a = p.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    tmp = None if a.run_dir else Path(tempfile.mkdtemp(prefix="rhinovla-train-eval-"))
    run_dir = Path(a.run_dir) if a.run_dir else tmp / "run"
    load0 = os.getloadavg()[0]
    s = run(TrainOptions(mix=str(REPO / "configs" / "mix.yaml"), preset="tiny", max_steps=a.steps, out=str(run_dir), data_dir=a.data_dir,
                         batch_size=a.batch_size, lr=a.lr, warmup_steps=a.warmup_steps, val_every=max(1, a.steps // 4), progress=True,
                         log_every=10), builder=build_demo)
    rep = evaluate(run_dir, run_dir / "mix.yaml", data_dir=a.data_dir, builder=build_demo, out=Path(a.out).with_suffix(""))
    metrics = [json.loads(ln) for ln in (run_dir / "metrics.jsonl").read_text().splitlines()]
    vals = [json.loads(ln) for ln in (run_dir / "val.jsonl").read_text().splitlines()]
    lines = ["# Tiny preset trained on the demo mixture, judged on held-out episodes (bench/train_eval.py)", "",
             f"{a.steps} steps, batch {a.batch_size}, warmup {a.warmup_steps}, {s['s_per_step']:.2f} s/step on this machine "
             f"(1 thread; 1-min load average {load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end). Training loss (means of "
             f"10 steps): {metrics[0]['loss']:.3f} -> {metrics[-1]['loss']:.3f}; held-out masked FM loss: "
             + ", ".join(f"{v['val_loss']:.3f} (step {v['step']})" for v in vals) + ".", "",
             markdown(rep), f"Plot: `{Path(a.out).with_suffix('')}/chunks.png`.", ""]
    md = "\n".join(lines)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(md, encoding="utf-8")
    print(md)
    if tmp is not None:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0 if rep["beats_baselines"] else 1


if __name__ == "__main__":
    sys.exit(main())
