"""episode_stats equals lerobot's compute_episode_stats to the bit (values, dtypes, shapes, key order)."""

import numpy as np
import pytest
from lerobot.datasets.compute_stats import RunningQuantileStats, compute_episode_stats

from rhinovla_data.write.episode_stats import column_stats, episode_stats


def _features(data: dict) -> dict:
    return {k: {"dtype": str(v.dtype) if v.dtype != bool else "bool", "shape": v.shape[1:] or (1,)} for k, v in data.items()}


def _assert_same(data: dict):
    feats = _features(data)
    want = compute_episode_stats(data, feats)
    got = episode_stats(data, feats)
    assert list(got) == list(want)
    for key in want:
        _assert_equal(got[key], want[key], key)


def _assert_equal(got: dict, want: dict, key: str):
    assert list(got) == list(want), key
    for stat, w in want.items():
        g = got[stat]
        assert g.dtype == w.dtype and g.shape == w.shape, (key, stat, g.dtype, w.dtype, g.shape, w.shape)
        assert np.array_equal(g, w, equal_nan=True), (key, stat, g, w)


@pytest.mark.parametrize("seed", range(6))
def test_random_columns(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 400))
    data = {
        "observation.state": rng.normal(0, 3, (n, 72)).astype(np.float32),
        "action": (rng.normal(0, 1, (n, 72)) * rng.choice([1e-6, 1, 1e4], 72)).astype(np.float32),
        "wide": rng.normal(0, 1, (n, 7)),  # float64
        "ticks": rng.integers(-50, 50, (n, 5)),  # int64 -> float64
        "timestamp": np.arange(n, dtype=np.float32) / 30,
    }
    _assert_same(data)


def test_masks_ties_constants_and_offsets():
    rng = np.random.default_rng(7)
    n = 150
    mask = rng.random((n, 72)) < 0.3
    mask[:, :10] = True  # all ones
    mask[:, 10:20] = False  # all zeros
    data = {
        "observation.state.mask": mask,
        "constant": np.full((n, 4), 5.0, np.float32),
        "zeros": np.zeros((n, 3), np.float32),
        "big": (1e6 + rng.integers(0, 3, (n, 6))).astype(np.float32),  # padding lost in float32, heavy ties
        "steps": np.repeat(np.arange(15, dtype=np.float32), 10)[:, None] * np.ones((1, 3), np.float32),
    }
    _assert_same(data)
    quantiles = [0.0, 0.25, 0.5, 0.75, 1.0]  # the rank-0 and rank-n ends, through RunningQuantileStats directly
    for key, values in data.items():
        running = RunningQuantileStats(quantile_list=quantiles)
        running.update(values)
        _assert_equal(column_stats(values, quantiles), running.get_statistics(), key)


def test_rare_values_keep_edge_dtype():
    """Every dimension's q01 falls in bin 0: lerobot's quantile array is then float32, not float64."""
    n = 200
    m = np.zeros((n, 8), np.float32)
    m[-3:] = 1.0
    _assert_same({"m": m})


def test_short_and_one_frame_episodes_go_to_lerobot():
    _assert_same({"s": np.array([[1.0, 2.0]], np.float32)})
    _assert_same({"s": np.array([[1.0, 2.0], [3.0, -1.0]], np.float32)})


def test_one_dimensional_columns_as_lerobot_keeps_them():
    """(N,) columns (timestamp, indices, task_index as the writer hands them): lerobot's (1,) stats."""
    n = 150
    _assert_same({
        "timestamp": np.arange(n) / 30,  # float64
        "frame_index": np.arange(n, dtype=np.int64),
        "episode_index": np.full(n, 3, np.int64),
        "task_index": np.repeat(np.arange(3, dtype=np.int64), 50),
        "flag": np.arange(n) % 7 == 0,
    })


@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")  # lerobot's histograms of inf
def test_columns_with_inf_or_nan_are_lerobots_own():
    rng = np.random.default_rng(3)
    n = 120
    x = rng.normal(0, 1, (n, 6)).astype(np.float32)
    x[5, 1] = np.inf
    x[9, 2] = -np.inf
    x[11, 3] = np.nan
    y = rng.normal(0, 1, (n, 4))
    y[0, 0] = np.nan
    _assert_same({"x": x, "y": y, "fine": rng.normal(0, 1, (n, 3)).astype(np.float32)})


@pytest.mark.parametrize("seed", range(4))
def test_near_constant_columns_where_the_edges_round_together(seed):
    """Steps far below the values' precision: many equal edges, which the binary search must count as searchsorted does."""
    rng = np.random.default_rng(100 + seed)
    n = int(rng.integers(2, 300))
    base = rng.choice([1.0, 1e3, 1e6, -1e7, 3e-8])
    data = {
        "f32": (base + rng.integers(0, 3, (n, 5)) * np.float32(base) * 1e-7).astype(np.float32),
        "f64": base + rng.integers(0, 4, (n, 4)) * base * 1e-15,
        "tiny": rng.normal(0, 1e-12, (n, 3)).astype(np.float32),
    }
    _assert_same(data)


