"""Real lerobot clients on our datasets: its trainer, its normalizer in every mode, its depth loader.

The datasets are the demo mixture's (tests/conftest.py `demo_mix`), converted the way a user does.
"""

from __future__ import annotations

import json
import logging
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from lerobot.configs.types import FeatureType, NormalizationMode
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.processor import NormalizerProcessorStep
from lerobot.utils.feature_utils import dataset_to_policy_features

from rhinovla_cli.stats import main as stats_main
from rhinovla_data.contract.columns import ACTION, ACTION_MASK, LEGACY_MASKS, STATE, STATE_MASK
from rhinovla_data.contract.files import read_vector_columns
from rhinovla_data.contract.sidecar import read_episodes, read_sidecar
from rhinovla_data.tools.migrate import rename_features
from rhinovla_data.check.validate import validate_dataset

LEROBOT_TRAIN = Path(sys.executable).with_name("lerobot-train")


def _dataset(root: Path) -> LeRobotDataset:
    return LeRobotDataset(f"rhinovla/{root.name}", root=root, video_backend="pyav")


def test_stock_lerobot_train_runs_act_for_two_steps(demo_dir, tmp_path):
    """lerobot's own entry point, no flag about our format: only the dataset root and small ACT sizes."""
    root = demo_dir / "demo" / "galbot_g1"
    cmd = [
        str(LEROBOT_TRAIN), "--policy.type=act", f"--dataset.repo_id=rhinovla/{root.name}", f"--dataset.root={root}",
        "--dataset.video_backend=pyav", "--policy.device=cpu", "--policy.push_to_hub=false", "--wandb.enable=false",
        "--policy.pretrained_backbone_weights=null",  # no ImageNet download
        "--policy.dim_model=32", "--policy.dim_feedforward=64", "--policy.n_encoder_layers=1", "--policy.n_decoder_layers=1",
        "--policy.chunk_size=10", "--policy.n_action_steps=10",
        "--steps=2", "--batch_size=2", "--num_workers=0", "--save_checkpoint=false", "--log_freq=1", f"--output_dir={tmp_path / 'act'}",
    ]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, (r.stdout + r.stderr)[-4000:]
    assert "End of training" in r.stdout + r.stderr


def _batch(ds: LeRobotDataset, rows: list[int]) -> dict[str, torch.Tensor]:
    items = [ds.hf_dataset[i] for i in rows]
    return {k: torch.stack([torch.as_tensor(it[k]) for it in items]) for k in (STATE, ACTION, STATE_MASK, ACTION_MASK)}


@pytest.mark.parametrize("mode", [NormalizationMode.MEAN_STD, NormalizationMode.MIN_MAX, NormalizationMode.QUANTILES, NormalizationMode.QUANTILE10])
def test_lerobot_normalizer_maps_masked_slots_to_zero_in_every_mode(demo_dir, mode):
    root = demo_dir / "demo" / "agibot_g1"
    ds = _dataset(root)
    features = dataset_to_policy_features(ds.meta.features)
    assert STATE_MASK not in features and ACTION_MASK not in features  # outside lerobot's namespaces
    step = NormalizerProcessorStep(features=features, norm_map={FeatureType.STATE: mode, FeatureType.ACTION: mode}, stats=ds.meta.stats)
    b = _batch(ds, list(range(0, len(ds), 7)))
    state = step._normalize_observation({STATE: b[STATE]}, inverse=False)[STATE]
    action = step._normalize_action(b[ACTION], inverse=False)
    for kind, x, m in (("state", state, b[STATE_MASK]), ("action", action, b[ACTION_MASK])):
        assert torch.isfinite(x).all()
        never = torch.tensor([n == 0 for n in ds_counts(root, kind)])  # masked in every frame of the dataset
        assert never.any() and (x[:, never] == 0).all(), f"{mode}: slots masked everywhere must normalize to exactly 0"
        # (a slot masked in SOME frames holds 0 there and lerobot, which knows no per-frame mask,
        # normalizes that 0 with the slot's active statistics; our own loader zeroes it again)
    # active slots are normalized with the MASKED statistics (sidecar), not lerobot's unmasked ones
    side = json.loads((root / "meta" / "rhinovla.json").read_text())["norm_stats"][str(side_iid(root))]["action"]
    d = next(i for i, n in enumerate(side["count"]) if n and side["max"][i] > side["min"][i])
    act = b[ACTION_MASK][:, d].bool()
    lo, hi = {"MIN_MAX": ("min", "max"), "QUANTILES": ("q01", "q99")}.get(mode.value, (None, None))
    if lo:
        want = (b[ACTION][act, d] - side[lo][d]) / (side[hi][d] - side[lo][d]) * 2 - 1
        torch.testing.assert_close(action[act, d], want.float(), rtol=1e-4, atol=1e-4)
    elif mode == NormalizationMode.MEAN_STD:
        want = (b[ACTION][act, d] - side["mean"][d]) / (side["std"][d] + 1e-8)
        torch.testing.assert_close(action[act, d], want.float(), rtol=1e-4, atol=1e-4)


