"""Export to the public RhinoVLA reference trainer (HUIXI-AI/RhinoVLA, its frozen 72-D V2 loader).

What the files must satisfy is taken from that loader, read at
HUIXI-AI/RhinoVLA@83fb32a8080e2d193a26c102628f9e07fe401da3 (`rhinovla/dataloader/lerobot_native72.py`,
"L72" below) and `rhinovla/model/modules/qwen.py` @ f9c9c975fa2375a3c19056aff940e41d2a067c0a:

- Validity is ONE fixed mask per dataset: `mask_from_spec` sets 1 at `active_{state,action}_slots`
  (L72 `_native_slot_spec`); no per-frame slot mask is read. The one per-frame key it honours is
  `sampling.valid_chunk_start_key` with `valid_chunk_filter: valid_chunk_start` (a chunk start is
  used when the column is 1). So the export writes that column (`valid_chunk_start`, int64) into
  its copy of the dataset (tools/reference_copy.py: what the loader's lerobot 0.5.1 opens): 1 where every exported action slot is active over the whole chunk [t, t+H) inside
  the episode and every exported state slot is active at t. A slot is exported active when it
  is active in at least `min_share` of the frames; rarer slots are left out (listed under
  `rhinovla_left_out_*_slots`, a key the loader ignores, and in norm.json `_meta`), so masked
  frames are never trained as zero targets either way.
- `native_joint_groups`: `len(action_source_indices) == len(target_slots)` always; state indices
  may be empty only with the group's `state_source: none` (L72 `_native_slot_spec`; no
  `action_source: none` exists). State-only slots therefore carry real action indices (our action
  column holds 0 there, finite) and stay out of `active_action_slots`.
- Views: roles from qwen.py `_DEFAULT_VIEW_ROLE_VOCAB`, modalities `rgb`/`fisheye` only
  (`_DEFAULT_VIEW_MODALITY_VOCAB`); depth views are left out (listed as `rhinovla_views_left_out`).
- norm.json (L72 `_select_action_norm_stats`, `expand_stats_to_rhino72`): 72-D `state_mean/std`,
  `action_mean/std`, `action_abs_mean/std`, and for `delta_from_current_state` training
  `action_delta_mean/std` with `_meta.delta_from_state_slots` / `_meta.absolute_action_slots`
  equal to the loader's (delta = action[t+k] - state[t] on active action slots that are active
  state slots, k < horizon, `_action_to_model_space`); p01/p99 affine stats, half-range < 0.01
  floored to 1.0 (`datasets/compute_norm_json.py:_quantile_affine_stats`).
- A dataset with no valid chunk start makes the loader raise "no valid chunk starts under
  filter=..." (L72 `LeRobotNative72Dataset.__init__`), so the export refuses it (ExportError),
  or leaves it out of a mixture when asked to.
- A mixture shares ONE norm file (L72 `validate_native72_mixture_config`); `root:` is passed to
  LeRobotDataset as given, so it is written absolute. With `action_type: delta_from_current_state`
  every source's delta / absolute slot lists must equal that norm's `_meta` lists
  (`_select_action_norm_stats`), so the datasets' slot sets must agree (`check_delta_slot_sets`).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from rhinovla_data.contract.columns import ACTION, ACTION_MASK, STATE, STATE_MASK
from rhinovla_data.contract.errors import RhinoVLAError
from rhinovla_data.contract.norm_stats import KINDS
from rhinovla_data.contract.schema import slot_space
from rhinovla_data.check.stats import Batches, EmptyStatsError, stream_masked_stats

log = logging.getLogger(__name__)

REFERENCE_MIN_HALF_RANGE = 0.01  # the reference trainer floors half-ranges below this to 1.0
# our View Registry role -> the reference vocabulary (qwen.py _DEFAULT_VIEW_ROLE_VOCAB); the head
# camera is `top_head` as in the reference's own AgiBot configs (it also gets their top_head crop)
ROLE_MAP = {
    "head": "top_head", "left_wrist": "hand_left", "right_wrist": "hand_right", "wrist": "hand",
    "front": "side", "third_person": "side", "overhead": "cam_high", "back_left": "back_left", "back_right": "back_right",
    "head_left": "head_left", "head_right": "head_right", "head_back": "head_back",
}
MODALITY_MAP = {"rgb": "rgb"}  # depth / rgbd: the reference has no depth modality
REFERENCE_ROLE_VOCAB = ("image", "side", "hand", "top_head", "hand_left", "hand_right", "head", "head_center", "head_left",
                        "head_right", "head_back", "back_left", "back_right", "cam_left_high", "cam_right_high",
                        "cam_left_wrist", "cam_right_wrist", "cam_high")
REFERENCE_MODALITY_VOCAB = ("rgb", "fisheye")
ACTION_TYPES = ("absolute_joint_position", "delta_from_current_state")


def reference_view(role: str, modality: str) -> tuple[str, str] | None:
    """(role, modality) in the reference vocabulary, or None when it has no equivalent (depth)."""
    if modality not in MODALITY_MAP or role not in ROLE_MAP:
        return None
    return ROLE_MAP[role], MODALITY_MAP[modality]


MIN_SHARE = 0.5  # a slot active in at least this share of a dataset's frames is exported active


def activity(stats: dict[str, Any], frames: int, min_share: float = MIN_SHARE) -> dict[str, dict[str, list[int]]]:
    """{kind: {"every": slots exported active (active in >= min_share of the frames), "partial": the rarer ones}}."""
    out = {}
    for kind in KINDS:
        counts = stats[kind]["count"]
        out[kind] = {"every": [d for d, n in enumerate(counts) if n and n >= min_share * frames],
                     "partial": [d for d, n in enumerate(counts) if n and n < min_share * frames]}
    return out


VALID_CHUNK_START = "valid_chunk_start"  # the loader's default `sampling.valid_chunk_start_key`
VALID_FEATURE = {VALID_CHUNK_START: {"dtype": "int64", "shape": [1], "names": None}}


def valid_chunk_starts(table: Any, act: dict[str, dict[str, list[int]]], horizon: int) -> np.ndarray:
    """(rows,) int64 0/1 of one data table: 1 where the chunk [t, t+H) stays in t's episode, every
    exported action slot is active over it and every exported state slot is active at t."""
    from rhinovla_data.contract.columns import resolve
    from rhinovla_data.contract.files import flat_column

    ep = table.column("episode_index").to_numpy()
    n = len(ep)
    valid = np.zeros(n, np.int64)
    last = n - horizon + 1  # starts whose chunk fits in the table
    if horizon < 1 or last <= 0:
        return valid
    names = resolve([STATE_MASK, ACTION_MASK], table.column_names)
    s_ok = flat_column(table.column(names[STATE_MASK]))[:, act["state"]["every"]].astype(bool).all(axis=1)  # (n,)
    a_bad = ~flat_column(table.column(names[ACTION_MASK]))[:, act["action"]["every"]].astype(bool).all(axis=1)  # (n,)
    bad_before = np.r_[0, np.cumsum(a_bad)]  # (n+1,) masked action frames before row i
    t = np.arange(last)
    ok = (ep[t] == ep[t + horizon - 1]) & (bad_before[t + horizon] == bad_before[t]) & s_ok[t]  # rows are in episode order
    valid[:last] = ok
    return valid


def chunk_start_counts(root: Path, act: dict[str, dict[str, list[int]]], horizon: int) -> dict[str, int]:
    """{"valid": chunk starts the loader keeps, "frames": frames, "longest": longest episode} of a dataset."""
    import pyarrow.parquet as pq

    from rhinovla_data.contract.columns import resolve
    from rhinovla_data.contract.files import data_files

    out = {"valid": 0, "frames": 0, "longest": 0}
    for f in data_files(root):
        names = resolve([STATE_MASK, ACTION_MASK], pq.ParquetFile(f).schema_arrow.names)
        table = pq.read_table(f, columns=["episode_index", *names.values()])
        out["valid"] += int(valid_chunk_starts(table, act, horizon).sum())
        out["frames"] += table.num_rows
        lengths = np.bincount(table.column("episode_index").to_numpy()) if table.num_rows else np.zeros(1, np.int64)
        out["longest"] = max(out["longest"], int(lengths.max()))
    return out


def delta_slots(act: dict[str, dict[str, list[int]]]) -> tuple[list[int], list[int]]:
    """(delta_from_state_slots, absolute_action_slots) as the loader derives them."""
    state, action = set(act["state"]["every"]), set(act["action"]["every"])
    return sorted(action & state), sorted(action - state)


def delta_batches(roots: list[Path], horizon: int) -> Batches:
    """Per episode: action[t+k] - state[t] for every chunk start t (chunk inside the episode), k < horizon."""
    import pyarrow.parquet as pq

    from rhinovla_data.contract.files import data_files, read_vector_columns

    def batches():
        for root in roots:
            cols = read_vector_columns(root, [STATE, STATE_MASK, ACTION, ACTION_MASK])
            ep = np.concatenate([pq.read_table(f, columns=["episode_index"]).column(0).to_numpy() for f in data_files(root)])
            bounds = np.flatnonzero(np.diff(ep)) + 1
            for lo, hi in zip(np.r_[0, bounds], np.r_[bounds, len(ep)], strict=True):
                starts = hi - lo - horizon + 1
                if starts <= 0:
                    continue
                s, sm = cols[STATE][lo:lo + starts].astype(np.float64), cols[STATE_MASK][lo:lo + starts].astype(bool)
                d = np.concatenate([cols[ACTION][lo + k:lo + k + starts] - s for k in range(horizon)])
                m = np.concatenate([cols[ACTION_MASK][lo + k:lo + k + starts].astype(bool) & sm for k in range(horizon)])
                yield f"{root} episode rows {lo}-{hi}", 0, {"action": (d, m)}

    return batches


def _affine(block: dict[str, Any], d: int) -> tuple[float, float, bool]:
    lo, hi = block["q01"][d], block["q99"][d]
    m, s = (hi + lo) / 2, (hi - lo) / 2
    floored = s < REFERENCE_MIN_HALF_RANGE
    return m, 1.0 if floored else s, floored


def reference_norm(stats: dict[str, Any], delta: dict[str, Any] | None, act: dict[str, dict[str, list[int]]], *,
                   robot: str, instance_id: int | str, dataset: str) -> dict[str, Any]:
    """meta/norm.json of the reference trainer: quantile p01/p99 affine stats, no clipping.

    mean = (q99 + q01) / 2, std = (q99 - q01) / 2 (under 0.01 -> 1.0); slots not exported active
    (see `activity`) get mean 0, std 1. `action_delta_*` holds the delta statistics on delta_from_state_slots
    and the absolute ones on absolute_action_slots.
    """
    dim = len(stats["state"]["count"])
    delta_from, absolute = delta_slots(act)
    out: dict[str, Any] = {}
    meta: dict[str, Any] = {
        "format": "rhinovla-native72-norm/1",
        "method": "quantile_p01_p99_no_clip",
        "std_floor": {"below": REFERENCE_MIN_HALF_RANGE, "replaced_by": 1.0},
        "target_dim": dim,
        "robot": robot,
        "robot_instance_id": instance_id,
        "dataset": dataset,
        "delta_from_state_slots": delta_from,
        "absolute_action_slots": absolute,
        "norm_diagnostics": {},
    }
    for kind in KINDS:
        block, every = stats[kind], set(act[kind]["every"])
        mean, std, diag = [0.0] * dim, [1.0] * dim, []
        for d in sorted(every):
            m, s, floored = _affine(block, d)
            mean[d], std[d] = m, s
            diag.append({"dim": d, "count": block["count"][d], "min": block["min"][d], "max": block["max"][d], "q01": block["q01"][d],
                         "q99": block["q99"][d], "non_finite": 0, "std_floored": floored,
                         "normalized_min": (block["min"][d] - m) / s, "normalized_max": (block["max"][d] - m) / s})
        out[f"{kind}_mean"], out[f"{kind}_std"] = mean, std
        meta[f"active_{kind}_dims"] = sorted(every)
        meta[f"left_out_{kind}_dims"] = act[kind]["partial"]
        meta["norm_diagnostics"][kind] = diag
    out["action_abs_mean"], out["action_abs_std"] = list(out["action_mean"]), list(out["action_std"])
    if delta is not None:
        dm, ds = list(out["action_mean"]), list(out["action_std"])  # absolute slots keep their absolute stats
        for d in delta_from:
            if delta["action"]["count"][d]:
                dm[d], ds[d], _ = _affine(delta["action"], d)
        out["action_delta_mean"], out["action_delta_std"] = dm, ds
    out["_meta"] = meta
    return out


def delta_stats(roots: list[Path], horizon: int) -> dict[str, Any] | None:
    """Delta statistics pooled over the datasets (None when no episode is as long as the horizon)."""
    try:
        return stream_masked_stats(delta_batches(roots, horizon), where=", ".join(map(str, roots)))
    except EmptyStatsError:
        return None


def reference_mapping(sidecar: dict[str, Any], root: Path, act: dict[str, dict[str, list[int]]], *, dataset_id: str | None = None,
                      horizon: int = 30, image_size: int = 256) -> dict[str, Any]:
    """The reference trainer's native72 mapping for a dataset already in the 72-D slot space.

    The mapping is the identity (source index = target slot), one group per slot group, split
    where state and action activity differ (see the module docstring).
    """
    space = slot_space()
    act_s, act_a = set(act["state"]["every"]), set(act["action"]["every"])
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
        if state_only:  # loaded (finite zeros) but outside active_action_slots: never supervised
            groups.append({"slot_group": f"{g}_state_only", "state_source_indices": state_only,
                           "action_source_indices": state_only, "target_slots": state_only})
    views, left_out = [], []
    for key, v in (sidecar.get("view_map") or {}).items():
        ref = reference_view(v["role"], v["modality"])
        if ref is None:
            left_out.append(f"{key} ({v['modality']}: no equivalent in the reference's modalities {list(REFERENCE_MODALITY_VOCAB)})")
        else:
            views.append({"key": key, "role": ref[0], "modality": ref[1], "required": True})
    _, absolute = delta_slots(act)
    dataset_id = dataset_id or Path(root).name
    return {
        "format": "lerobot",
        "target_dim": space.dim,
        "fps": sidecar.get("fps"),
        "action_horizon": horizon,
        "image_size": [image_size, image_size],
        "instruction": {"source_key": "task", "fallback_keys": ["task"]},
        "datasets": [{
            "dataset_id": dataset_id,
            "root": str(Path(root).absolute()),
            "repo_id": f"local/{dataset_id}",
            "robot_instance_id": sidecar.get("robot"),
            "views": views,
            "state_source": STATE,
            "action_source": ACTION,
            "active_state_slots": sorted(act_s),
            "active_action_slots": sorted(act_a),
            "absolute_action_slots": absolute,
            "sampling": {"dataset_weight": 1.0, "valid_chunk_filter": "valid_chunk_start", "valid_chunk_start_key": VALID_CHUNK_START},
            "native_joint_groups": groups,
            "rhinovla_left_out_state_slots": act["state"]["partial"],
            "rhinovla_left_out_action_slots": act["action"]["partial"],
            "rhinovla_views_left_out": left_out,
        }],
    }


def mixture_config(entries: list[dict[str, Any]], *, norm_path: Path, views: list[tuple[str, str]], seed: int, batch_size: int = 32,
                   action_type: str = ACTION_TYPES[0]) -> dict[str, Any]:
    """The trainer config block of a mixture: one shared norm file, one entry per dataset.

    `entries`: {id, weight, mapping_path, samples}; epoch_samples is the total, rounded down to a
    multiple of `batch_size` (L72 `validate_native72_mixture_config` wants it divisible by the
    global batch size).
    """
    total = sum(int(e["samples"]) for e in entries)
    return {"datasets": {"vla_data": {
        "norm_stats_path": str(Path(norm_path).absolute()),
        "view_roles": [r for r, _ in views],
        "view_modalities": [m for _, m in views],
        "view_role_vocab": list(REFERENCE_ROLE_VOCAB),
        "view_modality_vocab": list(REFERENCE_MODALITY_VOCAB),
        "mixture": {
            "epoch_samples": max(batch_size, total - total % batch_size),
            "seed": seed,
            "datasets": [
                {"id": e["id"], "weight": float(e["weight"]), "mapping_path": str(Path(e["mapping_path"]).absolute()),
                 "mapping_dataset_id": e["id"], "action_type": action_type, "norm_stats_path": str(Path(norm_path).absolute())}
                for e in entries
            ],
        },
    }}}


NORM_JSON = "meta/norm.json"
MAPPING_YAML = "meta/native72.yaml"


class ExportError(RhinoVLAError):
    """The export would give the reference trainer a dataset or mixture it refuses."""


def _frames(root: Path) -> int:
    import json

    return int(json.loads((Path(root) / "meta" / "info.json").read_text(encoding="utf-8"))["total_frames"])


def _dump(doc: Any, as_yaml: bool = False) -> str:
    import json

    import yaml

    return yaml.safe_dump(doc, sort_keys=False) if as_yaml else json.dumps(doc, indent=1)


def _write(path: Path, doc: Any, as_yaml: bool = False) -> None:
    from rhinovla_data.contract.atomic import write_text_atomic

    path.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(path, _dump(doc, as_yaml))


def _unusable(name: str, counts: dict[str, int], horizon: int) -> str:
    why = (f"no episode is {horizon} frames long (longest {counts['longest']})" if counts["longest"] < horizon
           else f"no {horizon} consecutive frames of an episode have its exported slots active")
    return f"{name}: no valid chunk start at horizon {horizon} ({why})"


def _copy(root: Path, dest: Path, sidecar: dict[str, Any], act: dict[str, dict[str, list[int]]], horizon: int,
          files: dict[str, str] | None = None) -> dict[str, Any]:
    import pyarrow as pa

    from rhinovla_data.contract.sidecar import read_episodes
    from rhinovla_data.tools.reference_copy import write_reference_copy

    counts = {"valid": 0, "frames": 0}

    def columns(table):
        valid = valid_chunk_starts(table, act, horizon)
        counts["valid"] += int(valid.sum())
        counts["frames"] += len(valid)
        return {VALID_CHUNK_START: pa.array(valid)}

    return write_reference_copy(root, dest, columns=columns, features=VALID_FEATURE, episodes=read_episodes(root, sidecar),
                                record={"horizon": horizon, "valid_chunk_starts": counts}, files=files)


def export_dataset(root: Path, sidecar: dict[str, Any], stats: dict[str, Any], dest: Path, *, horizon: int = 30,
                   image_size: int = 256) -> list[str]:
    """The reference trainer's copy of one dataset at `dest` (tools/reference_copy.py), with its own
    meta/norm.json and meta/native72.yaml (train it alone). Returns what was written.

    Raises ExportError when the loader would find no valid chunk start at `horizon`.
    """
    root, dest = Path(root), Path(dest).absolute()
    act = activity(stats, _frames(root))
    counts = chunk_start_counts(root, act, horizon)
    if not counts["valid"]:
        raise ExportError(f"{_unusable(str(root), counts, horizon)}; the reference trainer refuses it "
                          "('no valid chunk starts'): export with a smaller --horizon")
    norm = reference_norm(stats, delta_stats([root], horizon), act, robot=str(sidecar.get("robot")),
                          instance_id=sidecar.get("instance_id"), dataset=root.name)
    mapping = reference_mapping(sidecar, dest, act, dataset_id=root.name, horizon=horizon, image_size=image_size)
    _copy(root, dest, sidecar, act, horizon, files={NORM_JSON: _dump(norm), MAPPING_YAML: _dump(mapping, as_yaml=True)})
    return [str(dest), f"{NORM_JSON}, {MAPPING_YAML} in it",
            f"{VALID_CHUNK_START}: {counts['valid']} of {counts['frames']} chunk starts valid"]


def check_delta_slot_sets(per: dict[str, dict[str, dict[str, list[int]]]]) -> None:
    """A delta mixture shares one norm whose `_meta` slot lists every source must match (L72
    `_select_action_norm_stats`: "norm delta_from_state_slots do not match loader mapping"), so
    every dataset needs the same delta_from_state and absolute slots."""
    sets = {name: delta_slots(a) for name, a in per.items()}
    first, (d0, a0) = next(iter(sets.items()))
    differ = [f"{name}: delta {d} absolute {a}" for name, (d, a) in sets.items() if (d, a) != (d0, a0)]
    if differ:
        raise ExportError(
            f"action_type {ACTION_TYPES[1]}: the datasets' slot sets differ ({first}: delta {d0} absolute {a0}; " + "; ".join(differ)
            + "); the reference trainer checks every source against the one shared norm's _meta and refuses this mixture "
            "(use absolute_joint_position, or mix datasets of the same slots)")


def export_mixture(mix: Any, out: Path, *, image_size: int | None = None, leave_out_unusable: bool = False,
                   action_type: str = ACTION_TYPES[0]) -> dict[str, Path]:
    """One shared norm.json over the datasets of a mixture, a copy and a mapping per dataset, the config block.

    `mix` is a loaded `rhinovla_data.train.mixture.Mixture`. Activity is per dataset (its own
    every-frame slots); the statistics pool the exported datasets' frames, as one norm file must
    serve all. A dataset without a valid chunk start at the mixture's horizon is refused
    (ExportError naming every such dataset), or with `leave_out_unusable` left out (a warning;
    the other datasets' p_i renormalized). A delta mixture must have equal slot sets
    (`check_delta_slot_sets`). Returns {"norm", "config", <dataset name>: mapping path}.
    """
    from rhinovla_data.check.stats import stream_norm_stats
    from rhinovla_data.contract.schema import view_registry

    if action_type not in ACTION_TYPES:
        raise ExportError(f"action_type {action_type!r}: expected one of {', '.join(ACTION_TYPES)}")
    out = Path(out).absolute()
    per = {d.name: activity(d.norm_stats, _frames(d.root)) for d in mix.datasets}
    counts = {d.name: chunk_start_counts(d.root, per[d.name], mix.horizon) for d in mix.datasets}
    unusable = [n for n, c in counts.items() if not c["valid"]]
    if unusable and not leave_out_unusable:
        raise ExportError("; ".join(_unusable(n, counts[n], mix.horizon) for n in unusable)
                          + f". The reference trainer refuses a dataset without one ('no valid chunk starts'): lower the mixture's "
                          "horizon, or pass --leave-out-unusable to export the mixture without them")
    for n in unusable:
        log.warning("%s; left out of the export (--leave-out-unusable)", _unusable(n, counts[n], mix.horizon))
    kept = [(d, p) for d, p in zip(mix.datasets, mix.probabilities(), strict=True) if d.name not in unusable]
    if not kept:
        raise ExportError(f"{mix.path}: no dataset of the mixture has a valid chunk start at horizon {mix.horizon}")
    if action_type == ACTION_TYPES[1]:
        check_delta_slot_sets({d.name: per[d.name] for d, _ in kept})
    roots = [d.root for d, _ in kept]
    pooled = stream_norm_stats(roots)
    union = activity(pooled, sum(_frames(r) for r in roots))
    # a slot is active for the shared norm where some dataset exports it active
    shared = {k: {"every": sorted({s for d, _ in kept for s in per[d.name][k]["every"]}), "partial": union[k]["partial"]} for k in KINDS}
    norm = reference_norm(pooled, delta_stats(roots, mix.horizon), shared, robot="mixture", instance_id="per dataset", dataset=Path(mix.path).stem)
    written = {"norm": out / "norm.json"}
    _write(written["norm"], norm)
    total = float(sum(p for _, p in kept))
    entries, views = [], []
    for d, p in kept:
        dest = out / d.name
        _copy(d.root, dest, d.sidecar, per[d.name], mix.horizon)
        path = out / f"{d.name}.native72.yaml"
        mapping = reference_mapping(d.sidecar, dest, per[d.name], dataset_id=d.name, horizon=mix.horizon, image_size=image_size or mix.image_size)
        _write(path, mapping, as_yaml=True)
        written[d.name] = path
        entries.append({"id": d.name, "weight": float(p) / total, "mapping_path": path, "samples": d.samples})
    for key in mix.views:  # the mixture's view order is the prompt's camera order
        ref = reference_view(*view_registry().parse_feature_key(key))
        if ref is not None:
            views.append(ref)
    written["config"] = out / "rhinovla_mixture.yaml"
    _write(written["config"], mixture_config(entries, norm_path=written["norm"], views=views, seed=mix.seed, action_type=action_type),
           as_yaml=True)
    return written
