"""AgiBot World Beta -> LeRobot v3.0 slot contract: round trips read back with lerobot itself."""

from __future__ import annotations

import re

import numpy as np
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from converters.agibot import compose_task
from converters.agibot import convert as convert_tree
from converters.fixtures.agibot import GRIPPER_MM, expected_depth_mm, expected_rgb, sparse_index, truth, write_raw_tree
from converters.fixtures.agibot import small_episode as small
from converters.fixtures.readback import episode_arrays
from rhinovla_data.contract.errors import RhinoVLAError
from rhinovla_data.contract.schema import slot_space
from rhinovla_data.contract.sidecar import read_sidecar
from rhinovla_data.check.validate import validate_dataset
from rhinovla_data.write.shards import RunOptions

S = slot_space()
ARM0 = [S.index(f"arm0_joint{j}") for j in range(7)]
ARM1 = [S.index(f"arm1_joint{j}") for j in range(7)]
G0, G1 = S.index("gripper_0"), S.index("gripper_1")
HEAD_ROLL, HEAD_PITCH, HEAD_YAW = S.index("head_roll"), S.index("head_pitch"), S.index("head_yaw")
TORSO_PITCH, TORSO_LIFT = S.index("torso_pitch"), S.index("torso_lift")
VX, VY, WZ = S.index("base_vx"), S.index("base_vy"), S.index("base_yaw_rate")

CLEAN = small(1001)
SPLIT = small(1002, effector="gripper_split")
SPARSE = small(1003, sparse_actions=True)
EMPTY_HEAD = small(1004, empty_datasets=("action/head/position", "action/head/index"))
INVERTED = small(1005, gripper_state="inverted")
GOOD = [CLEAN, SPLIT, SPARSE, EMPTY_HEAD, INVERTED]


