"""Masked normalization statistics: computed over ACTIVE slots only (masked values never enter).

For one robot instance, per slot d: mean, std, min, max, q01, q99 and count over the frames
where mask[:, d] is true. Slots never active get None everywhere and count 0.

Two implementations with the same result format:

- `masked_stats(values, mask)`: in memory, brute force (np.quantile, default 'linear').
- `stream_norm_stats(root)`: streamed over the parquet files in record batches, never holding a
  whole column. It is exact, not approximate:
    pass 1  count, sum, min, max per slot (and a NaN / inf check naming file and row)
    pass 2  sum of squared deviations from the pass-1 mean (two-pass variance, as numpy does)
            and a histogram of each active slot over [min, max] in `bins` bins
    pass 3+ the quantiles of numpy's 'linear' method need the order statistics of rank
            floor((n-1)q) and the next one. The histogram gives the bin holding each needed
            rank and the rank inside that bin; the values of that one bin are collected and
            selected with np.partition. A bin holding more than `cap` values is refined by
            another histogram inside it (repeatedly); a bin whose members are all equal is
            resolved at once. Bin membership is floor((x - lo) * scale) computed the same way
            in every pass; IEEE arithmetic is monotone, so bins are ordered and the ranks they
            carry are exact whatever the rounding.
  Memory is O(slots x bins + cap), whatever the dataset size. Mean/std differ from numpy's
  pairwise summation only by float64 rounding (~1e-15 relative); min/max/q01/q99 are identical.
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.compute as pc
import pyarrow.parquet as pq

from rhinovla_data.errors import RhinoVLAError

STAT_KEYS = ("mean", "std", "min", "max", "q01", "q99")
QUANTILES = (0.01, 0.99)
KINDS = {"state": ("observation.state", "observation.state_mask"), "action": ("action", "action_mask")}


class StatsError(RhinoVLAError):
    """Statistics cannot be computed or trusted (non-finite values, stale or missing sidecar)."""


def masked_stats(values: np.ndarray, mask: np.ndarray) -> dict[str, list[Any]]:
    """values (T, D) float, mask (T, D) bool -> {stat: [D values or None], "count": [D ints]}. Exact."""
    values = np.asarray(values, dtype=np.float64)
    mask = np.asarray(mask, dtype=bool)
    if values.shape != mask.shape or values.ndim != 2:
        raise ValueError(f"values {values.shape} and mask {mask.shape} must be the same (T, D) shape")
    out: dict[str, list[Any]] = {k: [] for k in (*STAT_KEYS, "count")}
    for d in range(values.shape[1]):
        v = values[mask[:, d], d]
        out["count"].append(int(v.size))
        if v.size == 0:
            for k in STAT_KEYS:
                out[k].append(None)
            continue
        q01, q99 = np.quantile(v, list(QUANTILES))
        for k, x in zip(STAT_KEYS, (v.mean(), v.std(), v.min(), v.max(), q01, q99), strict=True):
            out[k].append(float(x))
    return out


def data_files(root: Path) -> list[Path]:
    files = sorted((Path(root) / "data").glob("chunk-*/file-*.parquet"))
    if not files:
        raise FileNotFoundError(f"{root}/data: no parquet files")
    return files


def _flat(col) -> np.ndarray:
    """A fixed-size list column -> (n, D) numpy."""
    flat = pc.list_flatten(col).to_numpy(zero_copy_only=False)
    return flat.reshape(len(col), -1) if len(col) else flat.reshape(0, 0)


def read_vector_columns(root: Path, columns: list[str]) -> dict[str, np.ndarray]:
    """Read (T, D) arrays of fixed-length list columns from a LeRobot v3.0 dataset's data files."""
    parts: dict[str, list[np.ndarray]] = {c: [] for c in columns}
    for f in data_files(root):
        table = pq.read_table(f, columns=columns)
        for c in columns:
            parts[c].append(_flat(table.column(c)))
    return {c: np.concatenate([p for p in parts[c] if p.size] or [np.zeros((0, 0))]) for c in columns}


def iter_vector_batches(root: Path, columns: list[str], batch_rows: int = 65536) -> Iterator[tuple[Path, int, dict[str, np.ndarray]]]:
    """(file, first row in file, {column: (n, D) array}) per record batch; bounded memory."""
    for f in data_files(root):
        row = 0
        for batch in pq.ParquetFile(f).iter_batches(batch_size=batch_rows, columns=columns):
            cols = {c: _flat(batch.column(c)) for c in columns}
            yield f, row, cols
            row += batch.num_rows


# -- exact quantile of numpy's default 'linear' method from order statistics -----------------


def linear_quantile_ranks(n: int, q: float) -> tuple[int, int, float]:
    """(lower rank, upper rank, gamma) of np.quantile(x, q) on n values, as numpy computes them."""
    virtual = (n - 1) * q
    lo = math.floor(virtual)
    if virtual >= n - 1:
        return n - 1, n - 1, virtual - lo
    return lo, lo + 1, virtual - lo