@pytest.mark.parametrize("seed", range(8))
def test_mixed_columns_with_zero_and_underflowing_steps_in_one_batch(seed):
    """Edges are computed only where read: columns whose step is zero (constant), underflows (denormal
    ranges), rounds into equal edges or spans 1e15 share one batch, in both dtypes, against lerobot."""
    rng = np.random.default_rng(200 + seed)
    n = int(rng.integers(2, 500))
    kinds = [
        lambda: np.full(n, rng.normal()),  # constant: zero step
        lambda: rng.integers(0, 3, n) * 1e-44,  # denormal range: the step underflows to zero in float32
        lambda: rng.normal(0, 1, n) * 1e15,  # squares near float32's largest
        lambda: 1e7 + rng.integers(0, 2, n),  # two values an ulp or so apart
        lambda: rng.choice([-1.0, 0.0, 1.0], n),  # heavy ties on bin borders
        lambda: rng.normal(0, 1, n),
        lambda: np.sort(rng.normal(0, 1, n)),
    ]
    for dtype in (np.float32, np.float64):
        cols = [kinds[int(k)]() for k in rng.integers(0, len(kinds), 12)]
        _assert_same({"x": np.stack(cols, axis=1).astype(dtype)})


def _edge_columns(rng, dtype, n: int = 40) -> np.ndarray:
    """(n, D) columns of every edge regime: regular, constant (all edges equal), a step lost to
    underflow, a range that overflows to inf, near-equal values, huge and tiny magnitudes."""
    finfo = np.finfo(dtype)
    cols = [
        rng.normal(0, 1, n),
        np.full(n, rng.normal()),
        rng.integers(0, 3, n) * (1e-44 if dtype == np.float32 else 1e-320),
        np.where(rng.random(n) < 0.5, finfo.max * 0.9, -finfo.max * 0.9),
        1e7 + rng.integers(0, 2, n),
        rng.normal(0, 1, n) * 1e-30,
        np.zeros(n),
    ]
    return np.stack(cols, axis=1).astype(dtype)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("seed", range(3))
def test_edge_counts_equal_searchsorted_over_lerobots_edges(dtype, seed):
    """Edges.count_le (the formula's count, checked, else a binary search) is searchsorted(side='right')
    over np.linspace(lo - 1e-10, hi + 1e-10, 5001) for queries on every edge, one ulp either side
    of it, and at the columns' own values, in every edge regime."""
    from rhinovla_data.write.episode_stats import BINS, Edges

    rng = np.random.default_rng(300 + seed)
    values = _edge_columns(rng, dtype)
    lo, hi = values.min(axis=0), values.max(axis=0)
    edges = Edges(lo, hi)
    with np.errstate(all="ignore"):
        lines = [np.linspace(lo[d] - 1e-10, hi[d] + 1e-10, BINS + 1) for d in range(values.shape[1])]  # (D, BINS + 1)
    picks = rng.integers(0, BINS + 1, 64)
    for x in (
        np.stack([line[picks] for line in lines], axis=1),
        np.stack([np.nextafter(line[picks], -np.inf) for line in lines], axis=1).astype(dtype),
        np.stack([np.nextafter(line[picks], np.inf) for line in lines], axis=1).astype(dtype),
        values,
    ):
        x = x.astype(dtype)
        want = np.stack([np.searchsorted(line, x[:, d], side="right") for d, line in enumerate(lines)], axis=1)
        assert np.array_equal(edges.count_le(x), want)


def test_counts_below_values_come_out_the_same_in_several_parts(monkeypatch):
    """_count_lt compares a few million values at a time: split into parts, the counts are the same."""
    import rhinovla_data.write.episode_stats as es

    rng = np.random.default_rng(7)
    ordered = np.sort(rng.normal(0, 1, (300, 9)).astype(np.float32), axis=0)
    queries = rng.normal(0, 1, (10, 9)).astype(np.float32)
    want = np.stack([np.searchsorted(ordered[:, d], queries[:, d], side="left") for d in range(9)], axis=1)
    assert np.array_equal(es._count_lt(ordered, queries), want)
    monkeypatch.setattr(es, "_COMPARISONS", 300 * 9 * 3)  # 3 queries per part: 4 parts
    assert np.array_equal(es._count_lt(ordered, queries), want)


@pytest.mark.parametrize("scale", [1, 2**24], ids=["small", "past-exact-squares"])
def test_one_dimension_integer_columns_computed_together_equal_lerobots(scale):
    """Frame and episode indices, ids (1-D or (N, 1) integers) share one column_stats call where
    their sums are exact in any order; past that (squares summing beyond 2^53) each goes alone.
    Either way every statistic is lerobot's, to the bit (dtype and shape too)."""
    rng = np.random.default_rng(11)
    n = 300
    data = {
        "frame_index": np.arange(n, dtype=np.int64),
        "episode_index": np.full(n, 7, dtype=np.int64),
        "index": (np.arange(n, dtype=np.int64) + 12_345) * scale,
        "task_index": rng.integers(0, 4, n),
        "instance_id": np.full((n, 1), 3, dtype=np.int64),
        "timestamp": np.arange(n, dtype=np.float32) / 30,
        "small_ints": rng.integers(-5, 5, n).astype(np.int16),  # promoted to float32: never joins
    }
    _assert_same(data)
