"""Mixture files: the committed configs/mix.yaml runs on a fresh checkout; every rule has an exact error."""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from rhinovla_cli.demos import DEMOS, build_demo
from rhinovla_cli.mix import main as mix_main
from rhinovla_data.train.mixture import MixtureError, load_mixture

REPO = Path(__file__).resolve().parents[3]
MIX = REPO / "configs" / "mix.yaml"





def write_mix(tmp_path: Path, doc: dict) -> Path:
    p = tmp_path / "mix.yaml"
    p.write_text(yaml.safe_dump(doc, sort_keys=False))
    return p


def entry(demo_dir: Path, name: str, **extra) -> dict:
    return {"name": name, "path": str(demo_dir / "demo" / name), **extra}


def copy_dataset(demo_dir: Path, name: str, dst: Path, edit) -> Path:
    shutil.copytree(demo_dir / "demo" / name, dst)
    side = dst / "meta" / "rhinovla.json"
    doc = json.loads(side.read_text())
    edit(doc)
    side.write_text(json.dumps(doc))
    return dst


def problems(err: pytest.ExceptionInfo) -> list[str]:
    return err.value.problems


def test_committed_mix_names_three_marked_demo_datasets_under_data_demo():
    doc = yaml.safe_load(MIX.read_text())
    assert doc.get("data_dir", "data") == "data" and "/data/" in (REPO / ".gitignore").read_text()
    marked = [e for e in doc["datasets"] if e.get("demo")]
    assert len(marked) >= 3 and all(e["demo"] in DEMOS and e["path"].startswith("demo/") for e in marked)


def test_dry_run_on_a_fresh_checkout_builds_the_demos_and_prints_the_plan(demo_mix):
    d, run = demo_mix
    assert run["returncode"] == 0, run["stderr"][-3000:]
    for name in ("agibot_g1", "agibot_g1_dexhand", "agibot_g1_small", "galbot_g1"):
        assert f"demo dataset {name!r} missing at {d / 'demo' / name}; building it (first use)" in run["stderr"]
        assert (d / "demo" / name / "meta" / "rhinovla.json").is_file()
    out = run["stdout"]
    assert "| dataset" in out and "| p_i" in out and "expected/epoch" in out
    for name, n in (("agibot_g1", 236), ("agibot_g1_dexhand", 152), ("agibot_g1_small", 40), ("galbot_g1", 72)):
        assert any(line.startswith(f"| {name} ") and f"| {n} " in line for line in out.splitlines())