def lerp(a: float, b: float, t: float) -> float:
    """numpy's `_lerp` (the t >= 0.5 branch interpolates from b), so results are bit-identical."""
    diff = b - a
    return float(b - diff * (1 - t)) if t >= 0.5 else float(a + diff * t)


@dataclass
class _Target:
    """Order statistic `rank` (0-based, among the active values of one slot) being located."""

    kind: str
    slot: int
    rank: int
    levels: list[tuple[float, float, int]] = field(default_factory=list)  # (lo, scale, bin) per refinement
    rank_in: int = 0  # rank among the members of the current innermost bin
    members: int = 0  # how many values the innermost bin holds
    value: float | None = None


def _bin_index(x: np.ndarray, lo: float, scale: float, bins: int) -> np.ndarray:
    return np.clip(np.floor((x - lo) * scale), 0, bins - 1).astype(np.int64)


def _range(lo: float, hi: float, bins: int) -> tuple[float, float]:
    """(lo, scale) for a histogram over [lo, hi]; a collapsed range puts everything in bin 0."""
    width = hi - lo
    scale = bins / width if width > 0 and math.isfinite(bins / width) else 0.0
    return lo, scale


def _members(x: np.ndarray, t: _Target, bins: int) -> np.ndarray:
    """The active values x of t's slot that fall inside t's innermost bin."""
    for lo, scale, b in t.levels:
        x = x[_bin_index(x, lo, scale, bins) == b]
    return x


def _locate(t: _Target, hist: np.ndarray, rank: int, lo: float, scale: float) -> None:
    cum = np.cumsum(hist)
    b = int(np.searchsorted(cum, rank, side="right"))
    before = int(cum[b - 1]) if b else 0
    t.levels.append((lo, scale, b))
    t.rank_in = rank - before
    t.members = int(hist[b])


