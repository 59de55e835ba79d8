"""Per-episode statistics in meta/episodes are mask-aware (issue 28 item 3), checked with lerobot itself.

lerobot's edit tools (delete_episodes, split) rebuild stats.json by `aggregate_stats` over the
kept episodes' meta/episodes statistics. A slot masked in every kept frame must then map 0 to
exactly 0 in every normalization mode, before any `rhinovla-stats --rebuild`. The demo
AgiBot G1 dataset (tests/conftest.py) has such a case: episode 3's head commands (action slots
49, 50) are masked in all its frames, active elsewhere; episode 1's action slots are partial.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch
from lerobot.configs.types import FeatureType, NormalizationMode
from lerobot.datasets.compute_stats import DEFAULT_QUANTILES, aggregate_stats
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.processor import NormalizerProcessorStep
from lerobot.utils.feature_utils import dataset_to_policy_features

from rhinovla_cli.stats import main as stats_main
from rhinovla_data.contract.columns import ACTION, ACTION_MASK, STATE, STATE_MASK
from rhinovla_data.contract.files import read_vector_columns
from rhinovla_data.write.episode_stats import IDENTITY, column_stats, masked_column_stats

LEROBOT_EDIT = Path(sys.executable).with_name("lerobot-edit-dataset")
MODES = [NormalizationMode.MEAN_STD, NormalizationMode.MIN_MAX, NormalizationMode.QUANTILES, NormalizationMode.QUANTILE10]
QUANTILES = list(DEFAULT_QUANTILES)


@pytest.mark.parametrize("seed", range(6))
def test_masked_column_stats_is_column_stats_over_each_slots_active_frames(seed):
    rng = np.random.default_rng(seed)
    n, d = int(rng.integers(1, 40)), 9
    values = (rng.normal(size=(n, d)) * rng.uniform(0.1, 10, d)).astype(np.float32)
    mask = np.ones((n, d), bool)
    mask[:, 1] = False  # never active
    mask[rng.random(n) < 0.5, 2] = False  # partial
    mask[:, 3] = mask[:, 2]  # the same pattern as slot 2 (one shared call)
    mask[1:, 4] = False  # one active frame
    mask[rng.random((n, d)) < 0.2 * (np.arange(d) >= 6)] = False  # scattered
    values[~mask] = 0.0  # what a masked slot holds
    got = masked_column_stats(values, mask, QUANTILES)
    assert list(got) == list(column_stats(values, QUANTILES))  # lerobot's key order
    assert got["count"].tolist() == [n]
    for j in range(d):
        rows = mask[:, j]
        want = IDENTITY if not rows.any() else {k: v[0] for k, v in column_stats(values[rows][:, [j]], QUANTILES).items()}
        for k, v in got.items():
            if k != "count":
                assert v[j] == pytest.approx(want[k], rel=1e-6, abs=1e-7), (j, k)
    if mask.all():
        assert all(np.array_equal(a, b) for a, b in zip(got.values(), column_stats(values, QUANTILES).values(), strict=True))


def _edit(*args: str) -> None:
    r = subprocess.run([str(LEROBOT_EDIT), *args], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, (r.stdout + r.stderr)[-3000:]


def _episode_stats(root: Path) -> list[dict]:
    """Each episode's {feature: {stat: array}} as lerobot's edit tools read them from meta/episodes."""
    rows = []
    for f in sorted((root / "meta" / "episodes").rglob("*.parquet")):
        for r in pq.read_table(f).to_pylist():
            ep = {}
            for col, v in r.items():
                if col.startswith("stats/"):
                    feature, stat = col[len("stats/"):].rsplit("/", 1)
                    ep.setdefault(feature, {})[stat] = np.asarray(v)
            rows.append(ep)
    return rows


def check_masked_slots_normalize_to_zero(root: Path, stats: dict) -> list[int]:
    """Every slot masked in every frame of `root` maps 0 to 0 under lerobot's normalizer in every
    mode with `stats`; returns those action slots."""
    masks = read_vector_columns(root, [STATE_MASK, ACTION_MASK])
    ds = LeRobotDataset(f"rhinovla/{root.name}", root=root, video_backend="pyav")
    features = dataset_to_policy_features(ds.meta.features)
    zero = {STATE: torch.zeros(1, 72), ACTION: torch.zeros(1, 72)}
    never = {}
    for mode in MODES:
        step = NormalizerProcessorStep(features=features, norm_map={FeatureType.STATE: mode, FeatureType.ACTION: mode}, stats=stats)
        out = {STATE: step._normalize_observation({STATE: zero[STATE]}, inverse=False)[STATE][0],
               ACTION: step._normalize_action(zero[ACTION], inverse=False)[0]}
        for key, mask in ((STATE, STATE_MASK), (ACTION, ACTION_MASK)):
            never[key] = np.flatnonzero(~masks[mask].any(axis=0))
            assert (out[key][never[key]] == 0).all(), f"{root.name} {mode.value} {key}: {out[key][never[key]].tolist()}"
    return never[ACTION].tolist()


def test_per_episode_stats_are_masked_like_stats_json(demo_dir):
    root = demo_dir / "demo" / "agibot_g1"
    cols = read_vector_columns(root, [ACTION, ACTION_MASK])
    eps = _episode_stats(root)
    start = 0
    for e in eps:  # each episode: its stats over the slot's active frames, the identity where never active
        n = int(e[ACTION]["count"][0])
        v, m = cols[ACTION][start:start + n], cols[ACTION_MASK][start:start + n].astype(bool)
        for j in range(72):
            if not m[:, j].any():
                assert (e[ACTION]["mean"][j], e[ACTION]["std"][j], e[ACTION]["min"][j], e[ACTION]["q99"][j]) == (0, 1, -1, 1)
            else:
                assert e[ACTION]["mean"][j] == pytest.approx(v[m[:, j], j].mean(), rel=1e-5, abs=1e-6)
                assert (e[ACTION]["min"][j], e[ACTION]["max"][j]) == (v[m[:, j], j].min(), v[m[:, j], j].max())
        start += n
    assert any(not m.all() and m.any() for m in [cols[ACTION_MASK][:, j] for j in range(72)])  # partial slots exist
    # lerobot's own re-aggregation of them: slots never active in the dataset keep the identity
    agg = aggregate_stats(eps)
    check_masked_slots_normalize_to_zero(root, agg)


@pytest.mark.parametrize("operation", ["delete_episodes", "split"])
def test_after_lerobots_edit_a_slot_masked_in_every_kept_frame_normalizes_to_zero(demo_dir, tmp_path, operation):
    src = demo_dir / "demo" / "agibot_g1"
    keep = 3  # its head commands (action slots 49, 50) are masked in every frame of it, active in the others
    others = [i for i in range(json.loads((src / "meta" / "info.json").read_text())["total_episodes"]) if i != keep]
    if operation == "delete_episodes":
        _edit("--repo_id", "rhinovla/g1", "--root", str(src), "--new_root", str(tmp_path / "cut"), "--operation.type", "delete_episodes",
              "--operation.episode_indices", json.dumps(others))
        edited = tmp_path / "cut"
    else:
        _edit("--repo_id", "rhinovla/g1", "--root", str(src), "--new_root", str(tmp_path / "split"), "--operation.type", "split",
              "--operation.splits", json.dumps({"kept": [keep], "rest": others}))
        edited = tmp_path / "split" / "kept"
    assert not (edited / "meta" / "rhinovla.json").exists()  # lerobot's stats.json, before any rebuild
    stats = LeRobotDataset("rhinovla/edited", root=edited, video_backend="pyav").meta.stats
    never = check_masked_slots_normalize_to_zero(edited, stats)
    assert {49, 50} <= set(never)
    # the active slots keep their statistics over their frames
    cols = read_vector_columns(edited, [ACTION])
    assert np.asarray(stats[ACTION]["mean"])[0] == pytest.approx(cols[ACTION][:, 0].mean(), rel=1e-5)


def test_rhinovla_stats_makes_an_older_datasets_episode_stats_mask_aware(demo_dir, tmp_path):
    """Datasets written before: their meta/episodes hold lerobot's unmasked numbers until rhinovla-stats."""
    root = tmp_path / "g1"
    shutil.copytree(demo_dir / "demo" / "agibot_g1", root)
    f = sorted((root / "meta" / "episodes").rglob("*.parquet"))[0]
    t = pq.read_table(f)
    i = t.column_names.index(f"stats/{ACTION}/min")
    t = t.set_column(i, f"stats/{ACTION}/min", pa_zeros_like(t.column(i)))  # an unmasked min of 0 where slots were masked
    pq.write_table(t, f)
    assert stats_main([str(root)]) == 0
    assert [e[ACTION]["min"].tolist() for e in _episode_stats(root)] == [e[ACTION]["min"].tolist() for e in _episode_stats(demo_dir / "demo" / "agibot_g1")]
    assert pq.read_schema(f) == pq.read_schema(sorted((demo_dir / "demo" / "agibot_g1" / "meta" / "episodes").rglob("*.parquet"))[0])


