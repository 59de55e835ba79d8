"""`rhinovla-train`: pre-train / post-train RhinoVLA on a mixture, with exact resume.

Examples:
    uv run rhinovla-train --mix configs/mix.yaml --preset tiny --max-steps 50            # CPU demo
    uv run rhinovla-train --mix configs/mix.yaml --preset tiny --max-steps 100 --stop-at 50 --out out/runs/t
    uv run rhinovla-train --mix configs/mix.yaml --preset tiny --max-steps 100 --out out/runs/t --resume   # steps 51-100
    uv run torchrun --nproc_per_node 2 -m rhinovla_cli.train --mix configs/mix.yaml --preset tiny --max-steps 4 --out out/runs/d
    uv run rhinovla-train --mix configs/mix.yaml --preset full --vlm-path /models/Qwen3-VL-2B-Instruct --out out/runs/f
    uv run rhinovla-train --mix g1_only.yaml --preset tiny --post-train --instance 0 --from out/runs/t --out out/runs/t_g1

Pre-training trains the VLM LoRA, the shared Action Expert and the routed instance LoRAs (the
Qwen3-VL base is frozen). Post-training (`--post-train --instance ID --from RUN`) trains only the
adapter of that instance; every dataset of the mixture must be that robot.

Determinism: the batch of step s is a pure function of (mixture seed, s) (the mixture sampler's
global draw sequence), and the flow noise / time of step s come from a generator seeded with
(seed, s, rank); with the weights and AdamW state saved in safetensors, `--resume` continues
exactly where the run stopped: k steps + resume + (N - k) steps == N straight steps.
The LR schedule (warmup, then cosine over --max-steps) is stored in the checkpoint; --resume with
another --max-steps / --warmup-steps / --lr is refused (exit 2) unless --replan-schedule. --stop-at
ends a run early inside its schedule. Multi-process (torchrun): DDP, loss normalized over the
global batch, ranks' weights compared at every checkpoint. --precision bf16: bf16 autocast, frozen
VLM weights stored in bf16. --grad-checkpointing: recompute VLM and expert layers in backward.
Outputs: RUN_DIR/metrics.jsonl (one line per step: step, loss, fm, fm_base, residual, lr,
per_instance), RUN_DIR/val.jsonl (validation: masked FM loss with fixed noise, and MAE per slot
group of the sampled chunk over the active slots, in normalized units), RUN_DIR/checkpoints/.
An existing RUN_DIR is never overwritten without --resume. Exit status 0 on success, 2 on bad input.

Judging a run: --holdout F (default 0.2) holds a deterministic share of each dataset's episodes out of
training (rhinovla_model.split; recorded in trainer_state.json) and validation runs on them; --log-with
tensorboard,wandb logs every --log-every steps through accelerate's trackers (RUN_DIR/logs for TensorBoard,
RUN_DIR/wandb for W&B; WANDB_MODE=offline works without network); checkpoints keep an EMA of the trainable
weights (--ema-decay, default 0.99; inference uses it unless told otherwise) and --keep-last N keeps only
the N newest; RUN_DIR/run.json records every invocation's options, command line and code revision, with the
mixture YAML copied beside it (RUN_DIR/mix.yaml).

    uv run rhinovla-train eval out/runs/t --mix configs/mix.yaml     # open-loop MAE / MSE vs two baselines + a plot

`eval` scores the model on the run's held-out episodes against holding the last state and the dataset mean
action (rhinovla_model.evaluate); it writes RUN/eval/{metrics.json, metrics.md, chunks.png}.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rhinovla_cli.common import add_log_level, error_text, finite, setup_logging, stops_on_signals, whole
from rhinovla_data.contract.errors import RhinoVLAError
from rhinovla_model.config import PRESETS  # plain dataclasses, no torch


def build_demo(name: str, out_dir: Path) -> object:
    """rhinovla_cli.demos.build_demo, imported on first use (it pulls in the converters).

    rhinovla_model never imports rhinovla_cli or converters, so the CLI injects this as run()'s
    builder. If the converters are missing or broken, the mixture reports that demo entry as a
    problem (exit status 2), as for any other failed demo build.
    """
    from rhinovla_cli.demos import build_demo as build

    return build(name, out_dir)


def eval_main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="rhinovla-train eval", formatter_class=argparse.RawDescriptionHelpFormatter,
                                description="Open-loop evaluation of a run on its held-out episodes against two baselines "
                                            "(hold the last state; the dataset mean action).\n\n"
                                            "  uv run rhinovla-train eval out/runs/t --mix configs/mix.yaml\n"
                                            "  uv run rhinovla-train eval out/runs/t            # the mixture copied into the run (RUN/mix.yaml)")
    p.add_argument("run", help="run dir or checkpoint dir")
    p.add_argument("--mix", default=None, help="the mixture the run trained on (default RUN/mix.yaml)")
    p.add_argument("--data-dir", default=None, help="root of relative dataset paths (as rhinovla-train)")
    p.add_argument("--out", default=None, help="output dir (default RUN/eval)")
    p.add_argument("--stride", type=whole(1), default=5, help="a chunk every N frames of each held-out episode (default 5)")
    p.add_argument("--batch-size", type=whole(1), default=8)
    p.add_argument("--plot-episodes", type=whole(0), default=3, help="held-out episodes drawn in chunks.png")
    p.add_argument("--raw-weights", action="store_true", help="the raw weights instead of the EMA")
    p.add_argument("--seed", type=whole(0), default=0, help="seed of the sampling noise")
    p.add_argument("--no-progress", action="store_true")
    add_log_level(p, default="info")
    a = p.parse_args(argv)
    setup_logging(a.log_level, fmt="%(message)s")
    from rhinovla_model.evaluate import evaluate, markdown

    mix = a.mix or str(Path(a.run) / "mix.yaml")
    try:
        rep = evaluate(a.run, mix, data_dir=a.data_dir, builder=build_demo, out=a.out, stride=a.stride, batch_size=a.batch_size,
                       plot_episodes=a.plot_episodes, ema=not a.raw_weights, seed=a.seed, progress=not a.no_progress)
    except (RhinoVLAError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(markdown(rep))
    print("wrote " + ", ".join(rep["files"]))
    return 0


@stops_on_signals
def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["eval"]:
        return eval_main(argv[1:])
    p = argparse.ArgumentParser(prog="rhinovla-train", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--mix", required=True, help="mixture YAML (configs/mix.yaml)")
    p.add_argument("--preset", default="tiny", choices=list(PRESETS))
    p.add_argument("--max-steps", type=whole(1), default=1000)
    p.add_argument("--out", default=None, help="RUN_DIR (default out/runs/{preset}-{UTC time}); refused if it exists, unless --resume")
    p.add_argument("--resume", action="store_true", help="continue RUN_DIR from its latest checkpoint")
    p.add_argument("--post-train", action="store_true", help="train only --instance's adapter, starting from --from")
    p.add_argument("--instance", type=whole(0), default=None)
    p.add_argument("--from", dest="from_ckpt", default=None, help="pre-trained run dir or checkpoint dir (post-training)")
    p.add_argument("--vlm-path", default=None, help="local Qwen3-VL dir (weights + tokenizer); never downloaded")
    p.add_argument("--data-dir", default=None, help="root of relative dataset paths (default $RHINOVLA_DATA_DIR or the file's data_dir)")
    p.add_argument("--batch-size", type=whole(1), default=None)
    p.add_argument("--workers", type=whole(0), default=None, dest="num_workers")
    p.add_argument("--lr", type=finite(0), default=None)
    p.add_argument("--seed", type=whole(0), default=0)
    p.add_argument("--save-every", type=whole(1), default=None)
    p.add_argument("--val-every", type=whole(1), default=None)
    p.add_argument("--warmup-steps", type=whole(0), default=None, help="LR warmup steps (default: the preset's)")
    p.add_argument("--stop-at", type=whole(1), default=None, help="stop after this step; the schedule still plans --max-steps")
    p.add_argument("--replan-schedule", action="store_true", help="--resume: accept a changed --max-steps / --warmup-steps / --lr")
    p.add_argument("--precision", default="fp32", choices=["fp32", "bf16"], help="bf16: autocast, frozen VLM weights in bf16")
    p.add_argument("--grad-checkpointing", action="store_true", help="recompute VLM and expert layers in backward (less memory)")
    p.add_argument("--log-with", default="", help="comma list of trackers: tensorboard, wandb (WANDB_MODE=offline: no network)")
    p.add_argument("--log-every", type=whole(1), default=None, help="one metrics record (window means) every N steps (default: the preset's)")
    p.add_argument("--ema-decay", type=finite(0, strict=False), default=None, help="EMA of the trainable weights (default: the preset's 0.99; 0: none)")
    p.add_argument("--keep-last", type=whole(1), default=None, help="keep only the N newest checkpoints (default: all)")
    p.add_argument("--holdout", type=finite(0, strict=False), default=0.2, help="fraction of each dataset's episodes held out for validation / eval")
    p.add_argument("--no-progress", action="store_true")
    add_log_level(p, default="info")
    a = p.parse_args(argv)  # numeric options are checked here (type=whole / finite): 0, negative, nan exit 2
    setup_logging(a.log_level, fmt="%(message)s")
    from rhinovla_model.train import TrainOptions, run  # torch: imported only after parsing, so --help stays fast

    kw = {k: v for k, v in vars(a).items() if k not in ("no_progress", "log_level", "log_with")}
    opts = TrainOptions(**kw, log_with=tuple(t.strip() for t in a.log_with.split(",") if t.strip()), progress=not a.no_progress)
    try:
        s = run(opts, builder=build_demo)  # the CLI layer injects the demo builder
    except RhinoVLAError as err:
        print(f"error: {error_text(err)}", file=sys.stderr)
        return 2
    val = s["val"] or {}
    if s["rank"] != 0:  # data parallel: rank 0 reports
        return 0
    if s["first_loss"] is None:
        print(f"run {s['run_dir']}: already at step {s['start']} >= the stop step {s['steps']}; nothing to do")
        return 0
    print(f"run {s['run_dir']}: steps {s['start']} -> {s['steps']}, loss {s['first_loss']:.4f} -> {s['last_loss']:.4f}, "
          f"{s['s_per_step']:.3f} s/step, checkpoint {s['checkpoint']}")
    if val:
        mae = ", ".join(f"{g} {v:.3f}" for g, v in val["val_mae"].items())
        print(f"validation ({val.get('on', 'mixture draws')}): masked FM loss {val['val_loss']:.4f}; MAE (normalized) per group: {mae}")
    print(f"held out of training: {s['holdout']['held_out_episodes']} (episodes per dataset); "
          f"judge the run with: rhinovla-train eval {s['run_dir']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
