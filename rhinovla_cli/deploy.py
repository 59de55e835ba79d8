"""`rhinovla-deploy`: emulate latency on edge hardware, quantize a run for deployment.

Examples:
    rhinovla-deploy emulate --hardware r1 --model rhinovla --ladder --json r1.json --plot r1.png
    rhinovla-deploy emulate --hardware orin --model pi05 --json pi05_orin.json --markdown pi05_orin.md
    rhinovla-deploy emulate --hardware my_board.yaml --optimizations compile,w8a16 --steps 10 --json out.json
    rhinovla-deploy quantize out/runs/tiny-0001 --instance 0 --out out/deploy/g1
    rhinovla-deploy quantize --demo --instance 0 --out out/deploy/demo     # tiny random model, no run needed

Exit status: 0 on success, 2 on bad input (unknown hardware/model/optimization, invalid spec, ...).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from rhinovla_cli.common import add_log_level, setup_logging
from rhinovla_data.contract.errors import RhinoVLAError


def _emulate(a) -> int:
    from rhinovla_deploy.emulator import emulate
    from rhinovla_deploy.report import markdown, plot

    rep = emulate(a.model, a.hardware, steps=a.steps, views=a.views, horizon=a.horizon, prompt_tokens=a.prompt_tokens,
                  optimizations=a.optimizations, ladder=a.ladder)
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(rep, indent=2), encoding="utf-8")
    md = markdown(rep)
    if a.markdown:
        Path(a.markdown).write_text(md, encoding="utf-8")
    if a.plot:
        plot(rep, a.plot)
    print(md)
    return 0


def _quantize(a) -> int:
    from rhinovla_deploy.deploy import quantize_model, quantize_run

    kw = dict(steps=a.steps, n_views=a.views, overwrite=a.overwrite)
    if a.demo:
        import torch

        from rhinovla_model.config import get_preset
        from rhinovla_model.model import RhinoVLA

        torch.manual_seed(0)
        model = RhinoVLA(get_preset("tiny"), (0, 1))
        _, rep = quantize_model(model, a.instance, a.out, source="demo: tiny preset, random init", **kw)
    else:
        if a.run_dir is None:
            raise SystemExit("rhinovla-deploy quantize: give RUN_DIR or --demo")
        rep = quantize_run(a.run_dir, a.instance, a.out, **kw)
    wb, ae, t = rep["weight_bytes"], rep["action_error"], rep["timing_ms"]
    print(f"wrote {a.out}: {rep['quantization']['quantized_linears']} linears W8A16 ({rep['quantization']['fused_kernel']})")
    print(f"weight bytes {wb['before']:,} -> {wb['after']:,} ({100 * wb['ratio']:.1f}%)")
    print(f"action error vs float merged model ({ae['steps']} steps): MAE {ae['mae']:.2e}, max {ae['max']:.2e}")
    print("| slot group | MAE | max |\n|---|---|---|")
    for g, e in ae["per_group"].items():
        print(f"| {g} | {e['mae']:.2e} | {e['max']:.2e} |")
    print(f"sample_actions on this CPU: float {t['float_merged']:.1f} ms, w8a16 {t['w8a16']:.1f} ms (median of {t['repeats']})")
    print(_policy_note(a.out, rep["instance_id"]))
    return 0


def _policy_note(out: str, instance_id: int) -> str:
    """Whether DEPLOY_DIR loads as a RhinoVLAPolicy (it needs the run's normalization statistics)."""
    from rhinovla_model.artifact import read_norm_stats
    from rhinovla_model.errors import ArtifactError

    try:
        read_norm_stats(out, instance_id)
    except ArtifactError as err:
        return f"not loadable as a policy: {err}"
    return f"loads as a policy: RhinoVLAPolicy.from_checkpoint({str(out)!r})"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rhinovla-deploy", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    e = sub.add_parser("emulate", help="predict per-stage latency on a hardware spec", formatter_class=argparse.RawDescriptionHelpFormatter,
                       description="Trace the model on the meta device and run the roofline cost model.\n\n"
                                   "  rhinovla-deploy emulate --hardware r1 --model rhinovla --ladder --json r1.json --plot r1.png")
    e.add_argument("--hardware", default="r1", help="r1 | orin | FILE.yaml (known: schemas/hardware/*.yaml)")
    e.add_argument("--model", default="rhinovla", help="rhinovla | pi05 | RUN_DIR")
    e.add_argument("--steps", type=int, default=None, help="denoising steps (default: the model's board setting, rhinovla 5, pi05 10)")
    e.add_argument("--views", type=int, default=None, help="camera views (default 3)")
    e.add_argument("--horizon", type=int, default=None, help="action horizon H (default: rhinovla 30, pi05 50)")
    e.add_argument("--prompt-tokens", type=int, default=None, help="prompt text tokens besides the images (default 32)")
    e.add_argument("--optimizations", default="all", help="none | all | comma list of compile, w8a16, parallel_encoding")
    e.add_argument("--ladder", action="store_true", help="also run baseline -> compilation -> mixed precision -> parallel encoding")
    e.add_argument("--json", required=True, help="write the report here")
    e.add_argument("--markdown", help="write the markdown tables here")
    e.add_argument("--plot", help="write a PNG: stacked per-stage bars + the ladder")
    e.set_defaults(fn=_emulate)
    q = sub.add_parser("quantize", help="merge one robot's adapters and quantize W8A16", formatter_class=argparse.RawDescriptionHelpFormatter,
                       description="  rhinovla-deploy quantize RUN_DIR --instance 0 --out DEPLOY_DIR")
    q.add_argument("run_dir", nargs="?", help="rhinovla_model run dir or checkpoint dir")
    q.add_argument("--instance", type=int, required=True, help="instance_id whose LoRA is merged")
    q.add_argument("--out", required=True, help="DEPLOY_DIR to create (model.safetensors, quant_report.json, config.json)")
    q.add_argument("--steps", type=int, default=5, help="Euler steps of the accuracy check (default 5, the board's)")
    q.add_argument("--views", type=int, default=3, help="views of the fixed check input (default 3)")
    q.add_argument("--demo", action="store_true", help="quantize a tiny randomly initialised RhinoVLA instead of a run")
    q.add_argument("--overwrite", action="store_true", help="replace an existing DEPLOY_DIR")
    q.set_defaults(fn=_quantize)
    return p


def main(argv: list[str] | None = None) -> int:
    p = build_parser()
    add_log_level(p)
    args = p.parse_args(argv)
    setup_logging(args.log_level)
    try:
        return args.fn(args)
    except RhinoVLAError as err:
        print(f"rhinovla-deploy {args.cmd}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