def stream_norm_stats(root: Path, *, bins: int = 2048, cap: int = 1 << 20, batch_rows: int = 65536) -> dict[str, Any]:
    """Exact masked stats of `observation.state` and `action`, streamed (see the module docstring).

    Returns {"state": {stat: [72], "count": [72]}, "action": {...}} like `masked_stats`.
    Raises StatsError naming the file, row and slot of a non-finite active value.
    """
    root = Path(root)
    columns = [c for pair in KINDS.values() for c in pair]
    count: dict[str, np.ndarray] = {}
    total: dict[str, np.ndarray] = {}
    vmin: dict[str, np.ndarray] = {}
    vmax: dict[str, np.ndarray] = {}

    def batches():
        for f, row0, cols in iter_vector_batches(root, columns, batch_rows):
            yield f, row0, {kind: (cols[v].astype(np.float64), cols[m].astype(bool)) for kind, (v, m) in KINDS.items()}

    # pass 1: count, sum, min, max
    for f, row0, data in batches():
        for kind, (v, m) in data.items():
            bad = m & ~np.isfinite(v)
            if bad.any():
                r, d = (int(i) for i in np.argwhere(bad)[0])
                raise StatsError(
                    f"{f}: row {row0 + r}: {KINDS[kind][0]}[{d}] = {v[r, d]!r} in an active slot "
                    "(rule: active values must be finite; mask the slot or fix the source)"
                )
            if kind not in count:
                dim = v.shape[1]
                count[kind], total[kind] = np.zeros(dim, np.int64), np.zeros(dim)
                vmin[kind], vmax[kind] = np.full(dim, np.inf), np.full(dim, -np.inf)
            count[kind] += m.sum(axis=0)
            total[kind] += np.where(m, v, 0.0).sum(axis=0)
            vmin[kind] = np.minimum(vmin[kind], np.where(m, v, np.inf).min(axis=0, initial=np.inf))
            vmax[kind] = np.maximum(vmax[kind], np.where(m, v, -np.inf).max(axis=0, initial=-np.inf))
    if not count:
        raise StatsError(f"{root}/data: no rows (rule: statistics need a non-empty dataset)")
    mean = {k: np.where(count[k] > 0, total[k] / np.maximum(count[k], 1), 0.0) for k in count}

    # pass 2: squared deviations and the level-1 histograms
    ranges = {
        k: [_range(float(vmin[k][d]), float(vmax[k][d]), bins) if count[k][d] else (0.0, 0.0) for d in range(len(count[k]))]
        for k in count
    }
    sq = {k: np.zeros(len(count[k])) for k in count}
    hist = {k: np.zeros((len(count[k]), bins), np.int64) for k in count}
    for _, _, data in batches():
        for kind, (v, m) in data.items():
            sq[kind] += np.square(np.where(m, v - mean[kind], 0.0)).sum(axis=0)
            lo = np.array([r[0] for r in ranges[kind]])
            scale = np.array([r[1] for r in ranges[kind]])
            b = np.clip(np.floor((np.where(m, v, lo) - lo) * scale), 0, bins - 1).astype(np.int64)
            flat = (np.arange(v.shape[1]) * bins + b)[m]
            hist[kind] += np.bincount(flat, minlength=v.shape[1] * bins).reshape(v.shape[1], bins)

    targets: list[_Target] = []
    for kind in count:
        for d in range(len(count[kind])):
            n = int(count[kind][d])
            if n == 0:
                continue
            for r in sorted({r for q in QUANTILES for r in linear_quantile_ranks(n, q)[:2]}):
                t = _Target(kind, d, r)
                if vmin[kind][d] == vmax[kind][d]:
                    t.value = float(vmin[kind][d])
                else:
                    _locate(t, hist[kind][d], r, *ranges[kind][d])
                targets.append(t)

    # passes 3+: collect small bins, refine large ones, until every order statistic is known
    while pending := [t for t in targets if t.value is None]:
        collect = [t for t in pending if t.members <= cap]
        refine = [t for t in pending if t.members > cap]
        got: dict[int, list[np.ndarray]] = {id(t): [] for t in collect}
        sub = {id(t): np.zeros(bins, np.int64) for t in refine}
        lo_hi = {id(t): [math.inf, -math.inf] for t in refine}
        new_range = {}
        for t in refine:
            lo, scale, b = t.levels[-1]
            new_range[id(t)] = _range(lo + b / scale, lo + (b + 1) / scale, bins)
        for _, _, data in batches():
            active: dict[tuple[str, int], np.ndarray] = {}  # one column extraction per slot and batch
            transposed = {k: (np.ascontiguousarray(v.T), np.ascontiguousarray(m.T)) for k, (v, m) in data.items()}
            for t in pending:
                if (t.kind, t.slot) not in active:
                    vt, mt = transposed[t.kind]
                    active[t.kind, t.slot] = vt[t.slot][mt[t.slot]]
                x = _members(active[t.kind, t.slot], t, bins)
                if id(t) in got:
                    got[id(t)].append(x)
                elif x.size:
                    sub[id(t)] += np.bincount(_bin_index(x, *new_range[id(t)], bins), minlength=bins)
                    lo_hi[id(t)] = [min(lo_hi[id(t)][0], float(x.min())), max(lo_hi[id(t)][1], float(x.max()))]
        for t in collect:
            x = np.concatenate(got[id(t)])
            t.value = float(np.partition(x, t.rank_in)[t.rank_in])
        for t in refine:
            lo, hi = lo_hi[id(t)]
            if lo == hi:  # every member equal (e.g. a gripper parked at 0): the value is known
                t.value = lo
            else:
                _locate(t, sub[id(t)], t.rank_in, *new_range[id(t)])
                if new_range[id(t)][1] == 0.0:  # the bin is too narrow to subdivide: collect it whatever its size
                    t.members = 0

    value = {(t.kind, t.slot, t.rank): t.value for t in targets}
    out: dict[str, Any] = {}
    for kind in count:
        res: dict[str, list[Any]] = {k: [] for k in (*STAT_KEYS, "count")}
        for d in range(len(count[kind])):
            n = int(count[kind][d])
            res["count"].append(n)
            if n == 0:
                for k in STAT_KEYS:
                    res[k].append(None)
                continue
            qs = []
            for q in QUANTILES:
                a, b, g = linear_quantile_ranks(n, q)
                qs.append(lerp(value[kind, d, a], value[kind, d, b], g))
            std = math.sqrt(sq[kind][d] / n)
            for k, x in zip(STAT_KEYS, (mean[kind][d], std, vmin[kind][d], vmax[kind][d], *qs), strict=True):
                res[k].append(float(x))
        out[kind] = res
    return out


def dataset_norm_stats(root: Path) -> dict[str, Any]:
    """Masked stats of `observation.state` and `action` of a dataset written by our writer (streamed, exact)."""
    return stream_norm_stats(root)


def check_stats(stats: dict[str, Any], where: str) -> None:
    """Raise StatsError if a stats block holds NaN/inf or misses a key (`where` names file and key)."""
    problems = []
    for kind in KINDS:
        block = stats.get(kind)
        if not isinstance(block, dict):
            problems.append(f"{where}.{kind}: missing")
            continue
        for k in (*STAT_KEYS, "count"):
            vals = block.get(k)
            if not isinstance(vals, list):
                problems.append(f"{where}.{kind}.{k}: missing")
                continue
            for d, x in enumerate(vals):
                if x is not None and not math.isfinite(float(x)):
                    problems.append(f"{where}.{kind}.{k}[{d}] = {x!r} (rule: statistics must be finite; recompute with rhinovla-stats)")
    if problems:
        raise StatsError("; ".join(problems))


# -- atomic writes and the reference trainer's files -----------------------------------------


def write_text_atomic(path: Path, text: str) -> None:
    """Write via a temp file in the same directory + os.replace: readers never see half a file."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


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
    from rhinovla_data.schema import slot_space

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
