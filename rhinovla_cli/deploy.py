"""`rhinovla-deploy`: emulate latency on edge hardware, calibrate a local profile, measure the real model, quantize.

Examples:
    rhinovla-deploy emulate --hardware r1 --model rhinovla --ladder --json r1.json --plot r1.png
    rhinovla-deploy emulate --hardware orin --model pi05 --stack eager --optimizations none --json pi05_orin.json
    rhinovla-deploy emulate --kernel up_proj --model pi05 --hardware r1 --json K.json     # W16A16 vs W8A16, one GEMM
    rhinovla-deploy calibrate --hardware local                  # microbenchmarks -> ~/.cache/rhinovla/hardware/local.yaml
    rhinovla-deploy emulate --hardware local --model rhinovla --preset small --json small.json
    rhinovla-deploy measure --preset small --hardware local --json measured.json   # real forward passes vs the prediction
    rhinovla-deploy measure --checkpoint out/runs/tiny-0001 --json run.json        # a run, or its deploy artifact (same inputs)
    rhinovla-deploy calibrate --hardware local --device cuda && rhinovla-deploy measure --preset small --hardware local --device cuda
    rhinovla-deploy quantize out/runs/tiny-0001 --instance 0 --out out/deploy/g1
    rhinovla-deploy quantize --demo --instance 0 --out out/deploy/demo     # tiny random model, no run needed

Exit status: 0 on success, 2 on bad input (unknown hardware/model/optimization, invalid spec, ...).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from rhinovla_cli.common import add_log_level, setup_logging, stops_on_signals
from rhinovla_data.contract.errors import RhinoVLAError


def _write_json(path: str | None, doc: dict) -> None:
    if path:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps(doc, indent=2), encoding="utf-8")


def _emulate(a) -> int:
    from rhinovla_deploy.emulator import emulate
    from rhinovla_deploy.errors import DeployError
    from rhinovla_deploy.hardware import load_hardware
    from rhinovla_deploy.report import markdown, plot

    hw = load_hardware(a.hardware)
    model = a.model
    prompt = a.prompt_tokens
    if a.preset:
        if a.model != "rhinovla":
            raise DeployError(f"--preset {a.preset}: model sizes are rhinovla_model's (--model rhinovla), not {a.model!r}")
        from rhinovla_deploy.measure import prompt_tokens_of
        from rhinovla_deploy.sizes import get_size

        model = get_size(a.preset)
        prompt = prompt if prompt is not None else (prompt_tokens_of(model) if model.tokenizer == "bytes" else None)
    if a.kernel:
        from rhinovla_deploy.kernel import kernel_report

        rep = kernel_report(model, hw, a.kernel, stack=a.stack, views=a.views, prompt_tokens=prompt)
        _write_json(a.json, rep)
        w16, w8 = rep["w16a16"], rep["w8a16"]
        print(f"{rep['kernel']} on {rep['hardware']} ({rep['stack']}), M x K x N = {rep['shape']['m']} x {rep['shape']['k']} x "
              f"{rep['shape']['n']} ({rep['gflop']:.1f} GFLOP)")
        print("| kernel | time (us) | compute (us) | memory (us) | bound | utilisation |\n|---|---|---|---|---|---|")
        for k, r in (("W16A16", w16), ("W8A16", w8)):
            print(f"| {k} | {r['time_us']:.1f} | {r['compute_us']:.1f} | {r['memory_us']:.1f} | {r['bound']} | {100 * r['utilisation']:.1f}% |")
        print(f"speed-up W8A16 / W16A16: {rep['speedup']:.3f}x; assumed numbers: {', '.join(rep['assumed']) or 'none'}")
        return 0
    if not a.json:
        raise DeployError("emulate: --json FILE is required (the report)")
    rep = emulate(model, hw, stack=a.stack, steps=a.steps, views=a.views, horizon=a.horizon, prompt_tokens=prompt,
                  dtype=a.dtype, optimizations=a.optimizations, ladder=a.ladder)
    _write_json(a.json, rep)
    md = markdown(rep, hw.info.get("leave_one_out_ms"))
    if a.markdown:
        Path(a.markdown).write_text(md, encoding="utf-8")
    if a.plot:
        plot(rep, a.plot)
    print(md)
    return 0


def _calibrate(a) -> int:
    from rhinovla_deploy.errors import DeployError
    from rhinovla_deploy.hardware import user_dir

    if a.hardware == "r1":
        from rhinovla_deploy.calibrate import main

        main(["--write"] if a.write else [])
        return 0
    if a.hardware != "local":
        raise DeployError(f"calibrate --hardware {a.hardware!r}: only `local` (this machine's microbenchmarks) or `r1` "
                          "(the fit to the paper's named figures)")
    from rhinovla_deploy.local import calibrate_local

    out = Path(a.out) if a.out else user_dir() / "local.yaml"
    doc, mb = calibrate_local(device=a.device, dtype=a.dtype, out=out, quick=a.quick, repeats=a.repeats, threads=a.threads)
    st = doc["stacks"]["eager"]
    print(f"wrote {out}")
    print(f"DRAM read {mb['dram_gbs']:.1f} GB/s, in cache {mb['cache_gbs']:.1f} GB/s, LLC {mb['llc_bytes'] / 2 ** 20:.1f} MiB, "
          f"matrix peak {doc['fp16_tflops']['value'] * 1e3:.1f} GFLOP/s ({a.dtype}), host dispatch {mb['op_us']:.1f} us/call")
    print(f"GEMM curve: e_max {st['gemm_efficiency_max']['value']:.3f}, rows_half {st['gemm_rows_half']['value']:.1f}, "
          f"weight_half {st['gemm_weight_half']['value']:.0f}, overlap loss {st['gemm_overlap_loss']['value']:.2f}; "
          f"SDPA e_max {st['attention_efficiency']['value']:.3f}")
    return 0


def _measure(a) -> int:
    from rhinovla_deploy.errors import DeployError
    from rhinovla_deploy.measure import measure_checkpoint, measure_size
    from rhinovla_deploy.report import comparison_markdown
    from rhinovla_deploy.validate import predict_size, rows_of

    if a.checkpoint and a.preset:
        raise DeployError("measure: give --preset SIZE or --checkpoint DIR, not both")
    if a.checkpoint:
        meas = measure_checkpoint(a.checkpoint, device=a.device, steps=a.steps, repeats=a.repeats, threads=a.threads)
        print(f"{meas['kind']}: {meas['source']}" + (f"; W8A16 kernels: {meas['w8a16_kernels']}" if "w8a16_kernels" in meas else ""))
    else:
        meas = measure_size(a.preset or "tiny", device=a.device, steps=a.steps, repeats=a.repeats, threads=a.threads)
    doc = {"measured": meas}
    if a.hardware and "w8a16_kernels" in meas:
        print("note: no prediction for a W8A16 artifact (the local profile has no curve of its shape-chosen kernels)")
    elif a.hardware:
        from rhinovla_deploy.emulator import emulate

        size = a.preset or meas["preset"]
        if a.checkpoint:
            from rhinovla_model import checkpoint as ck

            cfg, _ = ck.read_config(ck.resolve_checkpoint(a.checkpoint))
            pred = emulate(cfg, a.hardware, stack="eager", steps=a.steps, prompt_tokens=meas["prompt_tokens"])
        else:
            pred = predict_size(size, a.hardware, steps=a.steps, prompt_tokens=meas["prompt_tokens"])
        doc["rows"] = rows_of(size, pred, meas)
        doc["predicted"] = pred["measurable"]
        print(comparison_markdown(doc["rows"]))
    else:
        print("| stage | measured (ms) | spread |\n|---|---|---|")
        for k, v in meas["stages"].items():
            print(f"| {k} | {v:.2f} | {100 * meas['spread'][k]:.1f}% |")
    _write_json(a.json, doc)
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
    print(f"wrote {a.out}: {rep['quantization']['quantized_linears']} linears W8A16; kernels: {rep['quantization']['kernels']}")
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
    from rhinovla_deploy.sizes import SIZES
    from rhinovla_deploy.stacks import STACKS

    p = argparse.ArgumentParser(prog="rhinovla-deploy", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    e = sub.add_parser("emulate", help="predict per-stage latency on a hardware profile", formatter_class=argparse.RawDescriptionHelpFormatter,
                       description="Trace the model on the meta device (in the deployment dtype) and run the cost model.\n\n"
                                   "  rhinovla-deploy emulate --hardware r1 --model rhinovla --ladder --json r1.json --plot r1.png\n"
                                   "  rhinovla-deploy emulate --kernel up_proj --model pi05 --hardware r1 --json K.json")
    e.add_argument("--hardware", default="r1", help="r1 | orin | local | FILE.yaml (known: schemas/hardware/*.yaml + calibrated)")
    e.add_argument("--model", default="rhinovla", help="rhinovla | pi05 | RUN_DIR")
    e.add_argument("--preset", choices=list(SIZES), help="rhinovla model size (sizes.py; default: full)")
    e.add_argument("--stack", choices=list(STACKS), help="software stack (default: the profile's default_stack)")
    e.add_argument("--dtype", choices=["float32", "float16", "bfloat16"], help="deployment dtype traced (default: the profile's)")
    e.add_argument("--kernel", help="report one VLM GEMM (e.g. up_proj) at its prefill shape, W16A16 vs W8A16")
    e.add_argument("--steps", type=int, default=None, help="denoising steps (default: the model's board setting, rhinovla 5, pi05 10)")
    e.add_argument("--views", type=int, default=None, help="camera views (default 3)")
    e.add_argument("--horizon", type=int, default=None, help="action horizon H (default: rhinovla 30, pi05 50)")
    e.add_argument("--prompt-tokens", type=int, default=None, help="prompt text tokens besides the images (default: rhinovla 32, pi05 200)")
    e.add_argument("--optimizations", default="default", help="default | none | all | comma list of compile, w8a16, parallel_encoding")
    e.add_argument("--ladder", action="store_true", help="also run baseline -> compilation -> mixed precision -> parallel encoding")
    e.add_argument("--json", help="write the report here (required unless --kernel prints only)")
    e.add_argument("--markdown", help="write the markdown tables here")
    e.add_argument("--plot", help="write a PNG: stacked per-stage bars + the ladder")
    e.set_defaults(fn=_emulate)
    c = sub.add_parser("calibrate", help="build the local profile from microbenchmarks (or refit r1)", formatter_class=argparse.RawDescriptionHelpFormatter,
                       description="  rhinovla-deploy calibrate --hardware local [--device cuda] [--out FILE.yaml]\n"
                                   "  rhinovla-deploy calibrate --hardware r1 [--write]   # the fit to the paper's named figures + leave-one-out")
    c.add_argument("--hardware", default="local", help="local | r1")
    c.add_argument("--device", default="cpu", help="cpu | cuda (a CUDA machine: kernels queue behind the host)")
    c.add_argument("--dtype", default="float32", choices=["float32", "float16", "bfloat16"], help="dtype the model runs in")
    c.add_argument("--out", help="where to write the profile (default: $RHINOVLA_HARDWARE_DIR or ~/.cache/rhinovla/hardware/local.yaml)")
    c.add_argument("--quick", action="store_true", help="fewer shapes (CI)")
    c.add_argument("--repeats", type=int, default=5, help="best of N per microbenchmark (default 5)")
    c.add_argument("--threads", type=int, default=1, help="torch threads (default 1: measure and predict with the same)")
    c.add_argument("--write", action="store_true", help="r1: write the fitted values into schemas/hardware/r1.yaml")
    c.set_defaults(fn=_calibrate)
    m = sub.add_parser("measure", help="time the real model's forward passes (vision, prefill, one step, whole)",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       description="  rhinovla-deploy measure --preset small --hardware local --json measured.json\n"
                                   "  rhinovla-deploy measure --checkpoint out/runs/t --json run.json          # a training run\n"
                                   "  rhinovla-deploy measure --checkpoint out/deploy/g1 --json deploy.json   # its W8A16 artifact, same inputs")
    m.add_argument("--preset", default=None, choices=list(SIZES), help="model size (sizes.py; default tiny)")
    m.add_argument("--checkpoint", help="time a training run / checkpoint dir or a deploy artifact instead (same inputs, same JSON)")
    m.add_argument("--hardware", help="also predict with this profile and print predicted / measured / error")
    m.add_argument("--device", default="cpu", help="cpu | cuda")
    m.add_argument("--steps", type=int, default=5, help="denoising steps (default 5)")
    m.add_argument("--repeats", type=int, default=7, help="round-robin rounds; the best is kept (default 7)")
    m.add_argument("--threads", type=int, default=1, help="torch threads (default 1, as calibrate)")
    m.add_argument("--json", help="write measured (and predicted) figures here")
    m.set_defaults(fn=_measure)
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


@stops_on_signals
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
