"""Mixture sampler: p_i = N_i^alpha / sum N_j^alpha, uniform inside, deterministic, resumable, rank-disjoint."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from rhinovla_data.train.mixture import mixture_probabilities
from rhinovla_data.train.sampler import MixtureSampler

SIZES = [5000, 400, 30]
# chi-square critical values at significance 0.001 (df -> value), from the chi-square table
CHI2_001 = {2: 13.816, 29: 58.301}


def chi2(counts: np.ndarray, expected: np.ndarray) -> float:
    return float(((counts - expected) ** 2 / expected).sum())


def test_probabilities_follow_the_formula_and_weights_multiply():
    n = np.array(SIZES, float)
    np.testing.assert_allclose(mixture_probabilities(SIZES, 0.43), n**0.43 / (n**0.43).sum(), rtol=1e-15)
    w = np.array([1.0, 3.0, 0.5])
    np.testing.assert_allclose(mixture_probabilities(SIZES, 0.43, list(w)), w * n**0.43 / (w * n**0.43).sum(), rtol=1e-15)
    np.testing.assert_allclose(mixture_probabilities(SIZES, 0.0), [1 / 3] * 3)  # alpha 0: uniform over datasets
    np.testing.assert_allclose(mixture_probabilities(SIZES, 1.0), n / n.sum())  # alpha 1: proportional


@pytest.mark.parametrize("weights", [None, [1.0, 3.0, 0.5]])
def test_empirical_dataset_frequencies_match_p_chi_square(weights):
    s = MixtureSampler(SIZES, 0.43, weights, seed=3, num_samples=60_000)
    ds, within = s.split(np.fromiter(iter(s), np.int64))
    counts = np.bincount(ds, minlength=3)
    assert chi2(counts, s.p * len(ds)) < CHI2_001[2]
    # uniform inside a dataset (the 30-sample one: 29 degrees of freedom)
    small = within[ds == 2]
    assert small.min() >= 0 and small.max() < SIZES[2]
    assert chi2(np.bincount(small, minlength=SIZES[2]), np.full(SIZES[2], len(small) / SIZES[2])) < CHI2_001[29]


def test_deterministic_under_a_seed():
    a = list(MixtureSampler(SIZES, seed=1, num_samples=5000))
    assert a == list(MixtureSampler(SIZES, seed=1, num_samples=5000))
    assert a != list(MixtureSampler(SIZES, seed=2, num_samples=5000))


@pytest.mark.parametrize("stop", [0, 1, 4095, 4096, 7000])
def test_resume_from_state_dict_equals_the_uninterrupted_order(stop):
    n = 9000
    full = list(MixtureSampler(SIZES, seed=5, num_samples=n))
    run = MixtureSampler(SIZES, seed=5, num_samples=n)
    it = iter(run)
    head = [next(it) for _ in range(stop)]
    state = run.state_dict()
    resumed = MixtureSampler(SIZES, seed=5, num_samples=n)
    resumed.load_state_dict(state)
    assert head + list(resumed) == full


def test_resume_continues_across_epochs_and_honours_consumed():
    s = MixtureSampler(SIZES, seed=0, num_samples=100)
    epochs = [list(s) for _ in range(3)]  # iterating advances the epoch
    assert epochs[0] != epochs[1]
    s2 = MixtureSampler(SIZES, seed=0, num_samples=100)
    list(s2)
    it = iter(s2)
    [next(it) for _ in range(50)]  # a DataLoader prefetched 50 ...
    state = s2.state_dict(consumed=32)  # ... but training consumed 32
    s3 = MixtureSampler(SIZES, seed=0, num_samples=100)
    s3.load_state_dict(state)
    assert list(s3) == epochs[1][32:]
    assert list(s3) == epochs[2]


def test_ranks_get_disjoint_streams_that_interleave_to_the_single_process_order():
    n, world = 10_001, 4
    single = list(MixtureSampler(SIZES, seed=9, num_samples=n))
    per_rank = [list(MixtureSampler(SIZES, seed=9, num_samples=n, rank=r, world_size=world)) for r in range(world)]
    assert sum(len(p) for p in per_rank) == n
    for r, p in enumerate(per_rank):
        assert p == single[r::world]  # rank r owns global draws r, r + W, ...: disjoint by construction
    positions = [set(range(r, n, world)) for r in range(world)]
    assert all(a.isdisjoint(b) for a, b in itertools.combinations(positions, 2))


def test_a_state_from_another_mixture_is_refused():
    s = MixtureSampler(SIZES, seed=0)
    other = MixtureSampler([10, 20, 30], seed=0)
    with pytest.raises(ValueError, match=r"sampler state does not match this mixture .*sizes: saved \[10, 20, 30\] != current \[5000, 400, 30\]"):
        s.load_state_dict(other.state_dict())
    with pytest.raises(ValueError, match=r"rank 2 must be in \[0, world_size=2\)"):
        MixtureSampler(SIZES, rank=2, world_size=2)