def ds_counts(root: Path, kind: str) -> list[int]:
    side = json.loads((root / "meta" / "rhinovla.json").read_text())
    return side["norm_stats"][str(side["instance_id"])][kind]["count"]


def side_iid(root: Path) -> int:
    return json.loads((root / "meta" / "rhinovla.json").read_text())["instance_id"]


def test_stats_json_has_every_camera_and_masked_slot_statistics(demo_dir):
    root = demo_dir / "demo" / "agibot_g1"
    stats = json.loads((root / "meta" / "stats.json").read_text())
    info = json.loads((root / "meta" / "info.json").read_text())
    videos = [k for k, ft in info["features"].items() if ft["dtype"] == "video"]
    copied = [k for k in videos if (info["features"][k].get("info") or {}).get("rhinovla.stream_copied")]
    assert copied, "the demo stream-copies its AV1 cameras"
    for k in videos:
        assert k in stats and np.asarray(stats[k]["mean"]).shape[0] == info["features"][k]["shape"][-1], k
    cols = read_vector_columns(root, [ACTION, ACTION_MASK])
    for d in range(72):
        active = cols[ACTION_MASK][:, d].astype(bool)
        entry = {k: stats[ACTION][k][d] for k in ("mean", "min", "max", "q01", "q99", "std")}
        if not active.any():
            assert entry == {"mean": 0.0, "min": -1.0, "max": 1.0, "q01": -1.0, "q99": 1.0, "std": 1.0}, d
        else:
            v = cols[ACTION][active, d].astype(np.float64)
            assert entry["min"] == pytest.approx(v.min()) and entry["max"] == pytest.approx(v.max())
            assert entry["mean"] == pytest.approx(v.mean(), rel=1e-6, abs=1e-9)
            assert entry["q99"] == pytest.approx(np.quantile(v, 0.99), rel=1e-6, abs=1e-9)


def test_depth_loads_in_millimetres_without_lerobots_unit_warning(demo_dir, caplog):
    root = demo_dir / "demo" / "agibot_g1"
    info = json.loads((root / "meta" / "info.json").read_text())
    assert info["features"]["observation.images.head_depth"]["info"]["depth_unit"] == "mm"
    with caplog.at_level(logging.WARNING):
        ds = _dataset(root)
        frame = ds[0]["observation.images.head_depth"]
    assert not [r for r in caplog.records if "depth_unit" in r.getMessage()]
    assert frame.shape[0] == 1 and float(frame.max()) > 10  # millimetres, not metres


def test_a_dataset_with_the_old_mask_names_is_read_flagged_and_migrated(demo_dir, tmp_path, capsys):
    src = demo_dir / "demo" / "agibot_g1_small"
    old = tmp_path / "old"
    shutil.copytree(src, old)
    rename_features(old, {new: legacy for legacy, new in LEGACY_MASKS.items()})  # as written before the rename
    assert "action_mask" in json.loads((old / "meta" / "info.json").read_text())["features"]
    # our readers accept the legacy names ...
    want = read_vector_columns(src, [STATE_MASK, ACTION_MASK])
    got = read_vector_columns(old, [STATE_MASK, ACTION_MASK])
    assert all(np.array_equal(want[k], got[k]) for k in want)
    # ... the validator names the rule and the fix ...
    report = validate_dataset(old, decode_frames=False)
    assert not report.ok and "run rhinovla-stats DIR --migrate" in report.format()
    # ... and the migration makes it a current dataset again, loadable by lerobot
    assert stats_main([str(old), "--migrate"]) == 0
    assert "files with renamed masks" in capsys.readouterr().out
    assert validate_dataset(old).ok
    ds = _dataset(old)
    assert ACTION_MASK in ds[0] and "action_mask" not in ds[0]
    assert json.loads((old / "meta" / "stats.json").read_text()).keys() == json.loads((src / "meta" / "stats.json").read_text()).keys()


