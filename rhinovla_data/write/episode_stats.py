"""lerobot's per-episode statistics, with the numeric columns computed in a few array passes.

lerobot's `compute_episode_stats` builds, for every dimension of every numeric column, a
5000-bin histogram (`RunningQuantileStats`) and reads its quantiles by a cumulative sum per
quantile: ~700 histograms and ~3500 cumulative sums for one 72-D episode, half of a
stream-copy conversion's time. For one episode the histogram is only ever read at the bin
that holds the q x n-th smallest value, so sorting each column once gives the same numbers:

    edges  = linspace(min - 1e-10, max + 1e-10, 5001)     lerobot's, in the column's dtype
    m      = ceil(q x n)                                   the rank the cumulative count reaches
    idx    = the bin of the m-th smallest value            (the last bin closed, as numpy's)
    before = count of values < edges[idx]; in_bin = count in bin idx
    q      = edges[idx] + (q x n - before) / in_bin x (edges[idx+1] - edges[idx])

min, max, mean and std use lerobot's own expressions on the same dtype. The result is
equal, to the bit, to `compute_episode_stats` (tests/rhinovla_data/write/test_episode_stats.py
compares the two on random, constant, near-constant, integer, boolean, tied, 1-D and 1-frame
columns). Finite numeric (N,) and (N, D) columns are computed here (1-frame episodes with lerobot's
`_compute_basic_stats` rules, write/lerobot_format.basic_stats); anything else (images, strings,
columns holding an inf or nan) goes to lerobot's own function, imported only then (it imports torch).
"""

from __future__ import annotations

import math

import numpy as np

from rhinovla_data.contract.lazy import lazy_import
from rhinovla_data.write.lerobot_format import DEFAULT_QUANTILES, basic_stats

compute_stats = lazy_import("lerobot.datasets.compute_stats")  # only for columns lerobot alone computes

BINS = 5000  # RunningQuantileStats' num_quantile_bins


def episode_stats(episode_data: dict[str, np.ndarray], features: dict, masks: dict[str, np.ndarray] | None = None) -> dict[str, dict]:
    """`compute_episode_stats(episode_data, features)`, keys in the same order, values equal;
    masks: {column: (N, D) bool} for the columns whose statistics are mask-aware (state, action).

    (lerobot's RunningQuantileStats always uses DEFAULT_QUANTILES, whatever quantile_list
    compute_episode_stats is given, so this takes none.)"""
    quantiles = list(DEFAULT_QUANTILES)
    masks = {k: m for k, m in (masks or {}).items() if k in episode_data and _maskable(episode_data[k], m)}
    fast = {k for k, v in episode_data.items() if _vectorizable(v, features[k])}
    others = {k: v for k, v in episode_data.items() if k not in fast}
    rest = compute_stats.compute_episode_stats(others, features) if others else {}
    together = _exact_together({k: v for k, v in episode_data.items() if k in fast and k not in masks and len(v) >= 2})
    out = {}
    for key, values in episode_data.items():
        if key in masks:
            out[key] = masked_column_stats(values, masks[key], quantiles)
        elif key in fast and len(values) < 2:
            out[key] = basic_stats(values)
        elif key in together:
            out[key] = together[key]
        elif key in fast:
            out[key] = column_stats(values.reshape(len(values), -1), quantiles)  # (N,) as lerobot's (N, 1): (1,) stats
        elif key in rest:
            out[key] = rest[key]
    return out


def _exact_together(columns: dict[str, np.ndarray]) -> dict[str, dict[str, np.ndarray]]:
    """`column_stats` of the one-dimension integer columns (frame and episode indices, ids) in one
    call, each column's stats as its own call gives them. Alone, a (N, 1) column's mean is a
    pairwise sum and beside others a running one; they agree only where every partial sum is
    exact, so integers whose squares summed stay below 2^53 join (all float64 once promoted, so
    the dtype rule of the quantiles, per row, cannot differ either). Fewer than 2: none."""
    ints = {k: v.reshape(len(v)) for k, v in columns.items() if v.ndim == 1 or v.shape[1] == 1}
    ints = {k: v for k, v in ints.items() if v.dtype.kind in "iu" and np.result_type(v.dtype, np.float32) == np.float64}
    ints = {k: v for k, v in ints.items() if float(np.abs(v.astype(np.float64)).max()) ** 2 * len(v) < 2.0**53}
    if len(ints) < 2 or len({len(v) for v in ints.values()}) != 1:
        return {}
    stats = column_stats(np.stack(list(ints.values()), axis=1), list(DEFAULT_QUANTILES))  # (N, k)
    return {k: {s: v.copy() if s == "count" else v[i : i + 1].copy() for s, v in stats.items()} for i, k in enumerate(ints)}


