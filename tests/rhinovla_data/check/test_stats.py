"""Masked statistics: streamed == brute-force numpy on active slots; normalization; rhinovla-stats."""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch
import yaml

from converters.agibot import convert
from converters.fixtures.agibot import small_episode, write_raw_tree
from rhinovla_cli.stats import main as stats_main
from rhinovla_data.contract.files import read_vector_columns
from rhinovla_data.contract.norm_stats import StatsError, masked_stats
from rhinovla_data.check.validate import validate_dataset
from rhinovla_data.train.normalize import Normalizer
from rhinovla_data.write.shards import RunOptions
from rhinovla_data.check.stats import lerp, linear_quantile_ranks, stream_norm_stats

EPISODES = [
    small_episode(5001),
    small_episode(5002, sparse_actions=True),  # action masks vary per frame
    small_episode(5003, gripper_state="inverted"),  # state gripper masked for one episode
    small_episode(5004, empty_datasets=("action/head/position", "action/head/index")),
    small_episode(5005, n_frames=17),
]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("stats")
    raw = write_raw_tree(tmp / "raw", EPISODES)
    summary = convert(raw, tmp / "out", "agibot_g1", RunOptions(progress=False))
    assert summary.episodes == len(EPISODES)
    return tmp / "out"


def brute_force(values: np.ndarray, mask: np.ndarray) -> dict[str, list]:
    """The definition, slot by slot, with numpy on the active values only."""
    out = {k: [] for k in ("mean", "std", "min", "max", "q01", "q99", "count")}
    for d in range(values.shape[1]):
        v = values[mask[:, d], d].astype(np.float64)
        out["count"].append(v.size)
        for k, f in (("mean", np.mean), ("std", np.std), ("min", np.min), ("max", np.max),
                     ("q01", lambda x: np.quantile(x, 0.01)), ("q99", lambda x: np.quantile(x, 0.99))):
            out[k].append(float(f(v)) if v.size else None)
    return out


def assert_same(got: dict, want: dict) -> None:
    for k in ("count", "min", "max", "q01", "q99"):
        assert got[k] == want[k], k  # exact: order statistics and numpy's own interpolation
    for k in ("mean", "std"):
        g = np.array([np.nan if x is None else x for x in got[k]])
        w = np.array([np.nan if x is None else x for x in want[k]])
        np.testing.assert_allclose(g, w, rtol=1e-12, atol=1e-15, err_msg=k)


def write_vectors(path, state, state_mask, action, action_mask, row_group_size=None):
    path.parent.mkdir(parents=True, exist_ok=True)

    def col(a, t):
        return pa.FixedSizeListArray.from_arrays(pa.array(a.reshape(-1), type=t), a.shape[1])

    table = pa.table({
        "observation.state": col(state.astype(np.float32), pa.float32()),
        "mask.state": col(state_mask, pa.bool_()),
        "action": col(action.astype(np.float32), pa.float32()),
        "mask.action": col(action_mask, pa.bool_()),
    })
    pq.write_table(table, path, row_group_size=row_group_size)


def test_streamed_stats_equal_brute_force_numpy_on_active_slots(dataset):
    cols = read_vector_columns(dataset, ["observation.state", "mask.state", "action", "mask.action"])
    got = stream_norm_stats(dataset)
    for kind, (v, m) in {"state": ("observation.state", "mask.state"), "action": ("action", "mask.action")}.items():
        want = brute_force(cols[v], cols[m].astype(bool))
        assert_same(got[kind], want)
        assert_same(got[kind], masked_stats(cols[v], cols[m].astype(bool)))
    # masked values never enter: the inverted episode's state gripper frames are excluded
    assert got["state"]["count"][14] == sum(e.n_frames for e in EPISODES) - EPISODES[2].n_frames
    assert got["state"]["count"][48] == 0 and got["state"]["mean"][48] is None  # head roll never active
    assert all(got["action"]["count"][d] == 0 for d in range(61, 72))  # reserved


