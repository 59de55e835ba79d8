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


def check_valid_chunk_starts(root: Path, entry: dict, horizon: int = HORIZON) -> None:
    """Every chunk start marked valid has every exported slot active where the loader reads it."""
    t = pq.read_table(sorted((root / "data").rglob("*.parquet"))[0], columns=["episode_index", "valid_chunk_start"])
    valid = t.column("valid_chunk_start").to_numpy()
    ep = t.column("episode_index").to_numpy()
    cols = read_vector_columns(root, [STATE_MASK, ACTION_MASK])
    n = len(valid)
    longest = max(np.bincount(ep))
    assert set(np.unique(valid)) <= {0, 1} and (valid.sum() > 0) == (longest >= horizon)  # 20-frame episodes hold no 30-step chunk
    for i in np.flatnonzero(valid):
        assert i + horizon <= n and (ep[i:i + horizon] == ep[i]).all()  # the chunk stays in its episode
        assert cols[STATE_MASK][i, entry["active_state_slots"]].all()
        assert cols[ACTION_MASK][i:i + horizon][:, entry["active_action_slots"]].all()


def test_one_dataset_export_satisfies_the_loader(demo_dir, tmp_path):
    src = tmp_path / "g1"
    shutil.copytree(demo_dir / "demo" / "agibot_g1", src)
    assert stats_main([str(src), "--export-reference", "--out", str(tmp_path / "ref")]) == 0
    root = tmp_path / "ref" / "g1"  # the reference's copy (lerobot 0.5.1 opens it: tests/clients/)
    entry = check_mapping(yaml.safe_load((root / "meta" / "native72.yaml").read_text()), "g1")
    assert Path(entry["root"]) == root.absolute()
    norm = json.loads((root / "meta" / "norm.json").read_text())
    check_norm(norm)
    check_valid_chunk_starts(root, entry)
    # the sparse head commands of the demo are active in too few frames: left out, and said so
    assert entry["rhinovla_left_out_action_slots"] == norm["_meta"]["left_out_action_dims"]
    assert any("head_depth" in v for v in entry["rhinovla_views_left_out"])  # depth has no reference modality
    assert {v["key"]: v["role"] for v in entry["views"]} == {
        "observation.images.head_rgb": "top_head", "observation.images.left_wrist_rgb": "hand_left",
        "observation.images.right_wrist_rgb": "hand_right"}
    assert validate_dataset(src).ok and not (src / "meta" / "norm.json").exists()  # the dataset itself is left as it was
    record = json.loads((root / "meta" / "rhinovla_export.json").read_text())
    assert set(record["left_out_features"]) == {"language_persistent", "language_events"} and record["source"] == str(src.absolute())
    info = json.loads((root / "meta" / "info.json").read_text())
    assert "valid_chunk_start" in info["features"] and not {"language_persistent", "language_events"} & set(info["features"])
    # the videos are the dataset's own files (hard links), not re-encoded copies
    for mp4 in (src / "videos").rglob("*.mp4"):
        assert (root / mp4.relative_to(src)).samefile(mp4)


def test_mixture_export_shares_one_norm_and_writes_the_trainer_block(demo_dir, tmp_path, capsys):
    mix = tmp_path / "mix.yaml"
    doc = yaml.safe_load((REPO / "configs" / "mix.yaml").read_text())
    doc["horizon"] = 12  # every demo dataset holds 12-frame chunks
    mix.write_text(yaml.safe_dump(doc))
    out = tmp_path / "ref"
    assert stats_main(["--export-reference", "--mix", str(mix), "--out", str(out), "--data-dir", str(demo_dir)]) == 0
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
        assert Path(entry["root"]) == out / e["id"]
        check_valid_chunk_starts(Path(entry["root"]), entry, horizon=12)
    assert sum(e["weight"] for e in m["datasets"]) == pytest.approx(1.0)  # p_i of the power-law mixture
    assert cfg["view_roles"] == ["top_head", "hand_left", "hand_right"] and cfg["view_modalities"] == ["rgb"] * 3
    assert set(cfg["view_role_vocab"]) == ROLE_VOCAB


def longest_episode(root: Path) -> int:
    ep = np.concatenate([pq.read_table(f, columns=["episode_index"]).column(0).to_numpy() for f in sorted((root / "data").rglob("*.parquet"))])
    return int(np.bincount(ep).max())


def write_mix(tmp_path: Path, datasets: list[dict], **keys) -> Path:
    doc = {**yaml.safe_load((REPO / "configs" / "mix.yaml").read_text()), **keys, "datasets": datasets}
    path = tmp_path / f"mix-{len(list(tmp_path.glob('mix-*')))}.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