def _vectorizable(values, feature: dict) -> bool:
    return (
        feature["dtype"] not in {"string", "language", "image", "video"}
        and isinstance(values, np.ndarray)
        and values.ndim in (1, 2)
        and values.shape[0] >= 1
        and (values.ndim == 1 or values.shape[1] >= 1)
        and (values.dtype.kind in "biuf")
        and bool(np.isfinite(values).all())  # lerobot's histograms of inf / nan are its own; left to it
    )


def slot_masks(episode_data: dict) -> dict[str, np.ndarray]:
    """{state / action column: its mask column} of an episode's columns (those present)."""
    from rhinovla_data.contract.columns import ACTION, ACTION_MASK, STATE, STATE_MASK

    return {v: np.asarray(episode_data[m]) for v, m in ((STATE, STATE_MASK), (ACTION, ACTION_MASK)) if v in episode_data and m in episode_data}


def mask_aware(stats: dict[str, dict], episode_data: dict) -> dict[str, dict]:
    """lerobot's episode `stats` (compute_episode_stats of `episode_data`) with state and action mask-aware."""
    quantiles = list(DEFAULT_QUANTILES)
    for key, mask in slot_masks(episode_data).items():
        values = np.asarray(episode_data[key])
        if key in stats and _maskable(values, mask):
            stats[key] = masked_column_stats(values, mask, quantiles)
    return stats


def _maskable(values, mask) -> bool:
    values, mask = np.asarray(values), np.asarray(mask)
    return values.ndim == 2 and values.shape == mask.shape and values.dtype.kind == "f" and bool(np.isfinite(values).all())


# What a slot masked in every frame gets (check/stats.py IDENTITY, the stats.json rule): every
# lerobot normalization mode maps its 0 to 0
IDENTITY = {"min": -1.0, "max": 1.0, "mean": 0.0, "std": 1.0, "q01": -1.0, "q10": -1.0, "q50": 0.0, "q90": 1.0, "q99": 1.0}


def masked_column_stats(values: np.ndarray, mask: np.ndarray, quantiles: list[float]) -> dict[str, np.ndarray]:
    """`column_stats` of (N, D) `values` per slot over the frames where `mask` (N, D) is true; the
    identity for a slot masked in every frame; `count` = [N]. Unmasked: `column_stats` itself.

    Slots with the same mask column share one `column_stats` call on their common rows (most
    episodes have two or three patterns: always active, never active, and a few partial ones)."""
    mask = np.asarray(mask, dtype=bool)
    if mask.all():
        return column_stats(values, quantiles)
    n, d = values.shape
    dtype = np.result_type(values.dtype, np.float32)  # column_stats' min / max / mean / std
    qkeys = [f"q{int(q * 100):02d}" for q in quantiles]
    out = {k: np.empty(d, dtype) for k in ("min", "max", "mean", "std")}
    out["count"] = np.array([n])
    out |= {k: np.empty(d, np.float64) for k in qkeys}
    packed = np.packbits(mask, axis=0)  # (N/8, D): each slot's mask column as bytes
    patterns: dict[bytes, list[int]] = {}
    for col in range(d):
        patterns.setdefault(packed[:, col].tobytes(), []).append(col)
    for cols in patterns.values():  # slots with one mask column
        rows = mask[:, cols[0]]  # (N,)
        if not rows.any():
            for k in out:
                if k != "count":
                    out[k][cols] = IDENTITY[k]
            continue
        part = column_stats(values[rows][:, cols], quantiles)
        for k in out:
            if k != "count":
                out[k][cols] = part[k]
    return out


