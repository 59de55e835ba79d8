"""Masked normalization statistics of a written dataset, streamed and exact (format: contract.norm_stats).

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

import json
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rhinovla_data.contract.atomic import write_json_atomic
from rhinovla_data.contract.files import iter_vector_batches
from rhinovla_data.contract.norm_stats import KINDS, QUANTILES, STAT_KEYS, StatsError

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


def quantile_key(q: float) -> str:
    """0.01 -> "q01", 0.5 -> "q50" (lerobot's and our stats key of a quantile)."""
    return f"q{round(q * 100):02d}"


class EmptyStatsError(StatsError):
    """The source holds no row at all."""


Batches = Callable[[], Iterator[tuple[Any, int, dict[str, tuple[np.ndarray, np.ndarray]]]]]
# Rows per record batch: what a pass holds at once (1024 x 72 float64 = 0.6 MB per array), so
# memory stops growing with the dataset past about one episode; more rows per batch buy little
# speed (the per-batch work is vectorized over rows; bench/results/memory.md measures the memory).
BATCH_ROWS = 1024


def dataset_batches(roots: Path | list[Path], batch_rows: int = BATCH_ROWS) -> Batches:
    """Re-iterable (file, first row, {kind: (values (n, 72) float64, mask (n, 72) bool)}) over datasets."""
    roots = [Path(r) for r in (roots if isinstance(roots, list) else [roots])]
    columns = [c for pair in KINDS.values() for c in pair]

    def batches():
        for root in roots:
            for f, row0, cols in iter_vector_batches(root, columns, batch_rows):
                yield f, row0, {kind: (cols[v].astype(np.float64), cols[m].astype(bool)) for kind, (v, m) in KINDS.items()}

    return batches


def stream_norm_stats(
    root: Path | list[Path], *, bins: int = 2048, cap: int = 1 << 20, batch_rows: int = BATCH_ROWS, quantiles: tuple[float, ...] = QUANTILES
) -> dict[str, Any]:
    """Exact masked stats of `observation.state` and `action`, streamed (see the module docstring).

    Returns {"state": {stat: [72], "count": [72]}, "action": {...}} like `masked_stats`, with one
    key per quantile (`quantile_key`; the default gives q01 and q99, the sidecar's set). Several
    roots pool their frames (one statistic over all of them).
    Raises StatsError naming the file, row and slot of a non-finite active value.
    """
    return stream_masked_stats(dataset_batches(root, batch_rows), where=str(root), bins=bins, cap=cap, quantiles=quantiles)


def stream_masked_stats(
    batches: Batches, *, where: str, bins: int = 2048, cap: int = 1 << 20, quantiles: tuple[float, ...] = QUANTILES
) -> dict[str, Any]:
    """The exact streamed statistics of any re-iterable source of masked (n, D) batches (per kind)."""
    stat_keys = ("mean", "std", "min", "max", *map(quantile_key, quantiles))
    count: dict[str, np.ndarray] = {}
    total: dict[str, np.ndarray] = {}
    vmin: dict[str, np.ndarray] = {}
    vmax: dict[str, np.ndarray] = {}

    # pass 1: count, sum, min, max
    for f, row0, data in batches():
        for kind, (v, m) in data.items():
            bad = m & ~np.isfinite(v)
            if bad.any():
                r, d = (int(i) for i in np.argwhere(bad)[0])
                raise StatsError(
                    f"{f}: row {row0 + r}: {KINDS.get(kind, (kind,))[0]}[{d}] = {v[r, d]!r} in an active slot "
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
        raise EmptyStatsError(f"{where}: no rows (rule: statistics need a non-empty dataset)")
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
            for r in sorted({r for q in quantiles for r in linear_quantile_ranks(n, q)[:2]}):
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
        res: dict[str, list[Any]] = {k: [] for k in (*stat_keys, "count")}
        for d in range(len(count[kind])):
            n = int(count[kind][d])
            res["count"].append(n)
            if n == 0:
                for k in stat_keys:
                    res[k].append(None)
                continue
            qs = []
            for q in quantiles:
                a, b, g = linear_quantile_ranks(n, q)
                qs.append(lerp(value[kind, d, a], value[kind, d, b], g))
            std = math.sqrt(sq[kind][d] / n)
            for k, x in zip(stat_keys, (mean[kind][d], std, vmin[kind][d], vmax[kind][d], *qs), strict=True):
                res[k].append(float(x))
        out[kind] = res
    return out


LEROBOT_QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)  # the quantiles lerobot 0.6 keeps in meta/stats.json
# What a slot masked in every frame gets in meta/stats.json: MEAN_STD, MIN_MAX, QUANTILES and
# QUANTILE10 normalization all map its 0 to exactly 0 (SPEC section 3).
IDENTITY = {"mean": 0.0, "std": 1.0, "min": -1.0, "max": 1.0, "q01": -1.0, "q10": -1.0, "q50": 0.0, "q90": 1.0, "q99": 1.0}


def dataset_norm_stats(root: Path) -> dict[str, Any]:
    """Masked stats of a written dataset with lerobot's quantile set (a superset of the sidecar's keys)."""
    return stream_norm_stats(root, quantiles=LEROBOT_QUANTILES)


def sidecar_stats(stats: dict[str, Any]) -> dict[str, Any]:
    """The sidecar's norm-stats block (mean, std, min, max, q01, q99, count) of a `dataset_norm_stats` result."""
    return {kind: {k: block[k] for k in (*STAT_KEYS, "count")} for kind, block in stats.items()}


def lerobot_entry(block: dict[str, Any], frames: int) -> dict[str, list]:
    """One meta/stats.json entry of a vector feature from masked stats: per slot over its active
    frames, the identity for a slot never active; `count` is the number of frames, as lerobot keeps it."""
    out: dict[str, list] = {k: [] for k in IDENTITY}
    for d, n in enumerate(block["count"]):
        for k, ident in IDENTITY.items():
            out[k].append(float(block[k][d]) if n else ident)
    return {**out, "count": [int(frames)]}


def write_masked_lerobot_stats(root: Path, stats: dict[str, Any], base: dict | None = None) -> None:
    """Rewrite the state and action entries of lerobot's meta/stats.json as masked statistics.

    base: lerobot's stats document when the caller holds it (not written yet); else the file's."""
    path = Path(root) / "meta" / "stats.json"
    if base is not None:
        doc = dict(base)
    else:
        doc = json.loads(path.read_text(encoding="utf-8")) if path.is_file() else {}
    info = json.loads((Path(root) / "meta" / "info.json").read_text(encoding="utf-8"))
    for kind, (values, _mask) in KINDS.items():
        doc[values] = lerobot_entry(stats[kind], info["total_frames"])
    write_json_atomic(path, doc)