def test_exact_with_forced_refinement_ties_and_many_files(tmp_path):
    """Tiny bins and cap force nested histogram refinement; heavy ties, several files and batches."""
    rng = np.random.default_rng(7)
    root = tmp_path / "ds"
    parts = []
    for f, n in enumerate((301, 1, 57)):
        s = rng.normal(size=(n, 72)).astype(np.float32)
        s[:, 1] = np.round(s[:, 1])  # ties
        s[:, 2] = 0.25  # constant slot
        s[:, 3] = np.where(rng.random(n) < 0.9, 0.0, 1.0)  # mostly one value (a parked gripper)
        s[:, 4] *= 1e-30  # tiny range
        m = rng.random((n, 72)) < 0.8
        m[:, 60:] = False
        s[~m] = 0.0
        a = rng.standard_cauchy(size=(n, 72)).astype(np.float32)  # heavy tails
        am = rng.random((n, 72)) < 0.5
        a[~am] = 0.0
        write_vectors(root / "data" / "chunk-000" / f"file-{f:03d}.parquet", s, m, a, am, row_group_size=23)
        parts.append((s, m, a, am))
    s, m, a, am = (np.concatenate(x) for x in zip(*parts, strict=True))
    for kwargs in ({}, {"bins": 4, "cap": 3, "batch_rows": 5}, {"bins": 2, "cap": 1, "batch_rows": 1000}):
        got = stream_norm_stats(root, **kwargs)
        assert_same(got["state"], brute_force(s, m))
        assert_same(got["action"], brute_force(a, am))


@pytest.mark.parametrize("n", [1, 2, 3, 7, 99, 100, 101, 199, 1001, 12345])
def test_order_statistic_interpolation_is_numpys_linear_method(n):
    x = np.sort(np.random.default_rng(n).normal(size=n))
    for q in (0.0, 0.01, 0.5, 0.99, 1.0):
        a, b, g = linear_quantile_ranks(n, q)
        assert lerp(x[a], x[b], g) == np.quantile(x, q)


def test_non_finite_active_value_names_file_row_and_slot(tmp_path):
    s = np.zeros((10, 72), np.float32)
    m = np.zeros((10, 72), bool)
    m[:, 0] = True
    s[6, 0] = np.nan
    s[2, 5] = np.inf  # masked: ignored
    f = tmp_path / "ds" / "data" / "chunk-000" / "file-000.parquet"
    write_vectors(f, s, m, s, m)
    with pytest.raises(StatsError) as err:
        stream_norm_stats(tmp_path / "ds")
    assert str(err.value) == (
        f"{f}: row 6: observation.state[0] = np.float64(nan) in an active slot "
        "(rule: active values must be finite; mask the slot or fix the source)"
    )


def test_empty_dataset_is_refused(tmp_path):
    z = np.zeros((0, 72), np.float32)
    write_vectors(tmp_path / "ds" / "data" / "chunk-000" / "file-000.parquet", z, z.astype(bool), z, z.astype(bool))
    with pytest.raises(StatsError, match=r"no rows \(rule: statistics need a non-empty dataset\)"):
        stream_norm_stats(tmp_path / "ds")


# -- normalization ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def stats(dataset):
    return json.loads((dataset / "meta" / "rhinovla.json").read_text())["norm_stats"]["0"]


def test_quantile_normalization_maps_q01_q99_to_minus_one_one_and_masked_slots_stay_zero(dataset, stats):
    cols = read_vector_columns(dataset, ["action", "mask.action"])
    x, m = cols["action"].astype(np.float32), cols["mask.action"].astype(bool)
    norm = Normalizer.from_stats(stats, "quantile")
    z = norm.normalize("action", x, m)
    assert (z[~m] == 0).all() and not np.signbit(z[~m]).any()  # exactly +0.0
    back = norm.unnormalize("action", z, m)
    assert (back[~m] == 0).all()
    np.testing.assert_allclose(back[m], x[m], atol=1e-5)
    d = 0
    probe = np.zeros((2, 72))
    probe[:, d] = [stats["action"]["q01"][d], stats["action"]["q99"][d]]
    pm = np.zeros((2, 72), bool)
    pm[:, d] = True
    np.testing.assert_allclose(norm.normalize("action", probe, pm)[:, d], [-1.0, 1.0], atol=1e-12)


def test_zscore_and_torch_and_garbage_in_masked_slots(stats):
    norm = Normalizer.from_stats(stats, "zscore")
    m = np.zeros((4, 72), bool)
    m[:, :14] = True
    x = np.full((4, 72), np.inf, np.float32)  # garbage under the mask must not leak
    x[:, :14] = np.float32(stats["state"]["mean"][0])
    z = norm.normalize("state", x, m)
    assert (z[:, 14:] == 0).all() and np.isfinite(z).all()
    np.testing.assert_allclose(z[:, 0], 0.0, atol=1e-6)
    zt = norm.normalize("state", torch.from_numpy(x), torch.from_numpy(m))
    assert torch.equal(zt, torch.from_numpy(z))
    assert (norm.unnormalize("state", zt, torch.from_numpy(m))[:, 14:] == 0).all()


