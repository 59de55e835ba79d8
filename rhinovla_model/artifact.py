"""Load a quantized deploy artifact (what `rhinovla-deploy quantize` writes) back into a runnable model.

    model, doc = load_deploy_model("out/deploy/g1")            # merged graph with W8A16Linear layers
    norm = read_norm_stats("out/deploy/g1", doc["instance_id"])  # the run's norm_stats.json, carried over

DEPLOY_DIR holds model.safetensors (int8 `qweight` + `scales` per quantized Linear, every other tensor
as is), config.json ({"format", "model", "instance_id", "vlm_path", "w8a16"}), quant_report.json and,
when quantized from a run, that run's norm_stats.json. The graph is rebuilt the way quantize_model
built it: RhinoVLA(cfg, (instance,)) with the VLM LoRA and the instance adapter merged away, and every
nn.Linear that has NAME.qweight in the file replaced by a W8A16Linear holding those int8 weights (its kernel
chosen by the shape of each call, never a whole dequantized float copy); then every stored tensor is loaded strictly.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import torch
from torch import nn

from rhinovla_model import checkpoint as ck
from rhinovla_model.errors import ArtifactError
from rhinovla_model.w8a16 import K_ALIGN, W8A16Config, W8A16Linear

FORMAT = "rhinovla-deploy/1"
NORM_KEYS = ("normalization", "views", "image_size", "instances")
QUANTIZE_HINT = "rhinovla-deploy quantize RUN_DIR --instance I --out DIR"


ARTIFACT = ("a deploy artifact", "the deploy artifact is damaged, quantize again")
ARTIFACT_FILES = ("model.safetensors", "config.json", "quant_report.json")


def read_json(path: Path) -> Any:
    return ck.read_file_json(path, error=ArtifactError, where=ARTIFACT, files=ARTIFACT_FILES)


def read_deploy_config(deploy_dir: Path, preset: str | None = None) -> tuple[Any, dict[str, Any]]:
    """(ModelConfig, config.json) of DEPLOY_DIR; `preset`, when given, must be the artifact's."""
    where = deploy_dir / "config.json"
    doc = read_json(where)
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise ArtifactError(f"{where}: format {doc.get('format') if isinstance(doc, dict) else None!r}, expected {FORMAT!r}")
    missing = [k for k in ("model", "instance_id") if k not in doc]
    if missing:
        raise ArtifactError(f"{where}: lacks {missing} (rule: {FORMAT} config.json names the model config and the instance it serves)")
    cfg = ck.model_config(doc, where, error=ArtifactError)
    if preset is not None and cfg.preset != preset:
        raise ArtifactError(f"{deploy_dir}: artifact is preset {cfg.preset!r}, expected preset {preset!r} "
                          "(rule: an artifact loads only as the preset that wrote it)")
    return cfg, doc


def read_norm_stats(deploy_dir: str | Path, instance_id: int) -> dict[str, Any]:
    """The run's norm_stats.json carried into DEPLOY_DIR; refuses one without `instance_id`'s statistics."""
    where = Path(deploy_dir) / "norm_stats.json"
    if not where.is_file():
        raise ArtifactError(f"{where}: missing; without the run's normalization statistics the actions cannot be put in "
                          f"robot units (rule: `{QUANTIZE_HINT}` carries the run's norm_stats.json; a --demo artifact has none)")
    doc = read_json(where)
    lacks = [k for k in NORM_KEYS if not isinstance(doc, dict) or k not in doc]
    if lacks:
        raise ArtifactError(f"{where}: lacks {lacks} (rule: norm_stats.json as a training checkpoint writes it: {', '.join(NORM_KEYS)})")
    if str(instance_id) not in doc["instances"]:
        raise ArtifactError(f"{where}: no statistics for instance {instance_id}, the robot this artifact serves "
                          f"(instances with statistics: {sorted(doc['instances'])}; rule: quantize an instance the run trained on)")
    return doc


def load_tensors(path: Path) -> dict[str, torch.Tensor]:
    return ck.load_tensors(path, error=ArtifactError, where=ARTIFACT, files=ARTIFACT_FILES)


def merge_vlm_lora(model: nn.Module) -> int:
    """Fold every peft LoRA layer into its base Linear and put the base back in its place; returns how many."""
    try:
        from peft.tuners.lora import LoraLayer
    except ImportError:  # no peft: no VLM LoRA to merge
        return 0
    layers = [(n, m) for n, m in model.named_modules() if isinstance(m, LoraLayer)]
    for name, mod in layers:
        mod.merge()
        parent_name, _, leaf = name.rpartition(".")
        setattr(model.get_submodule(parent_name) if parent_name else model, leaf, mod.get_base_layer())
    return len(layers)