def pa_zeros_like(col):
    import pyarrow as pa

    return pa.array([[0.0] * len(v) for v in col.to_pylist()], type=col.type)


def test_partially_masked_slots_under_lerobots_normalizer_are_what_the_readme_says(demo_dir):
    """Issue 28 item 6: a slot masked in SOME frames holds 0 there, and lerobot normalizes that 0
    with the slot's active statistics; the README's example (AgiBot G1 action slot 52) is this run's."""
    root = demo_dir / "demo" / "agibot_g1"
    cols = read_vector_columns(root, [ACTION, ACTION_MASK])
    v, m = cols[ACTION], cols[ACTION_MASK].astype(bool)
    partial = [j for j in range(72) if m[:, j].any() and not m[:, j].all()]
    assert 52 in partial and (v[~m] == 0).all()
    ds = LeRobotDataset("rhinovla/g1", root=root, video_backend="pyav")
    features, stats = dataset_to_policy_features(ds.meta.features), ds.meta.stats[ACTION]
    out = {}
    for mode in MODES:
        step = NormalizerProcessorStep(features=features, norm_map={FeatureType.STATE: mode, FeatureType.ACTION: mode}, stats=ds.meta.stats)
        out[mode] = step._normalize_action(torch.as_tensor(v), inverse=False).numpy()
    mean, std = np.asarray(stats["mean"]), np.asarray(stats["std"])
    lo, hi = np.asarray(stats["min"]), np.asarray(stats["max"])
    for j in partial:  # at its masked frames: the active statistics applied to 0
        masked = out[NormalizationMode.MEAN_STD][~m[:, j], j]
        assert masked == pytest.approx(-mean[j] / (std[j] + 1e-8), rel=1e-5)
        assert out[NormalizationMode.MIN_MAX][~m[:, j], j] == pytest.approx(2 * (0 - lo[j]) / (hi[j] - lo[j]) - 1, rel=1e-5, abs=1e-6)
    # the README's example, read out of it
    text = (Path(__file__).resolve().parents[3] / "README.md").read_text(encoding="utf-8")
    (example,) = re.findall(r"action slot 52 \(`torso_lift`,\s+masked in (\d+)% of the frames\) becomes (-?[\d.]+) there", text)
    assert round(100 * (1 - m[:, 52].mean())) == int(example[0])
    assert round(float(out[NormalizationMode.MEAN_STD][~m[:, 52], 52][0]), 1) == float(example[1])
    for mode in MODES[1:]:  # "far outside [-1, 1] under MIN_MAX / QUANTILES"
        assert (np.abs(out[mode][~m[:, 52], 52]) > 10).all(), mode
