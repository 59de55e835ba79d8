"""Export to the public RhinoVLA reference trainer: its meta/norm.json and native72 mapping."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rhinovla_data.contract.norm_stats import KINDS
from rhinovla_data.contract.schema import slot_space

REFERENCE_MIN_HALF_RANGE = 0.01  # the reference trainer floors half-ranges below this to 1.0


def reference_norm(stats: dict[str, Any], *, robot: str, instance_id: int, dataset: str) -> dict[str, Any]:
    """meta/norm.json of the public RhinoVLA reference trainer (docs/DATA_PREPARATION.md).

    Quantile p01/p99 affine stats, no clipping: mean = (q99 + q01) / 2, std = (q99 - q01) / 2, a
    std under 0.01 becomes 1.0; inactive slots get mean 0, std 1. `_meta` lists the active dims
    and per-dim diagnostics (min/max, non-finite count, range after normalization).
    """
    out: dict[str, Any] = {}
    meta: dict[str, Any] = {
        "format": "rhinovla-native72-norm/1",
        "method": "quantile_p01_p99_no_clip",
        "std_floor": {"below": REFERENCE_MIN_HALF_RANGE, "replaced_by": 1.0},
        "target_dim": len(stats["state"]["count"]),
        "robot": robot,
        "robot_instance_id": instance_id,
        "dataset": dataset,
        "norm_diagnostics": {},
    }
    for kind in KINDS:
        block = stats[kind]
        mean, std, diag, active = [], [], [], []
        for d, n in enumerate(block["count"]):
            if not n:
                mean.append(0.0)
                std.append(1.0)
                continue
            active.append(d)
            lo, hi = block["q01"][d], block["q99"][d]
            m, s = (hi + lo) / 2, (hi - lo) / 2
            floored = s < REFERENCE_MIN_HALF_RANGE
            s = 1.0 if floored else s
            mean.append(m)
            std.append(s)
            diag.append({
                "dim": d, "count": n, "min": block["min"][d], "max": block["max"][d], "q01": lo, "q99": hi,
                "non_finite": 0, "std_floored": floored,
                "normalized_min": (block["min"][d] - m) / s, "normalized_max": (block["max"][d] - m) / s,
            })
        out[f"{kind}_mean"], out[f"{kind}_std"] = mean, std
        meta[f"active_{kind}_dims"] = active
        meta["norm_diagnostics"][kind] = diag
    out["action_abs_mean"], out["action_abs_std"] = list(out["action_mean"]), list(out["action_std"])
    out["_meta"] = meta
    return out


def reference_mapping(sidecar: dict[str, Any], root: Path, *, horizon: int = 30, image_size: int = 256) -> dict[str, Any]:
    """The reference trainer's native72 mapping for a dataset already in the 72-D slot space.

    The mapping is the identity: source index = target slot, one group per slot group (split
    where state and action activity differ, action-only groups get `state_source: none`).
    """
    space = slot_space()
    act_s = set(sidecar.get("active_state_slots") or [])
    act_a = set(sidecar.get("active_action_slots") or [])
    groups = []
    for g in space.groups:
        if g == space.reserved_group:
            continue
        idx = space.group_indices(g)
        both = [i for i in idx if i in act_s and i in act_a]
        action_only = [i for i in idx if i in act_a and i not in act_s]
        state_only = [i for i in idx if i in act_s and i not in act_a]
        if both:
            groups.append({"slot_group": g, "state_source_indices": both, "action_source_indices": both, "target_slots": both})
        if action_only:
            groups.append({"slot_group": f"{g}_action_only", "state_source": "none", "state_source_indices": [],
                           "action_source_indices": action_only, "target_slots": action_only})
        if state_only:
            groups.append({"slot_group": f"{g}_state_only", "action_source": "none", "state_source_indices": state_only,
                           "action_source_indices": [], "target_slots": state_only})
    robot = sidecar.get("robot")
    return {
        "format": "lerobot",
        "target_dim": space.dim,
        "fps": sidecar.get("fps"),
        "action_horizon": horizon,
        "image_size": [image_size, image_size],
        "instruction": {"source_key": "task", "fallback_keys": ["task"]},
        "datasets": [{
            "dataset_id": Path(root).name,
            "root": str(root),
            "repo_id": f"local/{Path(root).name}",
            "robot_instance_id": robot,
            "views": [
                {"key": k, "role": v["role"], "modality": v["modality"], "required": True}
                for k, v in (sidecar.get("view_map") or {}).items()
            ],
            "state_source": "observation.state",
            "action_source": "action",
            "active_state_slots": sorted(act_s),
            "active_action_slots": sorted(act_a),
            "sampling": {"dataset_weight": 1.0, "valid_chunk_filter": "episode_only"},
            "native_joint_groups": groups,
        }],
    }