@pytest.fixture(scope="module")
def converted(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("agibot")
    raw = write_raw_tree(tmp / "raw", GOOD)
    summary = convert_tree(raw, tmp / "out")
    ds = LeRobotDataset("rhinovla/agibot_test", root=tmp / "out", video_backend="pyav")
    sidecar = read_sidecar(tmp / "out", episodes=True)
    by_source = {e["source"]: e["episode_index"] for e in sidecar["episodes"]}
    return summary, ds, sidecar, by_source, tmp / "out"



def test_every_good_episode_is_written_and_the_output_validates(converted):
    summary, ds, sidecar, by_source, out = converted
    assert summary.episodes == len(GOOD) and not summary.quarantined
    assert ds.num_episodes == len(GOOD) and ds.num_frames == sum(e.n_frames for e in GOOD)
    report = validate_dataset(out)
    assert report.ok, report.format()


def test_feature_names_are_the_contract(converted):
    _, ds, _, _, _ = converted
    f = ds.meta.features
    assert f["observation.state"]["dtype"] == "float32" and tuple(f["observation.state"]["shape"]) == (72,)
    assert f["action"]["dtype"] == "float32" and tuple(f["action"]["shape"]) == (72,)
    assert f["mask.state"]["dtype"] == "bool" and f["mask.action"]["dtype"] == "bool"
    assert f["instance_id"]["dtype"] == "int64"
    videos = sorted(k for k, v in f.items() if v["dtype"] == "video")
    assert videos == [
        "observation.images.head_depth",
        "observation.images.head_rgb",
        "observation.images.left_wrist_rgb",
        "observation.images.right_wrist_rgb",
    ]
    assert f["observation.state"]["names"][14] == "gripper_0"


def test_slots_are_placed_semantically_with_units(converted):
    _, ds, sidecar, by_source, _ = converted
    a = episode_arrays(ds, by_source["task_327/episode_1001"])
    tr = truth(CLEAN)
    st, sm, ac, am = a["observation.state"], a["mask.state"], a["action"], a["mask.action"]
    np.testing.assert_allclose(st[:, ARM0], tr["joints"][:, :7], atol=1e-6)
    np.testing.assert_allclose(st[:, ARM1], tr["joints"][:, 7:], atol=1e-6)
    # mm -> closed ratio with the declared 0 mm = open, 120 mm = closed
    np.testing.assert_allclose(st[:, [G0, G1]], tr["gripper_closed"], atol=1e-6)
    # raw head is (yaw, pitch): yaw -> D50, pitch -> D49, roll D48 stays masked
    np.testing.assert_allclose(st[:, HEAD_YAW], tr["head"][:, 0], atol=1e-6)
    np.testing.assert_allclose(st[:, HEAD_PITCH], tr["head"][:, 1], atol=1e-6)
    assert not sm[:, HEAD_ROLL].any() and not am[:, HEAD_ROLL].any()
    np.testing.assert_allclose(st[:, [TORSO_PITCH, TORSO_LIFT]], tr["waist"], atol=1e-6)
    np.testing.assert_allclose(ac[:, ARM0 + ARM1], tr["action_joints"], atol=1e-6)
    np.testing.assert_allclose(ac[:, [G0, G1]], tr["action_gripper"], atol=1e-6)
    # base command (vx, yaw rate) -> D58 / D60; vy masked; base state is a pose, so masked
    np.testing.assert_allclose(ac[:, [VX, WZ]], tr["base_cmd"], atol=1e-6)
    assert not am[:, VY].any() and not sm[:, [VX, VY, WZ]].any()
    expected_state = sorted(ARM0 + ARM1 + [G0, G1, HEAD_PITCH, HEAD_YAW, TORSO_PITCH, TORSO_LIFT])
    assert np.flatnonzero(sm.all(axis=0)).tolist() == expected_state
    assert np.flatnonzero(am.all(axis=0)).tolist() == sorted(expected_state + [VX, WZ])
    # masked slots hold exactly zero; instance id routes the agibot_g1 adapter
    assert (st[~sm] == 0).all() and (ac[~am] == 0).all()
    assert (a["instance_id"] == 0).all()


def test_split_effector_layout_fills_the_same_gripper_slots(converted):
    _, ds, _, by_source, _ = converted
    a = episode_arrays(ds, by_source["task_327/episode_1002"])
    tr = truth(SPLIT)
    np.testing.assert_allclose(a["observation.state"][:, [G0, G1]], tr["gripper_closed"], atol=1e-6)
    np.testing.assert_allclose(a["action"][:, [G0, G1]], tr["action_gripper"], atol=1e-6)
    assert a["mask.state"][:, [G0, G1]].all()


def test_sparse_actions_hold_the_last_command_and_mask_frames_before_the_first(converted):
    _, ds, _, by_source, _ = converted
    a = episode_arrays(ds, by_source["task_327/episode_1003"])
    idx = sparse_index(SPARSE.n_frames)
    tr = truth(SPARSE)
    held = np.searchsorted(idx, np.arange(SPARSE.n_frames), side="right") - 1
    valid = held >= 0
    assert a["mask.action"][:, ARM0].all(axis=1).tolist() == valid.tolist()
    np.testing.assert_allclose(a["action"][valid][:, ARM0], tr["action_joints"][idx[held[valid]], :7], atol=1e-6)
    assert (a["action"][~valid] == 0).all()
    assert a["mask.state"][:, ARM0].all()  # state is dense


def test_an_empty_action_dataset_leaves_its_slots_masked(converted):
    _, ds, _, by_source, _ = converted
    a = episode_arrays(ds, by_source["task_327/episode_1004"])
    assert not a["mask.action"][:, [HEAD_PITCH, HEAD_YAW]].any()
    assert a["mask.state"][:, [HEAD_PITCH, HEAD_YAW]].all()  # state head is present


def test_gripper_polarity_disagreement_masks_the_state_slot_with_a_warning(converted):
    _, ds, sidecar, by_source, _ = converted
    i = by_source["task_327/episode_1005"]
    a = episode_arrays(ds, i)
    assert not a["mask.state"][:, [G0, G1]].any()
    assert (a["observation.state"][:, [G0, G1]] == 0).all()
    assert a["mask.action"][:, [G0, G1]].all()  # the command stream is kept
    warnings = sidecar["episodes"][i]["warnings"]
    assert any("gripper_0" in w and "disagrees in polarity" in w and "masked" in w for w in warnings), warnings
    assert any("gripper_1" in w for w in warnings)
    # the agreeing episodes carry no polarity warning
    assert not any("polarity" in w for w in sidecar["episodes"][by_source["task_327/episode_1001"]]["warnings"])


def test_task_text_and_subtask_annotations(converted):
    _, ds, sidecar, by_source, _ = converted
    i = by_source["task_327/episode_1001"]
    want = "Pick up the snack and put it in the basket. The robot stands in front of a supermarket shelf."
    assert ds[ds.meta.episodes[i]["dataset_from_index"]]["task"] == want
    assert sidecar["episodes"][i]["subtasks"] == [
        {"start_frame": 0, "end_frame": 6, "text": "Grasp the snack on the shelf", "skill": "Pick"},
        {"start_frame": 6, "end_frame": 12, "text": "Place the snack into the basket", "skill": "Place"},
    ]
    assert compose_task("Fold the towel.", "") == "Fold the towel."


def test_video_frame_counts_and_decoded_content_per_view(converted):
    _, ds, _, by_source, _ = converted
    i = by_source["task_327/episode_1002"]
    ep = ds.meta.episodes[i]
    assert ep["length"] == SPLIT.n_frames
    cams = {"head_rgb": "head_color", "left_wrist_rgb": "hand_left_color", "right_wrist_rgb": "hand_right_color"}
    for frame in (0, 5, SPLIT.n_frames - 1):
        item = ds[ep["dataset_from_index"] + frame]
        for view, cam in cams.items():
            img = item[f"observation.images.{view}"]  # (3, H, W) float in [0, 1]
            assert tuple(img.shape) == (3, SPLIT.height, SPLIT.width)
            rgb = (img.mean(dim=(1, 2)) * 255).numpy()
            np.testing.assert_allclose(rgb, expected_rgb(SPLIT, cam, frame), atol=6, err_msg=f"{view} frame {frame}")
        depth = item["observation.images.head_depth"]  # (1, H, W) millimetres
        assert abs(float(depth.mean()) - expected_depth_mm(SPLIT, frame)) <= 0.01 * expected_depth_mm(SPLIT, frame)


def test_sidecar_records_the_view_map_mapping_and_masked_stats(converted):
    _, ds, sidecar, _, _ = converted
    assert sidecar["robot"] == "agibot_g1" and sidecar["instance_id"] == 0
    assert sidecar["slot_schema_version"] == S.version
    assert sidecar["view_map"]["observation.images.left_wrist_rgb"] == {
        "camera": "hand_left_color", "source": "videos/hand_left_color.mp4", "role": "left_wrist", "modality": "rgb",
    }
    assert sidecar["mapping"]["file"] == "agibot_g1.yaml"
    stats = sidecar["norm_stats"]["0"]
    assert stats["state"]["mean"][HEAD_ROLL] is None and stats["state"]["count"][HEAD_ROLL] == 0
    # gripper state stats exclude the masked (inverted) episode's frames
    n_grip = sum(e.n_frames for e in GOOD if e is not INVERTED)
    assert stats["state"]["count"][G0] == n_grip
    all_grip = np.concatenate([truth(e)["gripper_closed"][:, 0] for e in GOOD if e is not INVERTED])
    assert stats["state"]["mean"][G0] == pytest.approx(all_grip.mean(), abs=1e-6)


def test_dexterous_hands_fill_the_declared_hand_slots(tmp_path):
    ep = small(2001, effector="dexhand")
    raw = write_raw_tree(tmp_path / "raw", [ep])
    summary = convert_tree(raw, tmp_path / "out", robot="agibot_g1_dexhand")
    assert summary.episodes == 1, summary.quarantined
    ds = LeRobotDataset("rhinovla/dex", root=tmp_path / "out", video_backend="pyav")
    a = episode_arrays(ds, 0)
    tr = truth(ep)["hand"]
    order = ["little_mcp", "ring_mcp", "middle_mcp", "index_mcp", "thumb_mcp", "thumb_opp"]
    for h in (0, 1):
        cols = [S.index(f"hand{h}_{n}") for n in order]
        np.testing.assert_allclose(a["observation.state"][:, cols], tr[:, 6 * h : 6 * h + 6], atol=1e-6)
    active = set(np.flatnonzero(a["mask.state"].all(axis=0)))
    assert not active & {G0, G1}  # no grippers on this robot
    assert not active & {S.index("hand0_index_pip"), S.index("hand0_thumb_abd")}  # coupled / absent joints
    assert (a["instance_id"] == 1).all()
    assert validate_dataset(tmp_path / "out").ok


def test_refuses_to_write_over_an_existing_output(tmp_path):
    raw = write_raw_tree(tmp_path / "raw", [small(3001)])
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "keep.txt").write_text("precious")
    with pytest.raises(RhinoVLAError, match="refusing to write over it"):
        convert_tree(raw, tmp_path / "out")
    assert (tmp_path / "out" / "keep.txt").read_text() == "precious"
    # issue 17 item 10: --overwrite replaces a dataset only, never a folder of other files
    with pytest.raises(RhinoVLAError, match="not a LeRobot dataset .* --overwrite replaces only a dataset"):
        convert_tree(raw, tmp_path / "out", options=RunOptions(overwrite=True))
    assert (tmp_path / "out" / "keep.txt").read_text() == "precious"
    (tmp_path / "out" / "keep.txt").unlink()
    convert_tree(raw, tmp_path / "out", options=RunOptions(overwrite=True))  # an empty folder may be written over
    summary = convert_tree(raw, tmp_path / "out", options=RunOptions(overwrite=True))  # and a dataset replaced
    assert summary.episodes == 1
    assert not list(tmp_path.glob(".out.*"))  # no partial or old directories left behind