LEROBOT_EDIT = Path(sys.executable).with_name("lerobot-edit-dataset")


def _edit(*args: str) -> subprocess.CompletedProcess:
    r = subprocess.run([str(LEROBOT_EDIT), *args], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, (r.stdout + r.stderr)[-3000:]
    return r


def test_subtasks_are_in_lerobots_language_columns(demo_dir):
    from lerobot.datasets.language_render import active_at

    root = demo_dir / "demo" / "agibot_g1"
    side = read_sidecar(root, episodes=True)
    ep = next(e for e in side["episodes"] if len(e["subtasks"]) >= 2)
    ds = _dataset(root)
    assert ds.meta.has_language_columns
    lo = int(ds.meta.episodes[ep["episode_index"]]["dataset_from_index"])
    for s in ep["subtasks"]:
        item = ds[lo + s["start_frame"]]
        row = active_at(float(item["timestamp"]), persistent=item["language_persistent"], style="subtask")
        assert row["content"] == s["text"] and row["role"] == "assistant"


def test_lerobots_edit_tools_then_rebuild_gives_a_valid_dataset(demo_dir, tmp_path):
    src = demo_dir / "demo" / "agibot_g1"
    side = read_sidecar(src, episodes=True)
    cut = tmp_path / "cut"
    _edit("--repo_id", "rhinovla/g1", "--root", str(src), "--new_root", str(cut), "--operation.type", "delete_episodes",
          "--operation.episode_indices", "[0]")
    assert not (cut / "meta" / "rhinovla.json").exists()  # lerobot's tools drop our sidecar ...
    assert not validate_dataset(cut, decode_frames=False).ok
    assert stats_main([str(cut), "--rebuild"]) == 0  # ... the data and info.json's provenance rebuild it
    assert validate_dataset(cut).ok
    rebuilt = read_sidecar(cut, episodes=True)
    assert rebuilt["robot"] == side["robot"] and rebuilt["view_map"] == side["view_map"]
    assert [e["task"] for e in rebuilt["episodes"]] == [e["task"] for e in side["episodes"][1:]]
    # sub-tasks come back from lerobot's language columns (which its tools keep)
    assert [[s["text"] for s in e["subtasks"]] for e in rebuilt["episodes"]] == [[s["text"] for s in e["subtasks"]] for e in side["episodes"][1:]]
    stats = json.loads((cut / "meta" / "stats.json").read_text())  # mask-aware again after lerobot's re-aggregation
    never = [d for d, n in enumerate(rebuilt["norm_stats"][str(rebuilt["instance_id"])]["action"]["count"]) if not n]
    assert all(stats[ACTION]["q01"][d] == -1.0 and stats[ACTION]["mean"][d] == 0.0 for d in never)


def test_merging_two_robots_is_refused_by_lerobot(demo_dir, tmp_path):
    """A mixture (configs/mix.yaml) combines robots; a merged dataset cannot (different features)."""
    r = subprocess.run(
        [str(LEROBOT_EDIT), "--new_repo_id", "rhinovla/both", "--new_root", str(tmp_path / "both"), "--operation.type", "merge",
         "--operation.repo_ids", "['rhinovla/a', 'rhinovla/b']",
         "--operation.roots", f"['{demo_dir / 'demo' / 'agibot_g1'}', '{demo_dir / 'demo' / 'galbot_g1'}']"],
        capture_output=True, text=True, timeout=600,
    )
    assert r.returncode != 0 and not (tmp_path / "both" / "meta" / "rhinovla.json").exists()


def test_a_split_by_lerobot_rebuilds_into_two_valid_datasets(demo_dir, tmp_path):
    src = demo_dir / "demo" / "agibot_g1_dexhand"
    n = json.loads((src / "meta" / "info.json").read_text())["total_episodes"]
    _edit("--repo_id", "rhinovla/dex", "--root", str(src), "--new_root", str(tmp_path / "split"), "--operation.type", "split",
          "--operation.splits", json.dumps({"train": list(range(n - 1)), "val": [n - 1]}))
    for name, count in (("train", n - 1), ("val", 1)):
        part = tmp_path / "split" / name
        assert stats_main([str(part), "--rebuild"]) == 0
        assert validate_dataset(part).ok and len(read_episodes(part)) == count
