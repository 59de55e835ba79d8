"""Build the deploy graph of one robot: merge its adapters, quantize W8A16, check against the float model.

    report = quantize_run("out/runs/tiny-...", instance_id=0, out_dir="out/deploy/g1")
    report = quantize_model(RhinoVLA(get_preset("tiny"), (0, 1)), 0, "out/deploy/demo")   # any RhinoVLA

Steps: (1) fold the VLM LoRA (peft) into the text projections and the robot's instance LoRA into the
expert MLP (`ActionExpert.merged`): every robot then runs the same adapter-free graph; (2) keep that
merged float model as the reference; (3) `quantize_` every nn.Linear of the vision encoder, the
backbone's text layers and the expert with W8A16Config; (4) sample actions from both on fixed
inputs (the same noise, `steps` Euler steps) and report MAE / max error per slot group, weight bytes
before/after and timing; (5) write DEPLOY_DIR/model.safetensors (int8 weights + scales),
DEPLOY_DIR/quant_report.json and config.json (model config, instance, vlm_path, W8A16 config) and, when
quantized from a run, the run's norm_stats.json (what RhinoVLAPolicy needs to put actions in robot
units); the directory is built under a hidden name and renamed into place, never over an existing
one unless overwrite=True. rhinovla_model.artifact.load_deploy_model reads it back.
"""

from __future__ import annotations

import copy
import json
import shutil
import statistics
import time
from pathlib import Path
from typing import Any

import torch
from torch import nn

from rhinovla_deploy.errors import DeployError
from rhinovla_deploy.quant import W8A16Config, W8A16Linear, quantize_, weight_bytes
from rhinovla_model.artifact import FORMAT, merge_vlm_lora

QUANT_PREFIXES = ("backbone.vlm.visual.", "backbone.vlm.language_model.layers.", "expert.")


def merged_model(model, instance_id: int):
    """A float copy with the VLM LoRA and instance `instance_id`'s adapter folded in (the deploy graph)."""
    m = copy.deepcopy(model).eval()
    merge_vlm_lora(m)
    m.expert = m.expert.merged(instance_id)
    return m


def fixed_batch(model, instance_id: int, n_views: int = 3, seed: int = 0) -> dict[str, Any]:
    """One observation of random pixels/state, all non-reserved slots active (deterministic in `seed`)."""
    from rhinovla_data.contract.schema import view_registry
    from rhinovla_model.masks import reserved_mask

    g = torch.Generator().manual_seed(seed)
    cfg, reg = model.cfg, view_registry()
    s, k = cfg.image_size, cfg.expert.slot_dim
    tags = [("head", "rgb"), ("left_wrist", "rgb"), ("right_wrist", "rgb")][:n_views]
    active = ~reserved_mask()
    return {
        "state": torch.where(active, torch.randn(k, generator=g), torch.zeros(()))[None],
        "state_mask": active[None].clone(),
        "action_mask": active[None].clone(),
        "images": {reg.feature_key(r, mo): torch.randint(0, 256, (1, 3, s, s), generator=g, dtype=torch.uint8) for r, mo in tags},
        "view_tags": [tags],
        "prompt": [reg.render_prompt("pick up the cup", tags)],
        "instance_id": torch.tensor([instance_id]),
    }


def _sample(model, batch, steps: int, noise: torch.Tensor) -> torch.Tensor:
    from rhinovla_model.loss import sample_actions

    with torch.no_grad():
        return sample_actions(model, batch, steps, noise=noise.clone())[0]  # (H, 72)


def _time(fn, repeats: int) -> float:
    fn()  # warm-up
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts) * 1e3


def group_errors(ref: torch.Tensor, got: torch.Tensor, active: torch.Tensor) -> dict[str, dict[str, float]]:
    """Per slot group of the 72-D space: MAE and max |error| over the chunk's active slots."""
    from rhinovla_data.contract.schema import slot_space

    out = {}
    err = (got.float() - ref.float()).abs()  # (H, 72)
    for group in dict.fromkeys(s.group for s in slot_space().slots):
        idx = [i for i in slot_space().group_indices(group) if bool(active[i])]
        if not idx:
            continue
        e = err[:, idx]
        out[group] = {"mae": float(e.mean()), "max": float(e.max()), "ref_abs_mean": float(ref[:, idx].abs().mean())}
    return out


