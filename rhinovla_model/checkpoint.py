"""Checkpoints: safetensors for every tensor, JSON for the rest; written whole or not at all.

    RUN_DIR/checkpoints/step_000050/
        model.safetensors      weights (the frozen Qwen3-VL base is left out when it came from --vlm-path)
        ema.safetensors        EMA of the trainable weights (rhinovla_model.ema; absent when the run keeps none)
        optimizer.safetensors  AdamW exp_avg / exp_avg_sq / step per parameter name
        trainer_state.json     step, sampler state, mode (pre / post-train instance), mixture summary
        config.json            ModelConfig.to_dict() + instance_ids + vlm_path
        norm_stats.json        normalization mode, per-instance stats and action/state masks, views, horizon
    RUN_DIR/checkpoints/LATEST  name of the newest complete checkpoint

A checkpoint is written into a hidden sibling and renamed into place, so a killed run never
leaves a half checkpoint. Loading reads only safetensors and JSON (no pickle); a damaged file
raises CheckpointError naming it.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch

from rhinovla_data.contract.atomic import staging_dir, swap_into_place, write_text_atomic
from rhinovla_model.config import ConfigError, ModelConfig
from rhinovla_model.errors import CheckpointError, ModelError

FORMAT = "rhinovla-checkpoint/1"
FILES = ("model.safetensors", "optimizer.safetensors", "trainer_state.json", "config.json", "norm_stats.json")


def _save_tensors(tensors: dict[str, torch.Tensor], path: Path, meta: dict[str, str]) -> None:
    from safetensors.torch import save_file

    save_file({k: v.detach().to("cpu").contiguous().clone() for k, v in tensors.items()}, str(path), metadata=meta)


CHECKPOINT = ("a checkpoint", "the checkpoint is damaged, use an earlier one")  # (what holds the files, what to do)


def load_tensors(path: Path, *, error: type[ModelError] = CheckpointError, where: tuple[str, str] = CHECKPOINT,
                 files: tuple[str, ...] = FILES) -> dict[str, torch.Tensor]:
    """The tensors of a safetensors file; the error names the path, what holds which files, and what to do."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    holder, fix = where
    if not path.is_file():
        raise error(f"{path}: missing (rule: {holder} holds {', '.join(files)})")
    try:
        return load_file(str(path))
    except (SafetensorError, OSError, ValueError, RuntimeError) as err:
        raise error(f"{path}: not a readable safetensors file ({err}); {fix}") from err


def read_file_json(path: Path, *, error: type[ModelError] = CheckpointError, where: tuple[str, str] = CHECKPOINT,
                   files: tuple[str, ...] = FILES) -> Any:
    holder, fix = where
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as err:
        raise error(f"{path}: missing (rule: {holder} holds {', '.join(files)})") from err
    except ValueError as err:
        raise error(f"{path}: not valid JSON ({err}); {fix}") from err


def model_tensors(model, vlm_from_path: bool) -> dict[str, torch.Tensor]:
    sd = model.state_dict()
    if vlm_from_path:  # the frozen base comes from --vlm-path; keep its LoRA only
        sd = {k: v for k, v in sd.items() if not k.startswith("backbone.") or "lora_" in k}
    return sd


def optimizer_tensors(opt: torch.optim.Optimizer, names: list[str]) -> dict[str, torch.Tensor]:
    params = [p for g in opt.param_groups for p in g["params"]]
    assert len(params) == len(names), f"{len(params)} optimizer params vs {len(names)} names"
    out = {}
    for name, p in zip(names, params, strict=True):
        for k, v in opt.state.get(p, {}).items():
            out[f"{name}::{k}"] = v if torch.is_tensor(v) else torch.tensor(v)
    return out


def load_optimizer(opt: torch.optim.Optimizer, names: list[str], tensors: dict[str, torch.Tensor], where: Path) -> None:
    params = [p for g in opt.param_groups for p in g["params"]]
    saved = {k.split("::")[0] for k in tensors}
    if saved - set(names):
        raise CheckpointError(f"{where}: optimizer state for parameters this run does not train: {sorted(saved - set(names))[:5]}")
    for name, p in zip(names, params, strict=True):
        st = {k.split("::")[1]: v for k, v in tensors.items() if k.split("::")[0] == name}
        if st:
            opt.state[p] = {k: v.to(p.device) if k != "step" else v for k, v in st.items()}


