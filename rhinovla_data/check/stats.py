"""Masked normalization statistics of a written dataset, exact, from partials that add (format: contract.norm_stats).

For one robot instance, per slot d: mean, std, min, max, the quantiles and count over the frames
where mask[:, d] is true. Slots never active get None everywhere and count 0.

- `masked_stats(values, mask)` (contract.norm_stats): in memory, brute force (np.quantile, 'linear').
- `stream_norm_stats(root)`: streamed over the parquet files in record batches, never holding a
  whole column, and exact. Everything is computed from partials that ADD: whatever way the data is
  cut into parts (record batches, files, the output files of a parallel merge, in any order), the
  result is the same to the bit. That is what lets a merge compute them in its workers
  (write/merge.py) and the validator recompute them from the final files and get the same numbers.

    pass 1 (`Partial`) per slot: count, min, max, the sum and the sum of squares as exact integers,
        and a histogram of the first `b` bits (bins = 2^b) of each value's order key.
          - exact sums: a value is M x 2^e (frexp; M an integer of 24 bits for float32 data, 53
            for float64); M is cut into limbs of w bits, whose sums per exponent np.bincount adds
            exactly in float64 (they stay below 2^53), then folded into Python integers. x^2 is
            M^2 x 2^2e: the limbs' products, by power of 2^w, the same way.
          - mean = sum / count, std = sqrt((count x sumsq - sum^2) / count^2): the correctly
            rounded values of the exact quantities (numpy's pairwise sums differ by its rounding,
            ~1e-16 relative).
          - order key: the IEEE bits with the sign bit flipped (all bits, for negatives), so the
            integer order is the value order; -0.0 is counted as 0.0.
    passes 2+ (`Scan`): numpy's 'linear' quantile needs the order statistics of rank
        floor((n-1)q) and the next one. The histogram gives the bin holding each needed rank and
        the rank inside it; a pass collects the keys of a bin holding at most `cap` values (the
        one is selected with np.partition), or histograms the next b bits of a larger bin's keys.
        Each level fixes b more bits of the key: a float32 slot needs at most ceil(32 / b) levels.
        A bin whose members are all equal is resolved at once.
  Memory is O(slots x bins + cap), whatever the dataset size.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rhinovla_data.contract.atomic import write_json_atomic
from rhinovla_data.contract.files import data_files, vector_batches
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


def quantile_key(q: float) -> str:
    """0.01 -> "q01", 0.5 -> "q50" (lerobot's and our stats key of a quantile)."""
    return f"q{round(q * 100):02d}"


class EmptyStatsError(StatsError):
    """The source holds no row at all."""


# -- order keys and exact sums ------------------------------------------------------------------

# per value dtype: (key bits, unsigned view, mantissa bits p, limb bits w, limbs k, lowest frexp exponent)
# Limb sums stay exact in float64 while count x k x 2^2w < 2^53: float32 data at any batch size
# below 2^28 values, float64 data up to CHUNK values per np.bincount call.
_FORMATS = {
    np.dtype(np.float32): (32, np.uint32, 24, 12, 2, -148),
    np.dtype(np.float64): (64, np.uint64, 53, 18, 3, -1073),
}
SCALE = -1126  # sums are integers in units of 2^SCALE (sums of squares: 2^(2 SCALE)); below every value's last bit
CHUNK = 1 << 15  # values per np.bincount call (float64 limbs)
FOLD_EVERY = 1 << 24  # values between folds of the int64 limb sums into Python integers (far from overflow)


def value_dtype(values: np.ndarray) -> np.dtype:
    """float32 stays float32 (its keys are 32 bits); every other number is read as float64."""
    return np.dtype(np.float32) if values.dtype == np.float32 else np.dtype(np.float64)


def order_keys(x: np.ndarray) -> np.ndarray:
    """Unsigned integers ordered as the (finite, -0.0-free) float values x are."""
    bits, utype = _FORMATS[x.dtype][:2]
    u = x.view(utype)
    top = utype(1 << (bits - 1))
    return np.where(u & top, ~u, u | top)


def key_value(key: int, dtype: np.dtype) -> float:
    """The float whose order key is `key`."""
    bits, utype = _FORMATS[dtype][:2]
    top = 1 << (bits - 1)
    u = key ^ top if key & top else ~key & ((1 << bits) - 1)
    return float(np.array([u], dtype=utype).view(dtype)[0])


class _ExactSums:
    """Per slot sum(x) and sum(x^2) of one dtype's values, exact (see the module docstring)."""

    def __init__(self, dtype: np.dtype, dim: int):
        self.dtype, self.dim = dtype, dim
        _, _, self.p, self.w, self.k, self.e_lo = _FORMATS[dtype]
        self.buckets = {np.dtype(np.float32): 128 + 149, np.dtype(np.float64): 1024 + 1074}[dtype]
        self.s1 = [0] * dim  # sum(x) in units of 2^SCALE
        self.s2 = [0] * dim  # sum(x^2) in units of 2^(2 SCALE)
        self._acc1 = np.zeros((self.k, dim * self.buckets), np.int64)  # limb i of M, per (slot, exponent)
        self._acc2 = np.zeros((2 * self.k - 1, dim * self.buckets), np.int64)  # coefficient of 2^(w t) in M^2
        self._pending = 0

    def add(self, x: np.ndarray, slots: np.ndarray) -> None:
        """x: (n,) active values of this dtype, slots: (n,) their slot."""
        step = CHUNK if self.dtype == np.float64 else len(x) or 1
        for a in range(0, len(x), step):
            self._add(x[a:a + step], slots[a:a + step])

    def _add(self, x: np.ndarray, slots: np.ndarray) -> None:
        m, e = np.frexp(x.astype(np.float64))
        big = np.abs(m) * float(1 << self.p)  # an integer below 2^p, exactly
        mag = big.astype(np.int64)
        neg = m < 0
        idx = slots.astype(np.int64) * self.buckets + (e.astype(np.int64) - self.e_lo)
        size = self.dim * self.buckets
        mask = (1 << self.w) - 1
        limbs = [(mag >> (self.w * i)) & mask for i in range(self.k)]
        for i, limb in enumerate(limbs):
            signed = np.where(neg, -limb, limb).astype(np.float64)
            self._acc1[i] += np.bincount(idx, weights=signed, minlength=size).astype(np.int64)
        for t in range(2 * self.k - 1):
            coef = sum(limbs[i] * limbs[t - i] for i in range(max(0, t - self.k + 1), min(t, self.k - 1) + 1))
            self._acc2[t] += np.bincount(idx, weights=coef.astype(np.float64), minlength=size).astype(np.int64)
        self._pending += len(x)
        if self._pending >= FOLD_EVERY:
            self.fold()

    def fold(self) -> None:
        """Move the int64 limb sums into the Python integers s1, s2."""
        if not self._pending:
            return
        for acc, out, power in ((self._acc1, self.s1, 1), (self._acc2, self.s2, 2)):
            for t, row in enumerate(acc):
                for flat in np.flatnonzero(row):
                    d, b = divmod(int(flat), self.buckets)
                    e = b + self.e_lo
                    shift = self.w * t + power * (e - self.p - SCALE)  # value x 2^(-power SCALE)
                    out[d] += int(row[flat]) << shift
            acc[:] = 0
        self._pending = 0

    def merge(self, other: _ExactSums) -> None:
        self.fold()
        other.fold()
        self.s1 = [a + b for a, b in zip(self.s1, other.s1, strict=True)]
        self.s2 = [a + b for a, b in zip(self.s2, other.s2, strict=True)]

    def mean_std(self, d: int, n: int) -> tuple[float, float]:
        """The correctly rounded mean and sqrt(correctly rounded variance) of slot d's n values."""
        self.fold()
        s1, s2 = self.s1[d], self.s2[d]
        mean = s1 / (n << -SCALE)
        var = (n * s2 - s1 * s1) / ((n * n) << (-2 * SCALE))
        return mean, math.sqrt(var)

    def __getstate__(self) -> dict:
        self.fold()
        return {k: v for k, v in self.__dict__.items() if k not in ("_acc1", "_acc2")}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._acc1 = np.zeros((self.k, self.dim * self.buckets), np.int64)
        self._acc2 = np.zeros((2 * self.k - 1, self.dim * self.buckets), np.int64)


# -- pass 1: the additive partial ---------------------------------------------------------------


def _bits_per_level(bins: int) -> int:
    if bins < 2 or bins & (bins - 1):
        raise ValueError(f"bins must be a power of 2 >= 2, got {bins}")
    return bins.bit_length() - 1


def _active(v: np.ndarray, m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(values, slots) of the active entries of a (n, D) batch, slot-major; -0.0 read as 0.0."""
    vt, mt = v.T, m.T
    slots = np.nonzero(mt)[0]
    x = vt[mt].astype(value_dtype(v), copy=False) + value_dtype(v).type(0)  # -0.0 + 0.0 = 0.0
    return x, slots


@dataclass
class _Kind:
    """Pass-1 statistics of one kind (state or action) over a part."""

    dtype: np.dtype
    count: np.ndarray  # (D,) int64
    vmin: np.ndarray  # (D,) float64, inf where none
    vmax: np.ndarray  # (D,) float64, -inf where none
    sums: _ExactSums
    hist: np.ndarray  # (D, bins) int64: the first level of every slot's order keys

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        flat = np.flatnonzero(self.hist)  # sparse on the wire: a part fills few bins
        state["hist"] = (self.hist.shape, flat.astype(np.int64), self.hist.reshape(-1)[flat])
        return state

    def __setstate__(self, state: dict) -> None:
        shape, flat, counts = state.pop("hist")
        hist = np.zeros(shape, np.int64)
        hist.reshape(-1)[flat] = counts
        self.__dict__.update(state, hist=hist)


class Partial:
    """Pass-1 statistics of a part of the data (module docstring); `merge` adds another part's.

        p = Partial(); p.add({"state": (values (n, D), mask (n, D)), ...}, where=file, row0=first row)
    """

    def __init__(self, bins: int = 2048):
        self.bins, self.b = bins, _bits_per_level(bins)
        self.kinds: dict[str, _Kind] = {}

    def add(self, data: dict[str, tuple[np.ndarray, np.ndarray]], where: Any = "", row0: int = 0) -> None:
        """One batch per kind; a non-finite active value raises StatsError naming `where`, row and slot."""
        for kind, (v, m) in data.items():
            m = np.asarray(m, dtype=bool)
            bad = m & ~np.isfinite(v)
            if bad.any():
                r, d = (int(i) for i in np.argwhere(bad)[0])
                raise StatsError(
                    f"{where}: row {row0 + r}: {KINDS.get(kind, (kind,))[0]}[{d}] = {np.float64(v[r, d])!r} in an active slot "
                    "(rule: active values must be finite; mask the slot or fix the source)"
                )
            dim, dtype = v.shape[1], value_dtype(v)
            k = self.kinds.get(kind)
            if k is None:
                k = self.kinds[kind] = _Kind(dtype, np.zeros(dim, np.int64), np.full(dim, np.inf), np.full(dim, -np.inf),
                                             _ExactSums(dtype, dim), np.zeros((dim, self.bins), np.int64))
            elif k.dtype != dtype:
                raise StatsError(f"{where}: {KINDS.get(kind, (kind,))[0]} is stored as {dtype} here and as {k.dtype} before it "
                                 "(rule: a column has one type in every file)")
            x, slots = _active(v, m)
            counts = np.bincount(slots, minlength=dim)
            k.count += counts
            if not len(x):
                continue
            starts = np.r_[0, np.cumsum(counts)[:-1]]
            has = counts > 0
            k.vmin[has] = np.minimum(k.vmin[has], np.minimum.reduceat(x, starts[has]))
            k.vmax[has] = np.maximum(k.vmax[has], np.maximum.reduceat(x, starts[has]))
            k.sums.add(x, slots)
            bits = _FORMATS[dtype][0]
            digits = (order_keys(x) >> (bits - self.b)).astype(np.int64)
            k.hist += np.bincount(slots * self.bins + digits, minlength=dim * self.bins).reshape(dim, self.bins)

    def merge(self, other: Partial) -> Partial:
        if other.bins != self.bins:
            raise ValueError(f"partials of {self.bins} and {other.bins} bins do not add")
        for kind, o in other.kinds.items():
            k = self.kinds.get(kind)
            if k is None:
                self.kinds[kind] = o
                continue
            if k.dtype != o.dtype:
                raise StatsError(f"{KINDS.get(kind, (kind,))[0]} is stored as {o.dtype} in one part and as {k.dtype} in another "
                                 "(rule: a column has one type in every file)")
            # new arrays, not in place: a part's arrays may be read-only (Ray hands results over without copying)
            k.count = k.count + o.count
            k.vmin, k.vmax = np.minimum(k.vmin, o.vmin), np.maximum(k.vmax, o.vmax)
            k.sums.merge(o.sums)
            k.hist = k.hist + o.hist
        return self


# -- passes 2+: selecting the order statistics ------------------------------------------------


@dataclass
class _Target:
    """Order statistic `rank` (0-based among the active values of one slot) being located."""

    kind: str
    slot: int
    rank: int
    prefix: int = 0  # the key bits fixed so far
    shift: int = 0  # how many low key bits are still open
    rank_in: int = 0  # rank among the keys that start with `prefix`
    members: int = 0  # how many keys start with `prefix`
    value: float | None = None

    def question(self, cap: int) -> tuple[str, int, int, int, bool]:
        return (self.kind, self.slot, self.prefix, self.shift, self.members <= cap)


@dataclass
class Scan:
    """One selection pass: for each (kind, slot, prefix, shift, collect), over the keys of the slot's
    active values that start with `prefix` (key >> shift == prefix): their keys (collect) or a
    histogram of their next bits, and their smallest and largest key. Runs on any part of the data."""

    b: int
    questions: list[tuple[str, int, int, int, bool]]

    def run(self, batches: Iterable[tuple[Any, int, dict[str, tuple[np.ndarray, np.ndarray]]]]) -> ScanResult:
        res = ScanResult(self)
        by_slot: dict[tuple[str, int], list[int]] = {}
        for i, (kind, slot, *_rest) in enumerate(self.questions):
            by_slot.setdefault((kind, slot), []).append(i)
        kinds = {kind for kind, _ in by_slot}
        for _f, _row0, data in batches:
            for kind, (v, m) in data.items():
                if kind not in kinds:
                    continue
                x, slots = _active(v, np.asarray(m, dtype=bool))
                if not len(x):
                    continue
                keys = order_keys(x)
                bounds = np.searchsorted(slots, np.arange(v.shape[1] + 1))
                for (k, slot), qs in by_slot.items():
                    if k != kind:
                        continue
                    own = keys[bounds[slot]:bounds[slot + 1]]
                    for i in qs:
                        res.add(i, own)
        return res


class ScanResult:
    """What a Scan found in a part; `merge` adds another part's."""

    def __init__(self, scan: Scan):
        self.scan = scan
        self.keys: dict[int, list[np.ndarray]] = {}
        self.hist: dict[int, np.ndarray] = {}
        self.lo: dict[int, int] = {}
        self.hi: dict[int, int] = {}

    def add(self, i: int, keys: np.ndarray) -> None:
        _kind, _slot, prefix, shift, collect = self.scan.questions[i]
        members = keys[(keys >> shift) == prefix] if shift < keys.dtype.itemsize * 8 else keys
        if not members.size:
            return
        lo, hi = int(members.min()), int(members.max())
        self.lo[i] = min(self.lo.get(i, lo), lo)
        self.hi[i] = max(self.hi.get(i, hi), hi)
        if collect:
            self.keys.setdefault(i, []).append(members)
            return
        width = min(self.scan.b, shift)
        digits = ((members >> (shift - width)) & ((1 << width) - 1)).astype(np.int64)
        h = np.bincount(digits, minlength=1 << width)
        self.hist[i] = self.hist[i] + h if i in self.hist else h

    def merge(self, other: ScanResult) -> ScanResult:
        for i, parts in other.keys.items():
            self.keys.setdefault(i, []).extend(parts)
        for i, h in other.hist.items():
            self.hist[i] = self.hist[i] + h if i in self.hist else h
        for i, lo in other.lo.items():
            self.lo[i] = min(self.lo.get(i, lo), lo)
        for i, hi in other.hi.items():
            self.hi[i] = max(self.hi.get(i, hi), hi)
        return self


def exact_stats(
    first: Partial, scan: Callable[[Scan], ScanResult], *, where: str, cap: int = 1 << 20, quantiles: tuple[float, ...] = QUANTILES,
    keys: Callable[[str, int], np.ndarray] | None = None,
) -> dict[str, Any]:
    """The statistics of the data `first` was computed over: `scan(Scan)` runs a selection pass over
    ALL of it (in this process, or mapped over parts and merged) until every order statistic is known.
    `keys(kind, slot)`: the order keys of all of a slot's active values, where the caller holds them
    (`held_stats`): each order statistic is then selected from them at once, with no pass."""
    stat_keys = ("mean", "std", "min", "max", *map(quantile_key, quantiles))
    if not first.kinds:
        raise EmptyStatsError(f"{where}: no rows (rule: statistics need a non-empty dataset)")
    targets: list[_Target] = []
    for kind, k in first.kinds.items():
        bits = _FORMATS[k.dtype][0]
        for d, n in enumerate(int(c) for c in k.count):
            if n == 0:
                continue
            slot = [_Target(kind, d, r, shift=bits, rank_in=r) for r in sorted({r for q in quantiles for r in linear_quantile_ranks(n, q)[:2]})]
            if k.vmin[d] == k.vmax[d]:
                for t in slot:
                    t.value = float(k.vmin[d])
            elif keys is not None:  # the k-th smallest key, as a selection pass ending in a collected bin finds it
                ranks = [t.rank for t in slot]
                chosen = np.partition(keys(kind, d), ranks)[ranks]
                for t, key in zip(slot, chosen, strict=True):
                    t.value = key_value(int(key), k.dtype)
            else:
                for t in slot:
                    _descend(t, k.hist[d], first.b)
            targets += slot
    while pending := [t for t in targets if t.value is None]:
        questions = sorted({t.question(cap) for t in pending})
        index = {q: i for i, q in enumerate(questions)}
        found = scan(Scan(first.b, questions))
        for t in pending:
            i = index[t.question(cap)]
            dtype = first.kinds[t.kind].dtype
            if questions[i][4]:  # collected
                keys = np.concatenate(found.keys[i])
                t.value = key_value(int(np.partition(keys, t.rank_in)[t.rank_in]), dtype)
            elif found.lo[i] == found.hi[i]:  # every member equal (e.g. a gripper parked at 0)
                t.value = key_value(found.lo[i], dtype)
            else:
                _descend(t, found.hist[i], first.b)
                if t.shift == 0:
                    t.value = key_value(t.prefix, dtype)

    value = {(t.kind, t.slot, t.rank): t.value for t in targets}
    out: dict[str, Any] = {}
    for kind, k in first.kinds.items():
        res: dict[str, list[Any]] = {s: [] for s in (*stat_keys, "count")}
        for d, n in enumerate(int(c) for c in k.count):
            res["count"].append(n)
            if n == 0:
                for s in stat_keys:
                    res[s].append(None)
                continue
            qs = []
            for q in quantiles:
                a, b, g = linear_quantile_ranks(n, q)
                qs.append(lerp(value[kind, d, a], value[kind, d, b], g))
            mean, std = k.sums.mean_std(d, n)
            for s, x in zip(stat_keys, (mean, std, k.vmin[d], k.vmax[d], *qs), strict=True):
                res[s].append(float(x))
        out[kind] = res
    return out


def _descend(t: _Target, hist: np.ndarray, b: int) -> None:
    """Fix the next min(b, t.shift) bits of t's key from `hist`, the histogram of those bits over
    the keys that start with t.prefix (at the first level: the first b bits of every key)."""
    width = min(b, t.shift)
    cum = np.cumsum(hist)
    digit = int(np.searchsorted(cum, t.rank_in, side="right"))
    t.rank_in -= int(cum[digit - 1]) if digit else 0
    t.members = int(hist[digit])
    t.prefix = (t.prefix << width) | digit
    t.shift -= width


# -- datasets -----------------------------------------------------------------------------------

Batches = Callable[[], Iterator[tuple[Any, int, dict[str, tuple[np.ndarray, np.ndarray]]]]]
# Rows per record batch: what a pass holds at once (1024 x 72 float32 = 0.3 MB per array), so
# memory stops growing with the dataset past about one episode; more rows per batch buy little
# speed (the per-batch work is vectorized over rows; bench/results/memory.md measures the memory).
BATCH_ROWS = 1024


def held_stats(first: Partial, parts: list[dict[str, tuple[np.ndarray, np.ndarray]]], *, where: str,
               quantiles: tuple[float, ...] = QUANTILES) -> dict[str, Any]:
    """`exact_stats` of data this process holds: `parts` are the {kind: (values (n, D), mask (n, D))}
    batches `first` was computed over (in any cut). The same numbers as streaming them from files."""
    held: dict[str, tuple[np.ndarray, np.ndarray]] = {}  # kind -> (keys grouped by slot, each slot's [start, end))

    def slot_keys(kind: str, slot: int) -> np.ndarray:
        if kind not in held:
            active = [_active(v, np.asarray(m, dtype=bool)) for v, m in (p[kind] for p in parts if kind in p)]
            slots = np.concatenate([s for _, s in active])
            order = np.argsort(slots, kind="stable")
            keys = order_keys(np.concatenate([x for x, _ in active]))[order]
            held[kind] = (keys, np.searchsorted(slots[order], np.arange(first.kinds[kind].count.size + 1)))
        keys, bounds = held[kind]
        return keys[bounds[slot] : bounds[slot + 1]]

    return exact_stats(first, lambda s: s.run(("", 0, p) for p in parts), where=where, quantiles=quantiles, keys=slot_keys)


def file_batches(files: list[Path], batch_rows: int = BATCH_ROWS) -> Batches:
    """Re-iterable (file, first row, {kind: (values (n, 72), mask (n, 72) bool)}) over data files."""
    columns = [c for pair in KINDS.values() for c in pair]

    def batches():
        for f in files:
            for row0, cols in vector_batches(f, columns, batch_rows):
                yield f, row0, {kind: (cols[v], cols[m].astype(bool)) for kind, (v, m) in KINDS.items()}

    return batches


def dataset_batches(roots: Path | list[Path], batch_rows: int = BATCH_ROWS) -> Batches:
    """Re-iterable (file, first row, {kind: (values (n, 72), mask (n, 72) bool)}) over datasets."""
    roots = [Path(r) for r in (roots if isinstance(roots, list) else [roots])]
    return file_batches([f for r in roots for f in data_files(r)], batch_rows)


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
    first = Partial(bins)
    for f, row0, data in batches():
        first.add(data, f, row0)
    return exact_stats(first, lambda s: s.run(batches()), where=where, cap=cap, quantiles=quantiles)


LEROBOT_QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)  # the quantiles lerobot 0.6 keeps in meta/stats.json
# What a slot masked in every frame gets in meta/stats.json: MEAN_STD, MIN_MAX, QUANTILES and
# QUANTILE10 normalization all map its 0 to exactly 0 (SPEC section 3).
IDENTITY = {"mean": 0.0, "std": 1.0, "min": -1.0, "max": 1.0, "q01": -1.0, "q10": -1.0, "q50": 0.0, "q90": 1.0, "q99": 1.0}


HELD_BYTES = 16 << 20  # the state / action arrays a writer keeps for its finish (~23,000 frames of 72 slots)


class WrittenStats:
    """`dataset_norm_stats` of a dataset as it is written: pass 1 over the episodes as they are added
    (in batches of BATCH_ROWS or more: a pass-1 call costs ~1 ms whatever its rows), and the episodes
    themselves while they fit in `held_bytes`; `stats(root)` then selects every order statistic from
    them (`held_stats`), else in passes over the finished data files."""

    def __init__(self, held_bytes: int | None = None):
        self.first = Partial()
        self.held: list[dict[str, tuple[np.ndarray, np.ndarray]]] | None = []
        self._pending: list[tuple[str, dict[str, tuple[np.ndarray, np.ndarray]]]] = []
        self._rows = self._bytes = 0
        self._cap = HELD_BYTES if held_bytes is None else held_bytes

    def add(self, data: dict[str, tuple[np.ndarray, np.ndarray]], where: str) -> None:
        self._pending.append((where, data))
        self._rows += max((len(v) for v, _ in data.values()), default=0)
        if self._rows >= BATCH_ROWS:
            self._flush()
        if self.held is not None:
            self._bytes += sum(v.nbytes + m.nbytes for v, m in data.values())
            if self._bytes > self._cap:
                self.held = None  # from here on, the finish reads the files
            else:
                self.held.append(data)

    def _flush(self) -> None:
        if self._pending:
            kinds = self._pending[0][1].keys()
            batch = {k: tuple(np.concatenate([d[k][i] for _, d in self._pending]) for i in (0, 1)) for k in kinds}
            self.first.add(batch, self._pending[0][0] if len(self._pending) == 1 else f"{self._pending[0][0]} to {self._pending[-1][0]}")
        self._pending, self._rows = [], 0

    def stats(self, root: Path) -> dict[str, Any]:
        self._flush()
        if self.held is not None:
            return held_stats(self.first, self.held, where=str(root), quantiles=LEROBOT_QUANTILES)
        batches = dataset_batches(root)
        return exact_stats(self.first, lambda s: s.run(batches()), where=str(root), quantiles=LEROBOT_QUANTILES)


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