def quantize_model(model, instance_id: int, out_dir: str | Path | None = None, *, steps: int = 5, n_views: int = 3,
                   seed: int = 0, repeats: int = 3, overwrite: bool = False, config: W8A16Config | None = None,
                   source: str = "", norm_stats: dict[str, Any] | None = None) -> tuple[nn.Module, dict[str, Any]]:
    """(quantized merged model, report); writes DEPLOY_DIR when out_dir is given (with `norm_stats` as
    norm_stats.json when given: the run's statistics, so the artifact loads as a policy)."""
    config = config or W8A16Config()
    if instance_id not in model.instance_ids:
        raise DeployError(f"--instance {instance_id}: no adapter for it in this model (instances: {list(model.instance_ids)})")
    out = None if out_dir is None else Path(out_dir)
    if out is not None and out.exists() and not overwrite:
        raise DeployError(f"{out} exists; refusing to write over it (pass --overwrite)")
    ref = merged_model(model, instance_id)
    q = copy.deepcopy(ref)
    before = weight_bytes(q)
    quantize_(q, config, filter_fn=lambda n, m: n.startswith(QUANT_PREFIXES))
    after = weight_bytes(q)
    n_q = sum(isinstance(m, W8A16Linear) for m in q.modules())
    batch = fixed_batch(ref, instance_id, n_views, seed)
    noise = torch.randn(1, ref.cfg.expert.horizon, ref.cfg.expert.slot_dim, generator=torch.Generator().manual_seed(seed + 1))
    a_ref, a_q = _sample(ref, batch, steps, noise), _sample(q, batch, steps, noise)
    active = batch["action_mask"][0]
    err = (a_q - a_ref).abs()[:, active]
    report = {
        "format": FORMAT,
        "source": source,
        "instance_id": instance_id,
        "preset": ref.cfg.preset,
        "quantization": {"scheme": "W8A16", "weights": "int8, symmetric, per output channel", "activations": str(config.act_dtype),
                         "kernels": kernel_plan(q, config), "quantized_linears": n_q,
                         "scope": list(QUANT_PREFIXES)},
        "weight_bytes": {"before": before["total"], "after": after["total"], "ratio": after["total"] / max(before["total"], 1),
                         "left_fp16": after["fp16_linear_bytes"]},
        "action_error": {"steps": steps, "views": n_views, "seed": seed, "mae": float(err.mean()), "max": float(err.max()),
                         "per_group": group_errors(a_ref, a_q, active)},
        "timing_ms": {"float_merged": _time(lambda: _sample(ref, batch, steps, noise), repeats),
                      "w8a16": _time(lambda: _sample(q, batch, steps, noise), repeats),
                      "repeats": repeats, "note": "median wall time of one sample_actions call on this CPU"},
    }
    if out is not None:
        _write(q, report, out, overwrite, _deploy_config(q, report["instance_id"], config), norm_stats)
    return q, report


def _deploy_config(q: nn.Module, instance_id: int, config: W8A16Config) -> dict[str, Any]:
    """config.json of DEPLOY_DIR: what rhinovla_model.artifact needs to rebuild the graph."""
    return {"format": FORMAT, "model": q.cfg.to_dict(), "instance_id": instance_id, "vlm_path": q.backbone.vlm_path,
            "w8a16": config.to_dict()}


def kernel_plan(q: nn.Module, config: W8A16Config) -> str:
    """One line: which kernels the quantized layers run on this machine (rhinovla_model.w8a16.choose_kernel)."""
    if config.reference:
        return "reference (whole weight dequantized per call)"
    gemv = sum(m.fused for m in q.modules() if isinstance(m, W8A16Linear))
    return (f"gemv (torch._weight_int8pack_mm) for M <= {config.gemv_max_rows} rows on {gemv} layers with K*N >= "
            f"{config.gemv_min_weight}; tiles ({config.tile_elems} weight elements dequantized at a time into one reused per-thread "
            "workspace, dense GEMM) otherwise")


def _write(q: nn.Module, report: dict, out: Path, overwrite: bool, config_doc: dict, norm_stats: dict | None) -> None:
    from safetensors.torch import save_file

    tmp = out.parent / f".{out.name}.tmp"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    tensors, seen = {}, set()
    for k, v in q.state_dict().items():
        if v.device.type == "meta":
            continue
        key = (v.data_ptr(), v.dtype, tuple(v.shape))
        if key in seen:  # tied weights: stored once
            continue
        seen.add(key)
        tensors[k] = v.detach().contiguous().clone()
    save_file(tensors, str(tmp / "model.safetensors"), metadata={"format": FORMAT, "scheme": "W8A16"})
    (tmp / "quant_report.json").write_text(json.dumps(report, indent=2), encoding="utf-8")
    (tmp / "config.json").write_text(json.dumps(config_doc, indent=2), encoding="utf-8")
    if norm_stats is not None:
        (tmp / "norm_stats.json").write_text(json.dumps(norm_stats, indent=1), encoding="utf-8")
    if out.exists() and overwrite:
        shutil.rmtree(out)
    tmp.replace(out)


def quantize_run(run_dir: str | Path, instance_id: int, out_dir: str | Path, *, ema: bool = True, **kw) -> dict[str, Any]:
    """Load a rhinovla_model run dir / checkpoint (its LATEST checkpoint; its EMA weights when it has them,
    unless ema=False) and quantize it for `instance_id`; the checkpoint's norm_stats.json is carried into DEPLOY_DIR."""
    from rhinovla_model import checkpoint as ck
    from rhinovla_model.errors import ModelError
    from rhinovla_model.model import RhinoVLA

    try:
        ckpt = ck.resolve_checkpoint(run_dir)
        cfg, doc = ck.read_config(ckpt)
        vlm = doc.get("vlm_path")
        model = RhinoVLA(cfg, tuple(doc["instance_ids"]), vlm)
        which = ck.load_model_weights(model, ckpt, vlm_from_path=vlm is not None, ema=ema)
        norm_stats = ck.read_json(ckpt, "norm_stats.json")
    except ModelError as err:
        raise DeployError(f"{run_dir}: cannot load the run: {err}") from err
    _, report = quantize_model(model, instance_id, out_dir, source=f"{ckpt} ({which} weights)", norm_stats=norm_stats, **kw)
    return report