def rebuild_graph(cfg, instance_id: int, vlm_path: str | None) -> nn.Module:
    """The float deploy graph of one robot, random weights: VLM LoRA folded, instance adapter merged."""
    from rhinovla_model.model import RhinoVLA

    if cfg.tokenizer != "bytes" and vlm_path is None:
        raise ArtifactError(f"preset {cfg.preset!r} needs the Qwen3-VL tokenizer: config.json has no vlm_path; pass vlm_path=DIR")
    model = RhinoVLA(cfg, (instance_id,), vlm_path, meta=vlm_path is not None)  # meta: the VLM's structure only, no weights read
    merge_vlm_lora(model)
    model.expert = model.expert.merged(instance_id)
    return model.eval()


def install_w8a16(model: nn.Module, tensors: dict[str, torch.Tensor], config: W8A16Config, where: Path) -> int:
    """Replace, in place, every nn.Linear whose NAME.qweight is in `tensors` by a W8A16Linear of those int8 weights."""
    n = 0
    for name, mod in list(model.named_modules()):
        q, s = tensors.get(f"{name}.qweight"), tensors.get(f"{name}.scales")
        if not isinstance(mod, nn.Linear) or q is None:
            continue
        k_pad = mod.in_features + (-mod.in_features % K_ALIGN)
        if s is None or q.dtype != torch.int8 or tuple(q.shape) != (mod.out_features, k_pad) or tuple(s.shape) != (mod.out_features,):
            raise ArtifactError(
                f"{where}: {name}.qweight {q.dtype} {tuple(q.shape)} / scales {None if s is None else tuple(s.shape)} do not fit "
                f"Linear(in={mod.in_features}, out={mod.out_features}) (rule: int8 (out, in padded to {K_ALIGN}) and (out,) scales)"
            )
        parent_name, _, leaf = name.rpartition(".")
        parent = model.get_submodule(parent_name) if parent_name else model
        setattr(parent, leaf, W8A16Linear(q[:, : mod.in_features], s.float(), mod.bias, config))  # (out, in) int8
        n += 1
    return n


def _tie_groups(sd: dict[str, torch.Tensor]) -> dict[str, tuple]:
    """key -> storage identity, as the writer dedups tied tensors (stored once under one of their names)."""
    return {k: (v.data_ptr(), v.dtype, tuple(v.shape)) for k, v in sd.items() if v.numel()}


def load_strict(model: nn.Module, tensors: dict[str, torch.Tensor], where: Path) -> None:
    """Load every stored tensor; refuse a missing (untied, non-empty), unexpected or mis-shaped one."""
    want = model.state_dict()
    ident = _tie_groups(want)
    stored = {ident[k] for k in tensors if k in ident}
    missing = sorted(k for k in want if k not in tensors and k in ident and ident[k] not in stored)
    unexpected = sorted(set(tensors) - set(want))
    bad = sorted(k for k in set(want) & set(tensors) if tuple(want[k].shape) != tuple(tensors[k].shape))
    if missing or unexpected or bad:
        raise ArtifactError(
            f"{where}: does not fit the deploy graph of its config.json: missing {missing[:4]}, unexpected {unexpected[:4]}, "
            f"shape mismatch {[(k, tuple(tensors[k].shape), tuple(want[k].shape)) for k in bad[:3]]} "
            f"(rule: load an artifact written by `{QUANTIZE_HINT}` with this toolkit version)"
        )
    model.load_state_dict(tensors, strict=False)


def w8a16_config(doc: dict[str, Any], where: Path) -> W8A16Config:
    """The artifact's W8A16Config; keys it lacks (older artifacts) take W8A16Config's defaults."""
    q = dict(doc.get("w8a16", {}))
    dtype = getattr(torch, str(q.pop("act_dtype", "bfloat16")), None)
    if not isinstance(dtype, torch.dtype):
        raise ArtifactError(f"{where}: w8a16.act_dtype {doc['w8a16'].get('act_dtype')!r} is not a torch dtype (e.g. 'bfloat16')")
    known = {f.name for f in dataclasses.fields(W8A16Config)} - {"act_dtype"}
    unknown = sorted(set(q) - known)
    if unknown:
        raise ArtifactError(f"{where}: w8a16 has unknown keys {unknown} (known: act_dtype, {', '.join(sorted(known))})")
    return W8A16Config(act_dtype=dtype, **q)


def load_deploy_model(deploy_dir: str | Path, *, preset: str | None = None, vlm_path: str | None = None) -> tuple[nn.Module, dict]:
    """(merged W8A16 RhinoVLA in eval mode, config.json) of DEPLOY_DIR; `vlm_path` overrides config.json's."""
    d = Path(deploy_dir)
    cfg, doc = read_deploy_config(d, preset)
    tensors = load_tensors(d / "model.safetensors")
    model = rebuild_graph(cfg, int(doc["instance_id"]), vlm_path or doc.get("vlm_path"))
    n = install_w8a16(model, tensors, w8a16_config(doc, d / "config.json"), d / "model.safetensors")
    if n == 0:
        raise ArtifactError(f"{d / 'model.safetensors'}: no quantized Linear (no NAME.qweight tensors); not a W8A16 artifact")
    load_strict(model, tensors, d / "model.safetensors")
    return model.eval(), doc