def save_checkpoint(run_dir: Path, step: int, *, model, optimizer, opt_names, trainer_state, config, norm_stats, vlm_from_path,
                    ema: dict[str, torch.Tensor] | None = None, keep_last: int | None = None) -> Path:
    """Write checkpoints/step_N whole (staged, then renamed), point LATEST at it, then keep only the `keep_last`
    newest step_* dirs (None: all)."""
    ckdir = Path(run_dir) / "checkpoints"
    ckdir.mkdir(parents=True, exist_ok=True)
    name = f"step_{step:06d}"
    final = ckdir / name
    tmp = staging_dir(final)
    tmp.mkdir()
    meta = {"format": FORMAT, "preset": config["model"]["preset"], "step": str(step)}
    _save_tensors(model_tensors(model, vlm_from_path), tmp / "model.safetensors", meta)
    _save_tensors(optimizer_tensors(optimizer, opt_names), tmp / "optimizer.safetensors", meta)
    if ema is not None:
        _save_tensors(ema, tmp / "ema.safetensors", meta)
    for fname, obj in (("trainer_state.json", trainer_state), ("config.json", config), ("norm_stats.json", norm_stats)):
        (tmp / fname).write_text(json.dumps(obj, indent=1), encoding="utf-8")
    swap_into_place(tmp, final)
    write_text_atomic(ckdir / "LATEST", name)
    if keep_last is not None:  # zero-padded names: sorted by name = by step; the one just written is the newest
        import shutil

        for old in sorted(p for p in ckdir.glob("step_*") if p.is_dir())[:-keep_last]:
            if old.name != name:
                shutil.rmtree(old)
    return final


def resolve_checkpoint(path: str | Path) -> Path:
    """A run dir (its LATEST checkpoint) or a checkpoint dir -> the checkpoint dir."""
    p = Path(path)
    if (p / "config.json").is_file() and (p / "model.safetensors").exists():
        return p
    latest = p / "checkpoints" / "LATEST"
    if latest.is_file():
        c = p / "checkpoints" / latest.read_text(encoding="utf-8").strip()
        if c.is_dir():
            return c
    raise CheckpointError(f"{p}: no checkpoint (expected a checkpoint dir with config.json, or a run dir with checkpoints/LATEST)")


def model_config(doc: dict[str, Any], where: Path, *, error: type[ModelError] = CheckpointError) -> ModelConfig:
    """The ModelConfig stored under `model` in a config.json (checkpoint or deploy artifact)."""
    try:
        return ModelConfig.from_dict(doc["model"])
    except (ConfigError, KeyError, TypeError) as err:
        raise error(f"{where}: bad model config ({err})") from err


def read_config(ckpt: Path, expect_preset: str | None = None) -> tuple[ModelConfig, dict[str, Any]]:
    doc = read_file_json(ckpt / "config.json")
    if doc.get("format") != FORMAT:
        raise CheckpointError(f"{ckpt / 'config.json'}: format {doc.get('format')!r}, expected {FORMAT!r}")
    cfg = model_config(doc, ckpt / "config.json")
    if expect_preset is not None and cfg.preset != expect_preset:
        raise CheckpointError(
            f"{ckpt}: checkpoint is preset {cfg.preset!r}, this run is preset {expect_preset!r} "
            "(rule: a checkpoint resumes / loads only into the preset that wrote it)"
        )
    return cfg, doc


def read_json(ckpt: Path, name: str) -> Any:
    return read_file_json(Path(ckpt) / name)


def load_model_weights(model, ckpt: Path, vlm_from_path: bool, *, ema: bool = False) -> str:
    """Load the checkpoint's weights; with `ema`, its EMA weights (ema.safetensors) over the trainable ones when
    it has them. Returns which were loaded: "ema" or "raw"."""
    tensors = load_tensors(ckpt / "model.safetensors")
    want = model_tensors(model, vlm_from_path)
    missing, unexpected = sorted(set(want) - set(tensors)), sorted(set(tensors) - set(want))
    bad_shape = [k for k in set(want) & set(tensors) if tuple(want[k].shape) != tuple(tensors[k].shape)]
    if missing or unexpected or bad_shape:
        raise CheckpointError(
            f"{ckpt / 'model.safetensors'}: does not fit this model: missing {missing[:4]}, unexpected {unexpected[:4]}, "
            f"shape mismatch {[(k, tuple(tensors[k].shape), tuple(want[k].shape)) for k in bad_shape[:3]]}"
        )
    model.load_state_dict(tensors, strict=False)
    if not ema or not (Path(ckpt) / "ema.safetensors").is_file():
        return "raw"
    avg = load_tensors(Path(ckpt) / "ema.safetensors")
    params = dict(model.named_parameters())
    bad = sorted(k for k in avg if k not in params or tuple(params[k].shape) != tuple(avg[k].shape))
    if bad:
        raise CheckpointError(f"{ckpt / 'ema.safetensors'}: does not fit this model: {bad[:4]} (rule: EMA of the run's trainable weights)")
    with torch.no_grad():
        for k, v in avg.items():
            params[k].copy_(v.to(params[k].dtype))
    return "ema"