def test_json_plan_matches_the_formula(demo_dir, capsys):
    assert mix_main([str(MIX), "--json", "--data-dir", str(demo_dir)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["alpha"] == 0.43 and [d["name"] for d in out["datasets"]] == ["agibot_g1", "agibot_g1_dexhand", "agibot_g1_small", "galbot_g1"]
    n = np.array([d["samples"] for d in out["datasets"]], float)
    assert n.tolist() == [236, 152, 40, 72]
    np.testing.assert_allclose([d["p"] for d in out["datasets"]], n**0.43 / (n**0.43).sum(), rtol=1e-12)
    assert all(Path(d["root"]).is_dir() for d in out["datasets"])


def test_defaults_and_weight_override(demo_dir, tmp_path):
    mix = load_mixture(write_mix(tmp_path, {"datasets": [entry(demo_dir, "agibot_g1"), entry(demo_dir, "agibot_g1_small", weight=2.0)]}))
    assert (mix.alpha, mix.horizon, mix.image_size, mix.missing_view, mix.normalization) == (0.43, 30, 256, "drop", "quantile")
    assert mix.views == tuple(mix.datasets[0].view_map)  # default: every view of the first dataset
    n, w = np.array([236.0, 40.0]), np.array([1.0, 2.0])
    np.testing.assert_allclose(mix.probabilities(), w * n**0.43 / (w * n**0.43).sum())


def test_a_marked_missing_demo_is_built_with_a_log_line(demo_dir, tmp_path, caplog):
    doc = {"datasets": [{"name": "small", "path": "fresh/agibot_g1_small", "demo": "agibot_g1_small"}]}
    path = write_mix(tmp_path, doc)
    with caplog.at_level(logging.WARNING, logger="rhinovla_data.train.mixture"):
        mix = load_mixture(path, builder=build_demo, data_dir=tmp_path / "d")
    assert mix.datasets[0].samples == 40
    assert f"{path}: demo dataset 'agibot_g1_small' missing at {tmp_path / 'd' / 'fresh' / 'agibot_g1_small'}; building it (first use)" in caplog.text
    with pytest.raises(MixtureError) as err:  # the library alone cannot build: it never imports converters
        load_mixture(path, data_dir=tmp_path / "other")
    assert problems(err) == [
        f"datasets[0].path: {tmp_path / 'other' / 'fresh' / 'agibot_g1_small'} does not exist and no demo builder was given (run it through rhinovla-mix)"
    ]


def test_every_problem_of_a_file_is_reported_with_file_and_key(demo_dir, tmp_path):
    doc = {
        "alpha": -1,
        "horizon": 0,
        "missing_view": "skip",
        "normalization": "minmax",
        "loss_weights": {"grippers": 2.0, "fingers": 1.0, "reserved": 0.5},
        "views": ["head_rgb", "nose_rgb"],
        "shuffle": True,
        "datasets": [
            entry(demo_dir, "agibot_g1", wieght=2),
            {"name": "gone", "path": str(tmp_path / "nowhere")},
            entry(demo_dir, "agibot_g1_small", weight=0),
        ],
    }
    path = write_mix(tmp_path, doc)
    with pytest.raises(MixtureError) as err:
        load_mixture(path)
    assert problems(err) == [
        "shuffle: unknown key (known: alpha, horizon, image_size, views, missing_view, normalization, loss_weights, seed, data_dir, datasets)",
        "alpha: expected a finite number >= 0, got -1",
        "horizon: expected an integer > 0 and <= 1000, got 0",
        "missing_view: 'skip' is not one of drop, error",
        "normalization: 'minmax' is not one of quantile, zscore",
        "loss_weights.fingers: unknown slot group (known: arm_0, arm_1, grippers, hand_0, hand_1, head, torso, folded_leg, waist, base, reserved)",
        "loss_weights.reserved: reserved slots are never supervised; weight must be 0, got 0.5",
        "views[1]: 'observation.images.nose_rgb' is not observation.images.{role}_{modality} with a registered role "
        "(head, head_left, head_right, head_back, front, overhead, left_wrist, right_wrist, wrist, back_left, back_right, third_person) and modality (rgb, depth, rgbd)",
        "datasets[0].wieght: unknown key (known: name, path, weight, demo)",
        f"datasets[1].path: {tmp_path / 'nowhere'} does not exist (rule: only `demo:` entries are built on first use)",
        "datasets[2].weight: expected a finite number > 0, got 0",
    ]
    assert str(err.value).startswith(f"11 problem(s) in {path}:\n  {path}: shuffle: unknown key")


def test_incompatible_slot_schema_version(demo_dir, tmp_path):
    ds = copy_dataset(demo_dir, "agibot_g1_small", tmp_path / "v2", lambda d: d.update(slot_schema_version=2))
    with pytest.raises(MixtureError) as err:
        load_mixture(write_mix(tmp_path, {"datasets": [{"path": str(ds)}]}))
    [msg] = problems(err)
    assert msg.startswith(f"datasets[0]: {ds}/meta/rhinovla.json: slot_schema_version 2 != 1 of ")
    assert msg.endswith("slots72.yaml (rule: datasets of one mixture share the slot schema; reconvert it)")


def test_duplicate_instance_id_with_a_different_robot(demo_dir, tmp_path):
    ds = copy_dataset(demo_dir, "agibot_g1_small", tmp_path / "other", lambda d: d.update(robot="other_robot"))
    doc = {"datasets": [entry(demo_dir, "agibot_g1"), entry(demo_dir, "agibot_g1_small"), {"name": "other", "path": str(ds)}]}
    with pytest.raises(MixtureError) as err:
        load_mixture(write_mix(tmp_path, doc))
    # the same robot twice under one instance_id (datasets 0 and 1) is fine
    assert problems(err) == [
        "datasets[2]: instance_id 0 is robot 'other_robot' here but 'agibot_g1' in datasets[0] (rule: one instance_id routes one robot's adapter)"
    ]


def test_a_mixture_that_supervises_no_action_slot_is_refused(demo_dir, tmp_path, caplog):
    """Issue 17 item 10: it trained with a loss of exactly 0 and exit 0."""
    ds = copy_dataset(demo_dir, "agibot_g1_small", tmp_path / "state_only", lambda d: d.update(active_action_slots=[]))
    with pytest.raises(MixtureError) as err:
        load_mixture(write_mix(tmp_path, {"datasets": [{"name": "state_only", "path": str(ds)}]}))
    assert "no dataset of this mixture has an active action slot, so the action loss would be exactly 0" in problems(err)[0]
    mix = load_mixture(write_mix(tmp_path, {"datasets": [entry(demo_dir, "agibot_g1"), {"name": "state_only", "path": str(ds)}]}))
    assert len(mix.datasets) == 2
    assert "dataset state_only has no active action slot: it adds no action loss" in caplog.text


def test_requested_view_a_dataset_lacks_errors_or_drops_per_policy(demo_dir, tmp_path):
    doc = {"views": ["head_rgb", "front_rgb"], "missing_view": "error", "datasets": [entry(demo_dir, "agibot_g1_small")]}
    with pytest.raises(MixtureError) as err:
        load_mixture(write_mix(tmp_path, doc))
    assert problems(err) == [
        f"datasets[0]: {demo_dir / 'demo' / 'agibot_g1_small'} lacks view(s) observation.images.front_rgb (missing_view: error; use drop to mask them)"
    ]
    mix = load_mixture(write_mix(tmp_path, {**doc, "missing_view": "drop"}))
    assert mix.views == ("observation.images.head_rgb", "observation.images.front_rgb")
    with pytest.raises(MixtureError) as err:
        load_mixture(write_mix(tmp_path, {**doc, "views": ["front_rgb"], "missing_view": "drop"}))
    assert "has none of the requested views observation.images.front_rgb" in problems(err)[0]


def test_sidecar_missing_nan_stats_and_empty_dataset(demo_dir, tmp_path):
    no_side = tmp_path / "no_side"
    shutil.copytree(demo_dir / "demo" / "agibot_g1_small", no_side)
    (no_side / "meta" / "rhinovla.json").unlink()

    def nan_stats(d):
        d["norm_stats"]["0"]["state"]["std"][3] = float("nan")

    nan = copy_dataset(demo_dir, "agibot_g1_small", tmp_path / "nan", nan_stats)
    empty = copy_dataset(demo_dir, "agibot_g1_small", tmp_path / "empty", lambda d: None)
    info = json.loads((empty / "meta" / "info.json").read_text())
    (empty / "meta" / "info.json").write_text(json.dumps({**info, "total_frames": 0}))
    doc = {"datasets": [{"path": str(no_side)}, {"path": str(nan)}, {"path": str(empty)}]}
    with pytest.raises(MixtureError) as err:
        load_mixture(write_mix(tmp_path, doc))
    assert problems(err) == [
        f"datasets[0].path: {no_side}/meta/rhinovla.json: sidecar missing (rule: every slot-contract dataset has meta/rhinovla.json; reconvert it)",
        f"datasets[1]: {nan}/meta/rhinovla.json: norm_stats.0.state.std[3] = nan (rule: statistics must be finite; recompute with rhinovla-stats)",
        f"datasets[2].path: {empty} has 0 frames (rule: a mixture dataset must not be empty)",
    ]
