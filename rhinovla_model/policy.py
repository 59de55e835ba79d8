"""Inference: a trained checkpoint as a policy that maps one observation to an action chunk.

    policy = RhinoVLAPolicy.from_checkpoint("out/runs/tiny-...")      # run dir or checkpoint dir (EMA weights; ema=False: raw)
    actions, action_mask = policy.predict({
        "instance_id": 0,
        "task": "pick up the cup",
        "state": state,                    # (72,) float32 in slot units (rad, m, closed ratio, ...)
        "images": {"observation.images.head_rgb": rgb},   # (H, W, 3) uint8 or (3, H, W); any size
        # optional: "state_mask": (72,) bool (default: the robot's slots seen in training)
        # optional: "action_mask": (72,) bool, the slots the caller wants (default: all the robot's)
    })
    actions       (H, 72) float32 in slot units; masked slots exactly 0
    action_mask   (72,) bool: the slots used = the caller's action_mask AND the robot's action slots
                  (from its training statistics), reserved slots always off

`path` may also be a quantized deploy artifact (`rhinovla-deploy quantize RUN_DIR --out DIR`): the
merged W8A16 graph is loaded by rhinovla_model.artifact.load_deploy_model and predicts with its
W8A16Linear layers (fused int8 GEMM on CPU) for the one robot it was quantized for.

The prompt is the View Registry prompt over the present views in the checkpoint's view order;
actions are sampled with `num_steps` Euler steps (default: the config's, 10) and unnormalized
with rhinovla_data.train.normalize.Normalizer and the robot's statistics stored in the checkpoint.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from rhinovla_data.contract.schema import view_registry
from rhinovla_data.train.images import resize
from rhinovla_data.train.normalize import Normalizer
from rhinovla_model import checkpoint as ck
from rhinovla_model.errors import ModelError
from rhinovla_model.loss import sample_actions
from rhinovla_model.masks import reserved_mask
from rhinovla_model.model import RhinoVLA


def _is_deploy_artifact(ckpt: Path) -> bool:
    from rhinovla_model.artifact import FORMAT

    doc = ck.read_json(ckpt, "config.json")
    return isinstance(doc, dict) and doc.get("format") == FORMAT


def _mask(obs: dict[str, Any], key: str, default: Any) -> np.ndarray:
    """obs[key] (or `default`) as a (72,) bool array; refuses any other shape or a non-boolean dtype."""
    given = obs.get(key)
    m = np.asarray(default if given is None else given)
    flags = m.dtype == bool or (np.issubdtype(m.dtype, np.integer) and bool(np.isin(m, (0, 1)).all()))
    if m.shape != (72,) or not flags:
        raise ModelError(f"observation {key} has shape {m.shape} dtype {m.dtype}, expected (72,) bool (one flag per slot, or 0/1)")
    return m.astype(bool)


def observation_masks(obs: dict[str, Any], inst: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """(state_mask, action_mask), each (72,) bool with reserved slots off.

    state_mask: the caller's, else the robot's training mask. action_mask: the caller's (default all)
    AND the robot's training action slots: a slot the robot was never trained to act on stays off.
    """
    res = reserved_mask().numpy()  # (72,)
    trained = np.asarray(inst["action_mask"], dtype=bool)  # (72,)
    sm = _mask(obs, "state_mask", inst["state_mask"]) & ~res
    am = _mask(obs, "action_mask", trained) & trained & ~res
    return sm, am


class RhinoVLAPolicy:
    def __init__(self, model: RhinoVLA, norm_stats: dict[str, Any], num_steps: int | None = None, seed: int = 0):
        self.model = model.eval()
        self.norm = norm_stats
        self.num_steps = num_steps or model.cfg.loss.num_steps
        self.generator = torch.Generator().manual_seed(seed)
        self._normalizers: dict[int, Normalizer] = {}
        self.weights = "given"  # from_checkpoint: "ema" | "raw" | "deploy artifact"

    @classmethod
    def from_checkpoint(cls, path: str | Path, *, preset: str | None = None, vlm_path: str | None = None,
                        num_steps: int | None = None, seed: int = 0, ema: bool = True) -> RhinoVLAPolicy:
        """A training checkpoint (run dir or checkpoint dir) or a quantized deploy artifact (DEPLOY_DIR).
        `preset`, when given, must match the checkpoint's (CheckpointError otherwise). `ema`: a training
        checkpoint's EMA weights (ema.safetensors) when it has them, else its raw weights; ema=False: raw.
        `policy.weights` says which were loaded ("ema", "raw", or "deploy artifact")."""
        ckpt = ck.resolve_checkpoint(path)
        if _is_deploy_artifact(ckpt):
            from rhinovla_model.artifact import load_deploy_model, read_norm_stats

            model, _ = load_deploy_model(ckpt, preset=preset, vlm_path=vlm_path)
            policy = cls(model, read_norm_stats(ckpt, model.expert.merged_instance), num_steps, seed)
            policy.weights = "deploy artifact"
            return policy
        cfg, doc = ck.read_config(ckpt, expect_preset=preset)
        vlm = vlm_path or doc.get("vlm_path")
        model = RhinoVLA(cfg, tuple(doc["instance_ids"]), vlm)
        which = ck.load_model_weights(model, ckpt, vlm_from_path=vlm is not None, ema=ema)
        policy = cls(model, ck.read_json(ckpt, "norm_stats.json"), num_steps, seed)
        policy.weights = which
        return policy

    def _instance(self, iid: int) -> tuple[dict[str, Any], Normalizer]:
        serves = self.model.expert.merged_instance
        if serves is not None and iid != serves:
            raise ModelError(f"instance_id {iid}: this model has instance {serves}'s adapter merged in and serves only it "
                             "(rule: a deploy artifact is quantized for one robot; quantize one per robot)")
        inst = self.norm["instances"].get(str(iid))
        if inst is None:
            raise ModelError(f"instance_id {iid}: no statistics in this checkpoint (trained instances: {sorted(self.norm['instances'])})")
        if iid not in self._normalizers:
            self._normalizers[iid] = Normalizer.from_stats(inst["stats"], self.norm["normalization"], where=f"norm_stats.{iid}")
        return inst, self._normalizers[iid]

    def observation_batch(self, obs: dict[str, Any]) -> tuple[dict[str, Any], Normalizer, torch.Tensor]:
        iid = int(obs["instance_id"])
        inst, normalizer = self._instance(iid)
        sm, am = observation_masks(obs, inst)
        state = np.asarray(obs["state"], dtype=np.float32)
        if state.shape != (72,):
            raise ModelError(f"observation state has shape {state.shape}, expected (72,) in slot units")
        reg, s = view_registry(), int(self.norm["image_size"])
        images, tags = {}, []
        given = obs.get("images", {})
        unknown = set(given) - set(self.norm["views"])
        if unknown:
            raise ModelError(f"observation views {sorted(unknown)} are not views of this checkpoint ({self.norm['views']})")
        for key in self.norm["views"]:
            if key not in given:
                continue
            img = np.asarray(given[key])
            if img.ndim == 3 and img.shape[0] in (1, 3) and img.shape[-1] not in (1, 3):
                img = img.transpose(1, 2, 0)  # (C, H, W) -> (H, W, C)
            role, modality = reg.parse_feature_key(key)
            depth = modality == "depth"
            img = resize(img.astype(np.float32) if depth else img.astype(np.uint8), s, depth=depth)
            images[key] = torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1)))[None]  # (1, C, S, S)
            tags.append((role, modality))
        state_n = normalizer.normalize("state", state, sm).astype(np.float32)
        batch = {
            "state": torch.from_numpy(state_n)[None],
            "state_mask": torch.from_numpy(sm)[None],
            "action_mask": torch.from_numpy(am)[None],
            "images": images,
            "view_tags": [tags],
            "prompt": [reg.render_prompt(str(obs.get("task", "")), tags)],
            "instance_id": torch.tensor([iid]),
        }
        return batch, normalizer, torch.from_numpy(am)

    @torch.no_grad()
    def predict(self, observation: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        batch, normalizer, am = self.observation_batch(observation)
        x = sample_actions(self.model, batch, self.num_steps, generator=self.generator)[0].cpu()  # (H, 72) normalized
        actions = normalizer.unnormalize("action", x.numpy(), np.broadcast_to(am.numpy(), x.shape))  # (H, 72) slot units
        return actions.astype(np.float32), am.numpy().copy()
