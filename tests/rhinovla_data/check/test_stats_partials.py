"""Statistics from additive partials (rhinovla_data/check/stats.py): exact, and the same to the bit
however the data is cut into parts, merged in whatever order, pickled on the way (as partials travel
from a merge's workers to its driver). Generated data covers the class of hard inputs: ties, constant
and parked slots, heavy tails, float32 subnormals and values near float32's largest, -0.0 beside
0.0, large offsets with small spread (a naive sum of squares cancels), float64 columns."""

from __future__ import annotations

import math
import pickle
from fractions import Fraction

import numpy as np
import pytest

from rhinovla_data.check.stats import Partial, exact_stats, held_stats, stream_masked_stats


def generated(seed: int, n: int, dtype=np.float32) -> tuple[np.ndarray, np.ndarray]:
    """(n, 12) values and mask: one hard case per slot."""
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(n, 12))
    v[:, 1] = np.round(v[:, 1] * 2)  # ties
    v[:, 2] = 0.25  # constant
    v[:, 3] = np.where(rng.random(n) < 0.9, 0.0, 1.0)  # a parked gripper
    v[:, 4] = rng.standard_cauchy(n) * 1e6  # heavy tails
    v[:, 5] = 1e4 + rng.normal(size=n) * 1e-3  # a large offset, a small spread
    v[:, 6] = rng.choice([0.0, -0.0, 1e-45, -1e-45, 1.2e-38], n)  # signed zeros and float32 subnormals
    v[:, 7] = rng.choice([3.0e38, -3.0e38, 1.0], n)  # near float32's largest (their squares far beyond it)
    v[:, 8] = rng.integers(-3, 4, n)  # small integers
    v[:, 9] = rng.normal(size=n) * 1e-30  # a tiny range
    v = v.astype(dtype)
    if dtype == np.float64:
        v[:, 10] = rng.normal(size=n) * (1 + 2.0**-40)  # not representable as float32
    m = rng.random((n, 12)) < 0.8
    m[:, 11] = False  # never active
    v[~m] = rng.normal(size=int((~m).sum()))  # garbage under the mask never enters
    return v, m


def brute(v: np.ndarray, m: np.ndarray, quantiles) -> dict:
    """The definition with exact rationals for mean and variance, numpy for the order statistics."""
    out = {k: [] for k in ("mean", "std", "min", "max", *(f"q{round(q * 100):02d}" for q in quantiles), "count")}
    for d in range(v.shape[1]):
        x = v[m[:, d], d].astype(np.float64)
        out["count"].append(x.size)
        if not x.size:
            for k in out:
                if k != "count":
                    out[k].append(None)
            continue
        exact = [Fraction(float(a)) for a in x]
        mean = sum(exact) / len(exact)
        var = sum((a - mean) ** 2 for a in exact) / len(exact)
        out["mean"].append(float(mean))
        out["std"].append(math.sqrt(float(var)))
        out["min"].append(float(x.min()))
        out["max"].append(float(x.max()))
        for q in quantiles:
            out[f"q{round(q * 100):02d}"].append(float(np.quantile(x, q)))
    return out


def parted(parts, bins=2048, cap=1 << 20, quantiles=(0.01, 0.1, 0.5, 0.9, 0.99), order=None):
    """Statistics over `parts` [(values, mask)], each part its own Partial, merged in `order`, pickled."""
    partials = []
    for i, (v, m) in enumerate(parts):
        p = Partial(bins)
        for a in range(0, len(v), 7):  # record batches of 7 rows
            p.add({"state": (v[a:a + 7], m[a:a + 7])}, f"part {i}", a)
        partials.append(pickle.loads(pickle.dumps(p)))
    order = order or range(len(partials))
    first = Partial(bins)
    for i in order:
        first.merge(partials[i])

    def scan(s):
        results = [pickle.loads(pickle.dumps(s.run([(i, 0, {"state": parts[i]})]))) for i in order]
        total = results[0]
        for r in results[1:]:
            total.merge(r)
        return total

    return exact_stats(first, scan, where="parts", cap=cap, quantiles=quantiles)["state"]


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_exact_and_the_same_whatever_the_parts_and_their_order(seed, dtype):
    v, m = generated(seed, 400, dtype)
    q = (0.01, 0.1, 0.5, 0.9, 0.99)
    want = brute(v, m, q)
    rng = np.random.default_rng(seed)
    cuts = sorted(rng.choice(np.arange(1, 400), 5, replace=False))
    pieces = [(v[a:b], m[a:b]) for a, b in zip([0, *cuts], [*cuts, 400], strict=True)]
    runs = [
        parted([(v, m)]),
        parted(pieces),
        parted(pieces, order=list(rng.permutation(len(pieces)))),
        parted(pieces, bins=4, cap=3),  # many levels of refinement, tiny collects
        parted(pieces, bins=2, cap=0),  # one bit per level, never a collect: every key bit fixed by histograms
    ]
    first = Partial()
    for a, b in zip([0, *cuts], [*cuts, 400], strict=True):
        first.add({"state": (v[a:b], m[a:b])}, "episode", a)
    runs.append(held_stats(first, [{"state": p} for p in pieces[::-1]], where="held", quantiles=q)["state"])  # held in memory: no pass
    for got in runs:
        for k in want:
            assert got[k] == want[k], k  # to the bit: mean and std are the correctly rounded exact values
    # -0.0 is counted as 0.0 wherever it falls, so no part's sign of zero shows through
    assert all(math.copysign(1, x) > 0 for x in runs[0]["min"][6:7] + runs[0]["q50"][6:7] if x == 0)


def test_a_large_offset_with_a_small_spread_keeps_its_std():
    """sum(x^2)/n - mean^2 in float64 would cancel to noise; the exact integers do not."""
    rng = np.random.default_rng(5)
    v = (1e6 + rng.normal(size=(1000, 1)) * 1e-2).astype(np.float32)
    m = np.ones_like(v, bool)
    got = stream_masked_stats(lambda: iter([("x", 0, {"action": (v, m)})]), where="x")["action"]
    assert got["std"] == brute(v, m, (0.01, 0.99))["std"]
    x = v[:, 0].astype(np.float64)
    naive = math.sqrt(max(0.0, float(np.mean(x * x) - np.mean(x) ** 2)))
    assert abs(naive - got["std"][0]) > 1e-3 * got["std"][0]  # what a one-pass float64 sum would have given


def test_mixed_storage_types_of_one_column_are_refused():
    p = Partial()
    p.add({"state": (np.zeros((2, 3), np.float32), np.ones((2, 3), bool))}, "a.parquet", 0)
    with pytest.raises(Exception, match=r"b.parquet: observation.state is stored as float64 here and as float32 before it"):
        p.add({"state": (np.zeros((2, 3), np.float64), np.ones((2, 3), bool))}, "b.parquet", 0)