@pytest.mark.parametrize("horizon", [21, 25, 30, 41])
def test_mixture_export_refuses_datasets_without_a_chunk_start_unless_told_to_leave_them_out(demo_dir, tmp_path, capsys, horizon):
    """Issue 28 item 2: L72 raises "no valid chunk starts" on such a dataset; the export refuses it
    (exit 2, every one named with the horizon), or with --leave-out-unusable exports the others."""
    datasets = yaml.safe_load((REPO / "configs" / "mix.yaml").read_text())["datasets"]
    short = sorted(d["name"] for d in datasets if longest_episode(demo_dir / d["path"]) < horizon)  # the demos' masks hold long runs
    mix = write_mix(tmp_path, datasets, horizon=horizon)
    out = tmp_path / "ref"
    args = ["--export-reference", "--mix", str(mix), "--out", str(out), "--data-dir", str(demo_dir)]
    code = stats_main(args)
    err = capsys.readouterr().err
    if not short:
        assert code == 0, err
        return
    assert code == 2 and not out.exists()  # nothing written
    assert all(f"{n}: no valid chunk start at horizon {horizon}" in err for n in short), err
    assert "--leave-out-unusable" in err
    code = stats_main(args + ["--leave-out-unusable"])
    err = capsys.readouterr().err
    if len(short) == len(datasets):
        assert code == 2 and "no dataset of the mixture" in err
        return
    assert code == 0, err
    m = yaml.safe_load((out / "rhinovla_mixture.yaml").read_text())["datasets"]["vla_data"]["mixture"]
    assert sorted(e["id"] for e in m["datasets"]) == sorted(d["name"] for d in datasets if d["name"] not in short)
    assert sum(e["weight"] for e in m["datasets"]) == pytest.approx(1.0)
    assert not any((out / n).exists() for n in short)
    assert all(f"{n}: no valid chunk start at horizon {horizon}" in err for n in short)  # said as a warning


def test_single_dataset_export_without_a_chunk_start_exits_2_naming_it(demo_dir, tmp_path, capsys):
    src = demo_dir / "demo" / "galbot_g1"  # 24-frame episodes
    code = stats_main([str(src), "--export-reference", "--horizon", "30", "--out", str(tmp_path / "ref")])
    assert code == 2 and "galbot_g1: no valid chunk start at horizon 30 (no episode is 30 frames long (longest 24))" in capsys.readouterr().err
    assert not (tmp_path / "ref" / "galbot_g1").exists()
    assert stats_main([str(src), "--export-reference", "--horizon", "24", "--out", str(tmp_path / "ref")]) == 0


def test_delta_mixture_needs_equal_slot_sets(demo_dir, tmp_path, capsys):
    """L72 _select_action_norm_stats compares each source's delta / absolute slots with the ONE shared norm's _meta."""
    g1, dex = ({"name": n, "path": f"demo/{n}"} for n in ("agibot_g1", "agibot_g1_dexhand"))
    base = ["--export-reference", "--data-dir", str(demo_dir), "--action-type", "delta_from_current_state"]
    code = stats_main(base + ["--mix", str(write_mix(tmp_path, [g1, dex], horizon=12)), "--out", str(tmp_path / "a")])
    err = capsys.readouterr().err
    assert code == 2 and "slot sets differ" in err and "agibot_g1_dexhand: delta" in err, err
    assert not (tmp_path / "a").exists()
    twin = {"name": "agibot_g1_twin", "path": "demo/agibot_g1"}  # the same robot's data twice: the same slots
    out = tmp_path / "b"
    assert stats_main(base + ["--mix", str(write_mix(tmp_path, [g1, twin], horizon=12)), "--out", str(out)]) == 0
    cfg = yaml.safe_load((out / "rhinovla_mixture.yaml").read_text())["datasets"]["vla_data"]
    norm = json.loads(Path(cfg["norm_stats_path"]).read_text())
    for e in cfg["mixture"]["datasets"]:
        assert e["action_type"] == "delta_from_current_state"
        entry = yaml.safe_load(Path(e["mapping_path"]).read_text())["datasets"][0]
        # what the loader derives (L72 _resolve_action_delta_slots) equals the norm's lists
        delta = sorted(set(entry["active_action_slots"]) & set(entry["active_state_slots"]) - set(entry["absolute_action_slots"]))
        assert delta == norm["_meta"]["delta_from_state_slots"]
        assert sorted(set(entry["absolute_action_slots"]) & set(entry["active_action_slots"])) == norm["_meta"]["absolute_action_slots"]