def column_stats(values: np.ndarray, quantiles: list[float]) -> dict[str, np.ndarray]:
    """RunningQuantileStats().update(values); get_statistics() for one (N, D) batch."""
    batch = values.astype(np.result_type(values.dtype, np.float32), copy=False)  # lerobot's promotion
    n = len(batch)
    lo, hi = np.min(batch, axis=0), np.max(batch, axis=0)  # (D,)
    mean = np.mean(batch, axis=0)  # (D,)
    mean_sq = np.mean(batch**2, axis=0)  # (D,)
    mean += (mean - mean) * (n / n)  # lerobot's running update on its first batch (keeps inf / nan as it does)
    mean_sq += (mean_sq - mean_sq) * (n / n)
    stats = {
        "min": lo.copy(),
        "max": hi.copy(),
        "mean": mean.copy(),
        "std": np.sqrt(np.maximum(0, mean_sq - mean**2)),
        "count": np.array([n]),
    }
    ordered = np.sort(batch, axis=0)  # (N, D)
    edges = Edges(lo, hi)
    targets = np.array([q * n for q in quantiles])  # (Q,) lerobot's q x n, as Python floats
    kth = ordered[[min(max(math.ceil(t), 1), n) - 1 for t in targets]]  # (Q, D) the first value whose cumulative count reaches q x n
    idx = np.clip(edges.count_le(kth) - 1, 0, BINS - 1)  # (Q, D) the bin holding the kth value; the last bin is closed
    idx[targets <= 0] = 0
    left, right = edges.at(idx), edges.at(np.minimum(idx + 1, BINS))  # (Q, D) in the edges' dtype
    before, upto = np.split(_count_lt(ordered, np.concatenate([left, right])).astype(np.float64), 2)  # (Q, D) cumsum[idx - 1], cumsum[idx]
    upto[idx == BINS - 1] = n
    in_bin = upto - before
    with np.errstate(divide="ignore", invalid="ignore"):
        inside = left + (targets[:, None] - before) / in_bin * (right - left)  # (Q, D) float64, as lerobot's scalar arithmetic
    on_edge = (idx == 0) | (in_bin == 0)  # lerobot returns the edge itself (its dtype) there
    value = np.where(idx == 0, edges.at(np.zeros_like(idx)), np.where(in_bin == 0, left, inside))  # (Q, D)
    for q, row, edge in zip(quantiles, value, on_edge.all(axis=1), strict=True):
        # np.array() of lerobot's per-dimension scalars is float64 unless every one was an edge
        stats[f"q{int(q * 100):02d}"] = row.astype(edges.dtype if edge else np.float64)
    return stats


class Edges:
    """The (BINS+1, D) bin edges lerobot's histograms use, column d `np.linspace(lo[d] - 1e-10,
    hi[d] + 1e-10, BINS + 1)` to the bit, computed only where they are read.

    numpy's linspace gives edge i as `i * step + start` (step = (stop - start) / BINS), or as
    `i / BINS * (stop - start) + start` for a call with a zero step (a constant column, or a step
    lost to underflow), and the last edge as stop; each is one rounding per operation in the
    column's dtype, so the same operations on (D,) vectors give the same bits. The edges of a
    column never decrease, so a binary search over them is searchsorted's."""

    def __init__(self, lo: np.ndarray, hi: np.ndarray):
        self.start, self.stop = lo - 1e-10, hi + 1e-10  # (D,) in lo's dtype, as lerobot's scalar expressions
        self.dtype = self.start.dtype
        with np.errstate(over="ignore"):  # a range past the dtype's largest: inf, as in lerobot's linspace
            self.delta = np.subtract(self.stop, self.start, dtype=self.dtype)  # (D,)
        self.step = self.delta / BINS  # (D,)
        self.zero = self.step == 0  # (D,) numpy's any_step_zero, per column (one linspace call per kind)
        self.any_zero = bool(self.zero.any())

    def at(self, idx: np.ndarray) -> np.ndarray:
        """(..., D) edges at integer indices (..., D) in [0, BINS]."""
        i = idx.astype(self.dtype)
        with np.errstate(invalid="ignore", over="ignore"):  # a range past the dtype's largest: lerobot's linspace gives inf / nan too
            value = i * self.step + self.start
            if self.any_zero:
                value = np.where(self.zero, i / BINS * self.delta + self.start, value)
        return np.where(idx == BINS, self.stop, value).astype(self.dtype, copy=False)

    def count_le(self, x: np.ndarray) -> np.ndarray:
        """(Q, D): how many edges of column d are <= x[:, d] (searchsorted side='right').

        The count the edge formula gives, checked against the two edges around it (all or none
        where every edge is `start`); where that fails (x within a rounding of an edge), a binary
        search in a checked bracket of 4 around it, or over all of [0, BINS + 1] (a step lost to
        underflow)."""
        regular = ~self.zero & np.isfinite(self.step)  # (D,) the edges follow i * step + start
        with np.errstate(all="ignore"):
            guess = (x.astype(np.float64) - self.start) / np.where(regular, self.step, 1).astype(np.float64)  # (Q, D)
        count = np.floor(np.clip(np.nan_to_num(guess, nan=0.0), -1, BINS)).astype(np.int64) + 1  # (Q, D) in [0, BINS + 1]
        held = regular & self._brackets(count, count, x)
        flat = self.delta == 0  # (D,) every edge is start: all of them or none are <= x
        count = np.where(flat, np.where(self.start <= x, BINS + 1, 0), count)
        held |= flat
        if held.all():
            return count
        # elsewhere a bracket of 4 around the formula's count, checked the same way, else all of [0, BINS + 1]
        below, above = np.clip(count - 2, 0, BINS + 1), np.clip(count + 2, 0, BINS + 1)
        bracket = regular & self._brackets(below, above, x)
        lo = np.where(held, count, np.where(bracket, below, 0))  # (Q, D)
        hi = np.where(held, count, np.where(bracket, above, BINS + 1))
        while (open_ := lo < hi).any():
            mid = (lo + hi) // 2
            le = self.at(np.minimum(mid, BINS)) <= x
            lo = np.where(open_ & le, mid + 1, lo)
            hi = np.where(open_ & ~le, mid, hi)
        return lo

    def _brackets(self, lo: np.ndarray, hi: np.ndarray, x: np.ndarray) -> np.ndarray:
        """(Q, D): whether count_le(x) lies in [lo, hi]: every edge before `lo` is <= x and edge `hi` is not
        (edges never decrease; lo = 0 and hi = BINS + 1 hold by themselves)."""
        around = self.at(np.clip(np.stack([lo - 1, hi]), 0, BINS))  # (2, Q, D)
        return ((lo == 0) | (around[0] <= x)) & ((hi == BINS + 1) | ~(around[1] <= x))


