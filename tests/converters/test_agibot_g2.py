"""AgiBot World 2026 (G2) archives in the release's layout -> LeRobot v3.0 slot contract.

Fixtures: converters/fixtures/agibot_g2.py (layout sources cited there): `<task>/<a>_<b>.tar.gz`
with the dataset under `data/`, 169- and 162-wide states described by `field_descriptions`
(`state/joint/position`, ...), cameras top_head / hand_* / head_*_fisheye / head_depth at the
release's sizes (and a shard at twice the size), key_frame Task Frames, instruction_segments.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from converters.fixtures import agibot_g2 as fx
from converters.fixtures.lerobot import default_color
from rhinovla_cli.convert import main as convert_main
from rhinovla_data.contract.errors import RhinoVLAError
from rhinovla_data.contract.mapping import get_robot_mapping
from rhinovla_data.contract.schema import slot_space
from rhinovla_data.contract.sidecar import read_sidecar
from rhinovla_data.check.validate import validate_dataset
from rhinovla_data.write.lerobot_ingest import find_archives, prepare_archive

S = slot_space()
ARM0 = [S.index(f"arm0_joint{j}") for j in range(7)]
ARM1 = [S.index(f"arm1_joint{j}") for j in range(7)]
G0, G1 = S.index("gripper_0"), S.index("gripper_1")
BASE = [S.index("base_vx"), S.index("base_yaw_rate")]
MAPPED = sorted(ARM0 + ARM1 + [G0, G1])

FRAMES = (fx.TaskFrame(0, 10, "Pick up the cup and place it on the tray"), fx.TaskFrame(10, 18, "Wipe the table with the cloth"))
SEGMENTS = (fx.Segment(0, 5, "Reach for the cup"), fx.Segment(5, 12, "Place the cup", "Place"), fx.Segment(12, 18, "Wipe", "Wipe"),
            fx.Segment(0, 18, "left arm holds", "Hold", track="Left arm"))
REC_LONG = fx.G2Recording(0, n_frames=18, seed=100, task_frames=FRAMES, segments=SEGMENTS)
REC_COPY = fx.G2Recording(1, n_frames=8, seed=101, action="copy_of_state")
REC_BIG = fx.G2Recording(2, n_frames=4, seed=100, task_frames=(fx.TaskFrame(0, 4, "Open the drawer"),))
REC_NOFISH = fx.G2Recording(3, n_frames=5, seed=102)
REC_BAD = fx.G2Recording(4, n_frames=5, seed=103, corrupt_video="observation.images.hand_left")
NO_FISHEYE = [k for k in fx.CAMERAS if "fisheye" not in k]


@pytest.fixture(scope="module")
def converted(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("g2")
    src = tmp / "agibot_world_2026"
    fx.write_g2_archive(src, "task_3001", "0_1", [REC_LONG, REC_COPY])
    fx.write_g2_archive(src, "task_3001", "2_2", [REC_BIG], state_width=162, camera_scale=2)
    fx.write_g2_archive(src, "task_3002", "3_4", [REC_NOFISH, REC_BAD], pack=False, cameras=NO_FISHEYE)
    (src / "task_3002" / "5_5.tar.gz").write_bytes(b"\x1f\x8b not really gzip")
    out = tmp / "out"
    rc = convert_main(["agibot-g2", str(src), "--out", str(out), "--quiet"])
    ds = LeRobotDataset("rhinovla/agibot_g2_test", root=out, video_backend="pyav")
    sidecar = read_sidecar(out, episodes=True)
    quarantine = json.loads((out / "meta" / "quarantine.json").read_text())
    by_source = {e["source"]: e for e in sidecar["episodes"]}
    reasons = {q["episode"]: " ".join(q["reasons"]) for q in quarantine["episodes"]}
    return rc, ds, sidecar, by_source, reasons, out, src


def arrays(ds, index: int) -> dict[str, np.ndarray]:
    ep = ds.meta.episodes[index]
    rows = ds.hf_dataset.select(range(ep["dataset_from_index"], ep["dataset_to_index"]))
    return {k: np.asarray(rows[k]) for k in ("observation.state", "mask.state", "action", "mask.action", "instance_id")}


def of(converted, source: str) -> dict[str, np.ndarray]:
    _, ds, _, by_source, _, _, _ = converted
    return arrays(ds, by_source[source]["episode_index"])


LONG0, LONG1 = "task_3001/0_1/episode_000000/task_frame_00", "task_3001/0_1/episode_000000/task_frame_01"
COPY, BIG = "task_3001/0_1/episode_000001", "task_3001/2_2/episode_000002/task_frame_00"


def test_release_layout_converts_with_the_shipped_mapping_and_no_flags(converted):
    rc, ds, sidecar, by_source, reasons, out, _ = converted
    assert rc == 0
    assert sorted(by_source) == sorted([LONG0, LONG1, COPY, BIG])
    assert ds.num_frames == 10 + 8 + 8 + 4
    report = validate_dataset(out)
    assert report.ok, report.format()
    assert sidecar["robot"] == "agibot_g2" and sidecar["instance_id"] == 10
    videos = sorted(k for k, v in ds.meta.features.items() if v["dtype"] == "video")
    assert videos == sorted(f"observation.images.{r}_rgb" for r in ("head", "left_wrist", "right_wrist", "head_left", "head_right", "head_back"))
    assert sidecar["active_state_slots"] == MAPPED and sidecar["active_action_slots"] == sorted(MAPPED + BASE)


def test_long_recording_is_cut_at_its_task_frames(converted):
    _, _, _, by_source, _, _, _ = converted
    a, b = by_source[LONG0], by_source[LONG1]
    assert (a["length"], b["length"]) == (10, 8)
    assert a["task"] == "Pick up the cup and place it on the tray" and b["task"] == "Wipe the table with the cloth"
    assert a["metadata"]["frames"] == [0, 10] and b["metadata"]["frames"] == [10, 18]
    # default-track instruction segments, clipped to the cut and relative to it; other tracks are not sub-tasks
    assert [(s["start_frame"], s["end_frame"], s["text"]) for s in a["subtasks"]] == [(0, 5, "Reach for the cup"), (5, 10, "Place the cup")]
    assert [(s["start_frame"], s["end_frame"], s["text"]) for s in b["subtasks"]] == [(0, 2, "Place the cup"), (2, 8, "Wipe")]
    assert a["metadata"]["other_track_segments"] == 1
    tr = fx.g2_truth(REC_LONG)
    np.testing.assert_allclose(of(converted, LONG1)["observation.state"][:, ARM0 + ARM1], tr["joints"][10:18], atol=1e-6)


def test_recording_without_key_frames_is_one_episode_with_the_collection_task(converted):
    _, _, _, by_source, _, _, _ = converted
    assert by_source[COPY]["task"] == fx.COLLECTION and by_source[COPY]["length"] == 8


def test_parts_are_placed_by_name_in_both_state_widths(converted):
    a, big = of(converted, LONG0), of(converted, BIG)
    tr = fx.g2_truth(REC_LONG)
    st, sm, ac, am = a["observation.state"], a["mask.state"], a["action"], a["mask.action"]
    np.testing.assert_allclose(st[:, ARM0 + ARM1], tr["joints"][:10], atol=1e-6)
    np.testing.assert_allclose(ac[:, ARM0 + ARM1], tr["action_joints"][:10], atol=1e-6)
    np.testing.assert_allclose(ac[:, BASE], tr["base"][:10], atol=1e-6)
    # state raw = -0.91 * closed (0 = open) -> closed ratio; command 0 = open .. 1 = closed
    np.testing.assert_allclose(st[:, [G0, G1]], tr["grip"][:10], atol=1e-6)
    np.testing.assert_allclose(ac[:, [G0, G1]], tr["action_grip"][:10], atol=1e-6)
    assert np.flatnonzero(sm.all(axis=0)).tolist() == MAPPED and (st[~sm] == 0).all() and (ac[~am] == 0).all()
    # the 162-wide shard (no base pose) has the same physics at other positions: same slot values
    np.testing.assert_allclose(big["observation.state"], st[:4], atol=1e-6)
    assert (a["instance_id"] == 10).all()


def test_double_size_cameras_are_resized_to_the_declared_size_with_a_warning(converted):
    _, ds, _, by_source, _, _, _ = converted
    assert tuple(ds.meta.features["observation.images.left_wrist_rgb"]["shape"][:2]) == (528, 640)
    assert tuple(ds.meta.features["observation.images.head_back_rgb"]["shape"][:2]) == (768, 960)
    warnings = " ".join(by_source[BIG]["warnings"])
    assert "frame size 1056x1280 differs from the dataset's 528x640 for view observation.images.left_wrist_rgb (declared size): resized" in warnings
    assert "frame size 1536x1920 differs from the dataset's 768x960" in warnings
    ep = ds.meta.episodes[by_source[BIG]["episode_index"]]
    item = ds[ep["dataset_from_index"] + 2]
    img = item["observation.images.left_wrist_rgb"].numpy()  # (3, 528, 640) float in [0, 1]
    want = np.array(default_color("observation.images.hand_left", list(fx.CAMERAS), 2, 2)) / 255.0
    assert img.shape == (3, 528, 640) and np.abs(img.reshape(3, -1).mean(1) - want).max() < 0.03


def test_action_recorded_as_a_copy_of_the_state_becomes_the_next_state(converted):
    _, _, sidecar, by_source, _, _, _ = converted
    a = of(converted, COPY)
    tr = fx.g2_truth(REC_COPY)
    np.testing.assert_allclose(a["action"][:-1, ARM0 + ARM1], tr["joints"][1:], atol=1e-6)
    assert not a["mask.action"][-1, ARM0 + ARM1].any() and a["mask.action"][:-1, ARM0 + ARM1].all()
    ep = by_source[COPY]
    copies = {c["entry"]: c for c in ep["checks"]["action_copies"]}
    assert set(copies) >= {"left_arm", "right_arm"} and copies["left_arm"]["policy"] == "next_state"
    assert any("action[left_arm] (action) is an exact copy of state[left_arm]" in w for w in ep["warnings"])
    assert "action_copies" not in by_source[LONG0].get("checks", {})


def test_gripper_scale_agreement_is_recorded_per_episode(converted):
    _, _, _, by_source, _, _, _ = converted
    agreement = by_source[LONG0]["checks"]["gripper_agreement"]
    assert set(agreement) == {"gripper_0", "gripper_1"} and agreement["gripper_0"]["max"] == 0.1
    assert 0 < agreement["gripper_0"]["median_abs_diff"] < 0.1 and agreement["gripper_0"]["frames"] == 10


def test_optional_view_missing_in_some_archives_quarantines_those_episodes(converted):
    r = converted[4]
    assert "task_3002/3_4/episode_000003" in r
    assert "no video or image feature 'observation.images.head_left_fisheye' for view observation.images.head_left_rgb" in r["task_3002/3_4/episode_000003"]
    assert "optional view, but other sources of this run have it" in r["task_3002/3_4/episode_000003"]
    assert "task_3002/5_5.tar.gz: unreadable archive" in r["task_3002/5_5/*"]


def test_optional_views_missing_everywhere_are_dropped_once(tmp_path, capsys):
    src = tmp_path / "src"
    fx.write_g2_archive(src, "task_9", "0_0", [fx.G2Recording(0, n_frames=5), fx.G2Recording(1, n_frames=4)], cameras=NO_FISHEYE)
    out = tmp_path / "out"
    assert convert_main(["agibot-g2", str(src), "--out", str(out), "--quiet"]) == 0
    info = json.loads((out / "meta" / "info.json").read_text())
    assert not any("head_left" in k or "head_back" in k for k in info["features"])
    assert "observation.images.left_wrist_rgb" in info["features"]
    err = capsys.readouterr().err
    assert err.count("is in none of the 2 episode(s): left out of the dataset") == 3  # one warning per dropped view, not per episode
    assert "optional view observation.images.head_back_rgb (camera head_back_fisheye" in err


def test_views_flag_selects_views(tmp_path):
    src = tmp_path / "src"
    fx.write_g2_archive(src, "task_9", "0_0", [fx.G2Recording(0, n_frames=4)], cameras=NO_FISHEYE)
    out = tmp_path / "out"
    assert convert_main(["agibot-g2", str(src), "--out", str(out), "--quiet", "--views", "head_rgb,left_wrist_rgb"]) == 0
    info = json.loads((out / "meta" / "info.json").read_text())
    assert sorted(k for k, v in info["features"].items() if v["dtype"] == "video") == ["observation.images.head_rgb", "observation.images.left_wrist_rgb"]
    assert convert_main(["agibot-g2", str(src), "--out", str(tmp_path / "x"), "--views", "head_depth"]) == 2
    assert not (tmp_path / "x").exists()


def test_archive_problems_are_found_before_reading_episodes(tmp_path):
    mapping = get_robot_mapping("agibot_g2")
    tree = fx.write_g2_archive(tmp_path, "task_1", "0_0", [fx.G2Recording(0, n_frames=3)], cameras=["observation.images.top_head"], pack=False)
    info_path = tree / "data" / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    info["fps"] = 15
    del info["features"]["observation.state"]["field_descriptions"]["state/joint/position"]
    info_path.write_text(json.dumps(info))
    arc = prepare_archive(tree, mapping)
    text = " ".join(arc.problems)
    assert "fps 15 but the mapping agibot_g2.yaml is 30 fps" in text
    assert "field_descriptions of observation.state have no sub-field 'state/joint/position' (required by state[left_arm])" in text
    assert "no video or image feature 'observation.images.hand_left' for view observation.images.left_wrist_rgb (camera hand_left); has: observation.images.top_head (required view)" in text
    arc.source.close()
    with pytest.raises(RhinoVLAError, match="no LeRobot v2.1 / v3.0 archive"):
        find_archives(tree / "data" / "meta")
    assert find_archives(tmp_path) == [tree / "data"]


def test_zero_episode_run_leaves_nothing_at_out(converted, tmp_path, capsys):
    src = converted[6]
    out = tmp_path / "z"
    # --episodes keeps only these indices; none of them in the archive -> nothing converted, exit 1
    assert convert_main(["agibot-g2", str(src / "task_3002"), "--out", str(out), "--episodes", "4", "--quiet"]) == 1
    err = capsys.readouterr().err
    assert not out.exists() and not (tmp_path / ".z.work").exists()
    report = json.loads((tmp_path / "z.quarantine.json").read_text())
    assert report["count"] == 2 and "quarantined 3_4/episode_000004" in err and "z.quarantine.json" in err
    # the next run is not refused by a leftover, and a successful one removes the old report
    assert convert_main(["agibot-g2", str(src / "task_3002"), "--out", str(out), "--episodes", "3", "--views", "head_rgb", "--quiet"]) == 0
    assert out.is_dir() and not (tmp_path / "z.quarantine.json").exists()


def test_command_line_exit_codes(converted, tmp_path, capsys):
    src = converted[6]
    assert convert_main(["agibot-g2", str(src), "--out", str(tmp_path / "x"), "--robot", "nope", "--quiet"]) == 2
    assert "unknown robot 'nope'" in capsys.readouterr().err and not (tmp_path / "x").exists()
    assert convert_main(["agibot-g2", "--out", str(tmp_path / "y")]) == 2
    rc = convert_main(["agibot-g2", str(src), "--out", str(tmp_path / "w"), "--workers", "2", "--quiet"])
    assert rc == 2 and not (tmp_path / "w").exists()