def test_the_fixture_gripper_stroke_is_the_one_the_mapping_declares():
    from rhinovla_data.contract.mapping import get_robot_mapping

    entry = get_robot_mapping("agibot_g1").entry("state", "left_gripper")
    assert entry.conversion == {"kind": "closed_ratio", "open": 0.0, "closed": GRIPPER_MM}


def test_tasks_and_episodes_select_what_is_converted(tmp_path):
    raw = write_raw_tree(tmp_path / "raw", [small(6001), small(6002), small(6003, task_id=351)])
    summary = convert_tree(raw, tmp_path / "a", options=RunOptions(progress=False), tasks=["327"], episodes=["6002"])
    side = read_sidecar(tmp_path / "a", episodes=True)
    assert summary.episodes == 1 and [e["source"] for e in side["episodes"]] == ["task_327/episode_6002"]
    with pytest.raises(RhinoVLAError, match=re.escape("--tasks 999: not in the source (it holds 327, 351)")):
        convert_tree(raw, tmp_path / "b", tasks=["999"])
    # issue 17 item 5: an unknown id is refused while planning, before anything is written
    with pytest.raises(RhinoVLAError, match=re.escape("--episodes 6004: not in the source (it holds 6001, 6002, 6003)")):
        convert_tree(raw, tmp_path / "b", episodes=["6001", "6004"])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "raw"]