_COMPARISONS = 1 << 22  # booleans of one comparison in _count_lt (4 MB)


def _count_lt(ordered: np.ndarray, values: np.ndarray) -> np.ndarray:
    """(K, D): per column d, how many ordered[:, d] are < values[k, d] (searchsorted side='left'),
    a few million comparisons at a time."""
    n, d = ordered.shape
    rows = max(1, _COMPARISONS // max(1, n * d))
    parts = [(ordered[None] < values[k : k + rows, None, :]).sum(axis=1) for k in range(0, len(values), rows)]
    return np.concatenate(parts) if len(parts) > 1 else parts[0]


def refresh_episode_stats(root) -> int:
    """Make the state / action statistics of every row of a dataset's meta/episodes mask-aware
    (datasets written before they were; `rhinovla-stats` calls it). Each episodes file is
    rewritten (temp file + rename) with the same schema; returns the number of episodes.

    The episodes' rows are read from the data files in one pass per file (an episode is
    [dataset_from_index, dataset_to_index) of the global `index`, as lerobot records it)."""
    from pathlib import Path

    import pyarrow as pa
    import pyarrow.parquet as pq

    from rhinovla_data.contract.atomic import staging_dir
    from rhinovla_data.contract.columns import ACTION, ACTION_MASK, STATE, STATE_MASK, resolve
    from rhinovla_data.contract.files import data_files, flat_column

    root = Path(root)
    quantiles = list(DEFAULT_QUANTILES)
    stats: dict[int, dict[str, dict]] = {}
    for f in data_files(root):
        names = resolve([STATE, STATE_MASK, ACTION, ACTION_MASK], pq.ParquetFile(f).schema_arrow.names)
        t = pq.read_table(f, columns=["episode_index", *names.values()])
        ep = t.column("episode_index").to_numpy()
        cols = {c: flat_column(t.column(n)) for c, n in names.items()}
        bounds = np.flatnonzero(np.diff(ep)) + 1
        for lo, hi in zip(np.r_[0, bounds], np.r_[bounds, len(ep)], strict=True):
            stats[int(ep[lo])] = {v: masked_column_stats(cols[v][lo:hi], cols[m][lo:hi].astype(bool), quantiles)
                                  for v, m in ((STATE, STATE_MASK), (ACTION, ACTION_MASK))}
    n = 0
    for f in sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet")):
        table = pq.read_table(f)
        rows = [stats[int(e)] for e in table.column("episode_index").to_pylist()]
        for key in (STATE, ACTION):
            for stat in rows[0][key] if rows else ():
                col = f"stats/{key}/{stat}"
                if col in table.column_names:
                    i = table.column_names.index(col)
                    table = table.set_column(i, col, pa.array([np.asarray(r[key][stat]).tolist() for r in rows], type=table.schema.field(col).type))
        tmp = staging_dir(f, "stats")
        pq.write_table(table, tmp)
        tmp.replace(f)
        n += table.num_rows
    return n