def test_active_slot_without_stats_and_nan_stats_are_errors(stats):
    norm = Normalizer.from_stats(stats)
    m = np.zeros(72, bool)
    m[48] = True  # head roll: never active in this robot's data
    with pytest.raises(StatsError, match=r"state: slots \[48\] are active in the mask but have no statistics"):
        norm.normalize("state", np.zeros(72, np.float32), m)
    bad = json.loads(json.dumps(stats))
    bad["action"]["q99"][3] = math.nan
    with pytest.raises(StatsError, match=r"norm_stats.action.q99\[3\] = nan \(rule: statistics must be finite"):
        Normalizer.from_stats(bad)


# -- rhinovla-stats --------------------------------------------------------------------------


def test_rhinovla_stats_recomputes_a_stale_sidecar_atomically_and_exports_reference(dataset, tmp_path, capsys):
    ds = tmp_path / "ds"
    shutil.copytree(dataset, ds)
    side = ds / "meta" / "rhinovla.json"
    doc = json.loads(side.read_text())
    good = json.loads(side.read_text())["norm_stats"]["0"]
    doc["norm_stats"]["0"]["state"]["count"][0] += 5  # stale
    side.write_text(json.dumps(doc))
    assert not validate_dataset(ds, decode_frames=False).ok
    ref = tmp_path / "ref" / "ds"  # the reference trainer's copy (tests/rhinovla_data/tools/test_reference.py)
    assert stats_main([str(ds), "--export-reference", "--horizon", "8", "--out", str(ref.parent)]) == 0  # 17-frame episodes
    assert "meta/norm.json" in capsys.readouterr().out
    fixed = json.loads(side.read_text())
    assert fixed["norm_stats"]["0"]["state"]["count"] == good["state"]["count"]
    assert validate_dataset(ds, decode_frames=False).ok
    assert not [p for p in (ds / "meta").iterdir() if p.name.endswith(".tmp")]  # temp files renamed away

    norm = json.loads((ref / "meta" / "norm.json").read_text())
    st = fixed["norm_stats"]["0"]
    frames = json.loads((ds / "meta" / "info.json").read_text())["total_frames"]
    for kind in ("state", "action"):
        assert len(norm[f"{kind}_mean"]) == len(norm[f"{kind}_std"]) == 72
        for d in range(72):
            if st[kind]["count"][d] < frames / 2:  # the reference has one fixed mask: slots active in >= half the frames
                assert (norm[f"{kind}_mean"][d], norm[f"{kind}_std"][d]) == (0.0, 1.0)
                continue
            lo, hi = st[kind]["q01"][d], st[kind]["q99"][d]
            half = (hi - lo) / 2
            assert norm[f"{kind}_mean"][d] == (hi + lo) / 2
            assert norm[f"{kind}_std"][d] == (half if half >= 0.01 else 1.0)
    meta = norm["_meta"]
    every = {k: [d for d, n in enumerate(st[k]["count"]) if n >= frames / 2] for k in ("state", "action")}
    assert meta["active_state_dims"] == every["state"] and meta["active_action_dims"] == every["action"]
    assert sorted(meta["active_state_dims"] + meta["left_out_state_dims"]) == fixed["active_state_slots"]
    # torso lift barely moves (0.25 +- 0.02 m): its half-range is floored to 1.0
    lift = next(x for x in meta["norm_diagnostics"]["state"] if x["dim"] == 52)
    assert lift["std_floored"] and norm["state_std"][52] == 1.0

    mapping = yaml.safe_load((ref / "meta" / "native72.yaml").read_text())
    entry = mapping["datasets"][0]
    assert mapping["target_dim"] == 72 and entry["active_action_slots"] == every["action"]
    assert entry["rhinovla_left_out_action_slots"] == meta["left_out_action_dims"]
    assert {v["key"]: v["role"] for v in entry["views"]}["observation.images.left_wrist_rgb"] == "hand_left"
    groups = {g["slot_group"]: g for g in entry["native_joint_groups"]}
    assert groups["arm_0"]["target_slots"] == groups["arm_0"]["state_source_indices"] == list(range(7))
    base = groups["base_action_only"]
    assert base["state_source"] == "none" and base["target_slots"] == base["action_source_indices"] == [58, 60]


def test_rhinovla_stats_without_a_sidecar_fails_naming_the_file(tmp_path, capsys):
    (tmp_path / "meta").mkdir()
    assert stats_main([str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert f"{tmp_path}/meta/rhinovla.json: sidecar missing" in err
