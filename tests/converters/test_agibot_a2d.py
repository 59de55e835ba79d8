"""AgiBot A2D in-house recordings (and Beta trees without depth) through `rhinovla-convert agibot`.

Fixture layout and its sources: converters/fixtures/agibot.py (A2D section): <job>/<SN>/<episode>/
aligned_joints.h5 (whole arrays, or one group per frame) + data_info.json (Chinese task_name,
english_task_name, action_config with english_action_text) + meta_info.json + parameters/camera/,
cameras as episode-level mp4s or camera/<frame>/*.jpg|png; the real quirks: a 1-D
action/robot/velocity, action/joint/position == state, action indices starting after frame 0.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from converters import agibot
from converters.fixtures import agibot as fx
from rhinovla_cli.convert import main as convert_main
from rhinovla_data.contract.schema import slot_space
from rhinovla_data.contract.sidecar import read_sidecar
from rhinovla_data.check.validate import validate_dataset

S = slot_space()
ARMS = [S.index(f"arm{a}_joint{j}") for a in (0, 1) for j in range(7)]
G0, G1 = S.index("gripper_0"), S.index("gripper_1")
BASE = [S.index("base_vx"), S.index("base_yaw_rate")]

A = fx.A2DEpisode(12052353)  # mp4 cameras, whole arrays, action = copy of state
B = fx.A2DEpisode(12052354, h5_layout="frames")  # same physics layout, one HDF5 group per frame
C = fx.A2DEpisode(12052360, sn="A2D0015AB00062", action_copy=False, english_task_name=None)  # Chinese only


@pytest.fixture(scope="module")
def a2d(tmp_path_factory):
    root = tmp_path_factory.mktemp("a2d") / "jobs"
    for ep in (A, B, C):
        fx.write_a2d_episode(root, ep)
    out = root.parent / "out"
    rc = convert_main(["agibot", str(root), "--out", str(out), "--quiet"])
    side = read_sidecar(out, episodes=True)
    ds = LeRobotDataset("rhinovla/a2d", root=out, video_backend="pyav")
    return rc, out, {e["source"]: e for e in side["episodes"]}, ds, root


def rows(ds, index: int) -> dict[str, np.ndarray]:
    ep = ds.meta.episodes[index]
    r = ds.hf_dataset.select(range(ep["dataset_from_index"], ep["dataset_to_index"]))
    return {k: np.asarray(r[k]) for k in ("observation.state", "mask.state", "action", "mask.action")}


def test_a2d_tree_is_detected_and_converts(a2d):
    rc, out, eps, _, _ = a2d
    assert rc == 0 and validate_dataset(out).ok
    assert sorted(eps) == sorted([A.source_id, B.source_id, C.source_id])
    assert eps[A.source_id]["metadata"]["layout"] == "a2d" and eps[A.source_id]["metadata"]["sn_code"] == A.sn


@pytest.mark.parametrize("level", ["job", "sn", "episode"])
def test_any_level_of_the_tree_is_a_raw_root(a2d, level):
    root = a2d[4]
    job = root / str(A.job_id)
    where = {"job": job, "sn": job / A.sn, "episode": job / A.sn / str(A.episode_id)}[level]
    refs, errors = agibot.discover(where)
    assert not errors and {r.episode_id for r in refs} >= {str(A.episode_id)}
    if level == "episode":
        assert [r.source_id for r in refs] == [str(A.episode_id)]


def test_english_texts_are_preferred_and_originals_kept(a2d):
    _, _, eps, _, _ = a2d
    a = eps[A.source_id]
    assert a["task"] == "Sort the apple into the storage box"
    assert a["metadata"]["original_texts"] == {"task_name": "将苹果放入收纳盒", "init_scene_text": "桌面上有一个苹果和一个收纳盒"}
    assert [(s["text"], s["original_text"]) for s in a["subtasks"]] == [("Pick up the apple", "抓取苹果"), ("Place it into the storage box", "放入收纳盒")]
    c = eps[C.source_id]  # no english_task_name: the original text is the task
    assert c["task"] == "将苹果放入收纳盒. 桌面上有一个苹果和一个收纳盒" and "original_texts" not in c["metadata"]


def test_optional_1d_velocity_is_masked_with_a_warning_not_quarantined(a2d):
    _, _, eps, ds, _ = a2d
    r = rows(ds, eps[A.source_id]["episode_index"])
    assert not r["mask.action"][:, BASE].any()
    w = " ".join(eps[A.source_id]["warnings"])
    assert "action[base_velocity] (optional): field action/robot/velocity: shape (30, 1) has 1 columns" in w


def test_index_field_masks_frames_before_the_first_command_with_one_row_per_frame(a2d):
    _, _, eps, ds, _ = a2d
    for ep in (A, C):  # A: the action is a copy (derived from the next state); C: recorded commands
        r = rows(ds, eps[ep.source_id]["episode_index"])
        assert not r["mask.action"][: ep.index_from][:, ARMS + [G0, G1]].any(), ep.source_id
        assert r["mask.action"][ep.index_from : -1][:, ARMS + [G0, G1]].all(), ep.source_id
    tr = fx.a2d_truth(C)
    np.testing.assert_allclose(rows(ds, eps[C.source_id]["episode_index"])["action"][C.index_from :, ARMS], tr["action_joints"][C.index_from :], atol=1e-6)


def test_action_copy_of_the_state_is_detected_and_replaced_by_the_next_state(a2d):
    _, _, eps, ds, _ = a2d
    r = rows(ds, eps[A.source_id]["episode_index"])
    np.testing.assert_allclose(r["action"][A.index_from : -1, ARMS], r["observation.state"][A.index_from + 1 :, ARMS], atol=1e-7)
    assert not r["mask.action"][-1, ARMS].any()
    copies = eps[A.source_id]["checks"]["action_copies"]
    assert {c["entry"] for c in copies} == {"left_arm", "right_arm"} and all(c["policy"] == "next_state" for c in copies)
    assert "action_copies" not in eps[C.source_id].get("checks", {})


def test_gripper_scale_disagreement_is_measured_and_warned(a2d):
    _, _, eps, _, _ = a2d
    g = eps[A.source_id]["checks"]["gripper_agreement"]["gripper_0"]
    # state raw 35..120 read as 0..120 mm: closed ratio 0.29 + 0.71 * closed vs the command's closed
    assert g["median_abs_diff"] > 0.1 and g["max"] == 0.1 and g["frames"] == A.n_frames - A.index_from
    assert any("differ by a median closed ratio of" in w and "agreement_max" in w for w in eps[A.source_id]["warnings"])


def test_frame_group_hdf5_gives_the_same_slots_as_whole_arrays(a2d):
    _, _, eps, ds, _ = a2d
    a, b = rows(ds, eps[A.source_id]["episode_index"]), rows(ds, eps[B.source_id]["episode_index"])
    tr_a, tr_b = fx.a2d_truth(A), fx.a2d_truth(B)
    np.testing.assert_allclose(a["observation.state"][:, ARMS], tr_a["joints"], atol=1e-6)
    np.testing.assert_allclose(b["observation.state"][:, ARMS], tr_b["joints"], atol=1e-6)
    np.testing.assert_array_equal(a["mask.state"], b["mask.state"])
    assert eps[B.source_id]["metadata"]["h5_layout"] == "frame_groups"


def test_per_frame_images_and_depth_pngs(tmp_path):
    ep = fx.A2DEpisode(777, n_frames=6, cameras="jpg", index_from=2, subtasks=((0, 6, "抓取", "Grasp", "Pick"),))
    fx.write_a2d_episode(tmp_path / "raw", ep)
    out = tmp_path / "out"
    assert convert_main(["agibot", str(tmp_path / "raw"), "--out", str(out), "--quiet"]) == 0
    ds = LeRobotDataset("rhinovla/a2d_jpg", root=out, video_backend="pyav")
    item = ds[3]
    rgb = item["observation.images.head_rgb"].numpy().reshape(3, -1).mean(1) * 255
    assert np.abs(rgb - np.array(fx.expected_rgb(777, "head_color", 3))).max() < 4
    assert "observation.images.head_depth" in ds.meta.features


def test_beta_tree_without_depth_converts_without_the_depth_view(tmp_path, capsys):
    eps = [fx.small_episode(648700, depth=False), fx.small_episode(648701, depth=False)]
    raw = fx.write_raw_tree(tmp_path / "raw", eps)
    out = tmp_path / "out"
    assert convert_main(["agibot", str(raw), "--out", str(out), "--quiet"]) == 0
    info = json.loads((out / "meta" / "info.json").read_text())
    assert "observation.images.head_depth" not in info["features"] and "observation.images.head_rgb" in info["features"]
    assert capsys.readouterr().err.count("optional view observation.images.head_depth") == 1
    # depth present in only some episodes: those without it are quarantined with the reason
    raw2 = fx.write_raw_tree(tmp_path / "raw2", [fx.small_episode(648702), fx.small_episode(648703, depth=False)])
    assert convert_main(["agibot", str(raw2), "--out", str(tmp_path / "out2"), "--quiet"]) == 0
    q = json.loads((tmp_path / "out2" / "meta" / "quarantine.json").read_text())["episodes"]
    assert [e["episode"] for e in q] == ["task_327/episode_648703"]
    assert "view observation.images.head_depth (camera head_depth): optional view missing in this episode" in q[0]["reasons"][0]


def test_beta_english_fields_are_preferred_when_present(tmp_path):
    raw = fx.write_raw_tree(tmp_path / "raw", [fx.small_episode(648710, depth=False)])
    path = raw / "task_info" / "task_327.json"
    doc = json.loads(path.read_text())
    doc[0]["english_task_name"] = "Pick the snack"
    doc[0]["label_info"]["action_config"][0]["english_action_text"] = "Grasp it"
    path.write_text(json.dumps(doc))
    refs, _ = agibot.discover(raw)
    from rhinovla_data.contract.mapping import get_robot_mapping

    ep = agibot.load_episode(raw, refs[0], get_robot_mapping("agibot_g1"))
    assert ep.task == "Pick the snack" and ep.subtasks[0].text == "Grasp it"
    assert ep.subtasks[0].original_text == "Grasp the snack on the shelf"
    assert ep.metadata["original_texts"]["task_name"] == "Pick up the snack and put it in the basket"


def test_not_an_agibot_tree_names_both_layouts(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert convert_main(["agibot", str(tmp_path / "empty"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "task_info/ and proprio_stats/ of AgiBot World Beta" in err and "aligned_joints.h5" in err


def test_episode_of_another_size_cannot_join_a_stream_copied_view(tmp_path):
    """Without a declared size the dataset's size is its first episode's; an episode of another
    size must be re-encoded, which a stream-copied view cannot take: quarantined, naming the fix
    (a declared `size:` always encodes and resizes, see test_agibot_g2)."""
    eps = [fx.small_episode(648720, depth=False), fx.small_episode(648721, depth=False, height=96, width=128)]
    raw = fx.write_raw_tree(tmp_path / "raw", eps)
    out = tmp_path / "out"
    assert convert_main(["agibot", str(raw), "--out", str(out), "--quiet"]) == 0
    q = json.loads((out / "meta" / "quarantine.json").read_text())["episodes"]
    assert [e["episode"] for e in q] == ["task_327/episode_648721"]
    assert "holds stream-copied video" in q[0]["reasons"][0] and "declare `size:`" in q[0]["reasons"][0]
    # with --reencode every view is encoded: the second episode is resized, not quarantined
    out2 = tmp_path / "out2"
    assert convert_main(["agibot", str(raw), "--out", str(out2), "--quiet", "--reencode", "--shard-size", "1"]) == 0
    side = read_sidecar(out2, episodes=True)
    assert len(side["episodes"]) == 2 and validate_dataset(out2).ok
    assert any("frame size 96x128 differs from the dataset's 48x64" in w for w in side["episodes"][1]["warnings"])


def test_episodes_recording_a_view_as_mp4_and_as_images_all_convert(tmp_path):
    for ep in (fx.A2DEpisode(801, n_frames=8, index_from=2, subtasks=()), fx.A2DEpisode(802, n_frames=8, index_from=2, cameras="jpg", depth=False, subtasks=())):
        fx.write_a2d_episode(tmp_path / "raw", ep)
    out = tmp_path / "out"
    assert convert_main(["agibot", str(tmp_path / "raw"), "--out", str(out), "--quiet"]) == 0
    side = read_sidecar(out, episodes=True)
    assert len(side["episodes"]) == 2 and validate_dataset(out).ok
    info = json.loads((out / "meta" / "info.json").read_text())
    assert not (info["features"]["observation.images.head_rgb"].get("info") or {}).get("rhinovla.stream_copied")


@pytest.mark.parametrize("n_frames, past, layout", [(30, 17, "arrays"), (12, 3, "frames"), (45, 1, "arrays")])
def test_an_index_running_past_frame_aligned_rows_is_not_used(tmp_path, n_frames, past, layout):
    """Issue 26 §4 on the A2D layout: action/*/index with one strictly increasing entry per frame
    whose values run past the frames (real file: 554 rows, 0..570). Every episode was quarantined
    with a misleading "must be strictly increasing within [0, 554)"; now the rows are used row by
    row and a warning says the index was not used."""
    ep = fx.A2DEpisode(900 + past, n_frames=n_frames, index_past=past, h5_layout=layout, action_copy=False, subtasks=())
    idx = fx.a2d_index(ep)
    assert len(idx) == n_frames and idx[-1] == n_frames - 1 + past and (np.diff(idx) > 0).all()
    fx.write_a2d_episode(tmp_path / "raw", ep)
    out = tmp_path / "out"
    assert convert_main(["agibot", str(tmp_path / "raw"), "--out", str(out), "--quiet"]) == 0
    assert validate_dataset(out).ok
    side = read_sidecar(out, episodes=True)
    (e,) = side["episodes"]
    warned = [w for w in e["warnings"] if "run past the episode's" in w]
    assert any(f"action/joint/index: {n_frames} frame indices 0..{n_frames - 1 + past}" in w and "index is not used" in w for w in warned), e["warnings"]
    ds = LeRobotDataset("rhinovla/a2d_past", root=out, video_backend="pyav")
    r = rows(ds, 0)
    tr = fx.a2d_truth(ep)
    assert r["mask.action"][:, ARMS].all()  # no prefix masked: the index placed nothing
    np.testing.assert_allclose(r["action"][:, ARMS], tr["action_joints"], atol=1e-6)
