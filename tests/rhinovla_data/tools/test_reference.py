"""The reference-trainer export checked key by key against the facts of its loader.

Facts (read with the search tools, cited; nothing of that code is copied here):
  L72 = HUIXI-AI/RhinoVLA@83fb32a8080e2d193a26c102628f9e07fe401da3:rhinovla/dataloader/lerobot_native72.py
  QWEN = HUIXI-AI/RhinoVLA@f9c9c975fa2375a3c19056aff940e41d2a067c0a:rhinovla/model/modules/qwen.py
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml

from rhinovla_cli.stats import main as stats_main
from rhinovla_data.contract.columns import ACTION_MASK, STATE_MASK
from rhinovla_data.contract.files import read_vector_columns
from rhinovla_data.check.validate import validate_dataset

# QWEN module constants _DEFAULT_VIEW_ROLE_VOCAB / _DEFAULT_VIEW_MODALITY_VOCAB
ROLE_VOCAB = {"image", "side", "hand", "top_head", "hand_left", "hand_right", "head", "head_center", "head_left", "head_right",
              "head_back", "back_left", "back_right", "cam_left_high", "cam_right_high", "cam_left_wrist", "cam_right_wrist", "cam_high"}
MODALITY_VOCAB = {"rgb", "fisheye"}
HORIZON = 30
REPO = Path(__file__).resolve().parents[3]


def check_mapping(mapping: dict, dataset_id: str) -> dict:
    """What L72 load_lerobot_mapping / _select_mapping_dataset / _native_slot_spec require."""
    assert mapping["format"] == "lerobot" and mapping["target_dim"] == 72
    (entry,) = mapping["datasets"]
    assert entry["dataset_id"] == dataset_id
    root = Path(entry["root"])
    assert root.is_absolute() and (root / "meta" / "info.json").is_file()  # passed to LeRobotDataset as is
    for g in entry["native_joint_groups"]:
        assert "action_source" not in g  # only a group-level `state_source: none` exists
        assert len(g["action_source_indices"]) == len(g["target_slots"]), g  # "action_source_indices length != target_slots length"
        if g.get("state_source") == "none":
            assert g["state_source_indices"] == []
        else:
            assert len(g["state_source_indices"]) == len(g["target_slots"]), g
        assert all(0 <= s < 72 for s in g["target_slots"])
    targets = {s for g in entry["native_joint_groups"] for s in g["target_slots"]}
    assert set(entry["active_state_slots"]) <= targets and set(entry["active_action_slots"]) <= targets
    for v in entry["views"]:  # QWEN _build_qwenvl_messages_cpu: "Unknown view role/modality"
        assert v["role"] in ROLE_VOCAB and v["modality"] in MODALITY_VOCAB, v
    # L72 sampling: valid_chunk_filter valid_chunk_start reads this per-frame column (== 1 keeps the start)
    assert entry["sampling"]["valid_chunk_filter"] == "valid_chunk_start"
    return entry


def check_norm(norm: dict) -> None:
    """L72 _select_action_norm_stats / expand_stats_to_rhino72: 72-D arrays, abs pair, delta pair + _meta lists."""
    for key in ("state_mean", "state_std", "action_mean", "action_std", "action_abs_mean", "action_abs_std", "action_delta_mean", "action_delta_std"):
        assert len(norm[key]) == 72 and all(np.isfinite(norm[key])), key
    assert all(s > 0 for s in norm["state_std"] + norm["action_std"] + norm["action_delta_std"])
    meta = norm["_meta"]
    assert meta["delta_from_state_slots"] == sorted(set(meta["active_action_dims"]) & set(meta["active_state_dims"]))
    assert meta["absolute_action_slots"] == sorted(set(meta["active_action_dims"]) - set(meta["active_state_dims"]))


def check_valid_chunk_starts(root: Path, entry: dict) -> None:
    """Every chunk start marked valid has every exported slot active where the loader reads it."""
    t = pq.read_table(sorted((root / "data").rglob("*.parquet"))[0], columns=["episode_index", "valid_chunk_start"])
    valid = t.column("valid_chunk_start").to_numpy()
    ep = t.column("episode_index").to_numpy()
    cols = read_vector_columns(root, [STATE_MASK, ACTION_MASK])
    n = len(valid)
    longest = max(np.bincount(ep))
    assert set(np.unique(valid)) <= {0, 1} and (valid.sum() > 0) == (longest >= HORIZON)  # 20-frame episodes hold no 30-step chunk
    for i in np.flatnonzero(valid):
        assert i + HORIZON <= n and (ep[i:i + HORIZON] == ep[i]).all()  # the chunk stays in its episode
        assert cols[STATE_MASK][i, entry["active_state_slots"]].all()
        assert cols[ACTION_MASK][i:i + HORIZON][:, entry["active_action_slots"]].all()


def test_one_dataset_export_satisfies_the_loader(demo_dir, tmp_path):
    root = tmp_path / "g1"
    shutil.copytree(demo_dir / "demo" / "agibot_g1", root)
    assert stats_main([str(root), "--export-reference"]) == 0
    entry = check_mapping(yaml.safe_load((root / "meta" / "native72.yaml").read_text()), "g1")
    norm = json.loads((root / "meta" / "norm.json").read_text())
    check_norm(norm)
    check_valid_chunk_starts(root, entry)
    # the sparse head commands of the demo are active in too few frames: left out, and said so
    assert entry["rhinovla_left_out_action_slots"] == norm["_meta"]["left_out_action_dims"]
    assert any("head_depth" in v for v in entry["rhinovla_views_left_out"])  # depth has no reference modality
    assert {v["key"]: v["role"] for v in entry["views"]} == {
        "observation.images.head_rgb": "top_head", "observation.images.left_wrist_rgb": "hand_left",
        "observation.images.right_wrist_rgb": "hand_right"}
    assert validate_dataset(root).ok  # the extra column leaves the dataset valid


def test_mixture_export_shares_one_norm_and_writes_the_trainer_block(demo_dir, tmp_path, capsys):
    mix = tmp_path / "mix.yaml"
    doc = yaml.safe_load((REPO / "configs" / "mix.yaml").read_text())
    for d in doc["datasets"]:  # copies: the export adds a column to each dataset
        shutil.copytree(demo_dir / d["path"], tmp_path / "data" / d["path"])
    mix.write_text(yaml.safe_dump(doc))
    out = tmp_path / "ref"
    assert stats_main(["--export-reference", "--mix", str(mix), "--out", str(out), "--data-dir", str(tmp_path / "data")]) == 0
    cfg = yaml.safe_load((out / "rhinovla_mixture.yaml").read_text())["datasets"]["vla_data"]
    norm_path = Path(cfg["norm_stats_path"])
    check_norm(json.loads(norm_path.read_text()))
    m = cfg["mixture"]
    # L72 validate_native72_mixture_config: unique ids == mapping_dataset_id, weights > 0, ONE shared norm,
    # epoch_samples > 0 and divisible by the global batch size
    ids = [e["id"] for e in m["datasets"]]
    assert len(set(ids)) == len(ids) == len(doc["datasets"]) and m["epoch_samples"] > 0 and m["epoch_samples"] % 32 == 0
    for e in m["datasets"]:
        assert e["id"] == e["mapping_dataset_id"] and e["weight"] > 0 and e["action_type"] == "absolute_joint_position"
        assert Path(e["norm_stats_path"]).resolve() == norm_path.resolve()
        entry = check_mapping(yaml.safe_load(Path(e["mapping_path"]).read_text()), e["id"])
        check_valid_chunk_starts(Path(entry["root"]), entry)
    assert sum(e["weight"] for e in m["datasets"]) == pytest.approx(1.0)  # p_i of the power-law mixture
    assert cfg["view_roles"] == ["top_head", "hand_left", "hand_right"] and cfg["view_modalities"] == ["rgb"] * 3
    assert set(cfg["view_role_vocab"]) == ROLE_VOCAB
