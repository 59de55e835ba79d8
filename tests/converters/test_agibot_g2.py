"""AgiBot World 2026 (G2) archives -> LeRobot v3.0 slot contract: layouts, grippers, tar.gz, quarantine."""

from __future__ import annotations

import json

import numpy as np
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from converters.fixtures.lerobot import G2_CAMERAS, G2Episode, default_color, g2_truth, write_g2_archive
from rhinovla_cli.convert import main as convert_main
from rhinovla_data.contract.errors import RhinoVLAError
from rhinovla_data.contract.mapping import get_robot_mapping
from rhinovla_data.contract.schema import slot_space
from rhinovla_data.tools.validate import validate_dataset
from rhinovla_data.write.lerobot_ingest import find_archives, prepare_archive

S = slot_space()
ARM0 = [S.index(f"arm0_joint{j}") for j in range(7)]
ARM1 = [S.index(f"arm1_joint{j}") for j in range(7)]
G0, G1 = S.index("gripper_0"), S.index("gripper_1")
HEAD = [S.index(n) for n in ("head_roll", "head_pitch", "head_yaw")]  # D48-D50
TORSO_PITCH, TORSO_LIFT = S.index("torso_pitch"), S.index("torso_lift")  # D51, D52
WAIST = [S.index(n) for n in ("waist_roll", "waist_pitch", "waist_yaw")]  # D55-D57
ALL_G2 = sorted(ARM0 + ARM1 + [G0, G1] + HEAD + [TORSO_PITCH, TORSO_LIFT] + WAIST)

SEED = 100
# archive name -> (episodes, writer knobs); every layout differs, the physics of SEED is the same.
ARCHIVES = {
    "g2_a": (
        [G2Episode(0, seed=SEED), G2Episode(1, seed=101, gripper_state="inverted"), G2Episode(2, seed=102, corrupt_video="observation.images.hand_left_color")],
        {},
    ),
    "g2_b": (
        [G2Episode(0, seed=SEED)],
        {
            "order": ("head", "right_effector", "waist", "left_arm", "left_effector", "right_arm"),
            "action_order": ("waist", "left_effector", "right_arm", "head", "right_effector", "left_arm"),
            "fd_style": "list",
            "names_in": "features_motors",
        },
    ),
    "g2_c": (  # packed as g2_c.tar.gz
        [G2Episode(5, seed=SEED)],
        {
            "order": ("right_arm", "left_arm", "head", "waist", "right_effector", "left_effector"),
            "fd_style": "dict_start_end",
            "fd_place": "top_level",
            "names_in": "field_descriptions",
            "pack": True,
        },
    ),
    "g2_nonames": ([G2Episode(0, seed=SEED)], {"names_in": "none", "order": ("left_effector", "right_effector", "left_arm", "right_arm", "head", "waist")}),
    "g2_bad": ([G2Episode(0, seed=SEED)], {"drop_subfields": (("observation.state", "left_arm"),)}),
}
WRITTEN = ["g2_a/episode_000000", "g2_a/episode_000001", "g2_b/episode_000000", "g2_c/episode_000005", "g2_nonames/episode_000000"]


@pytest.fixture(scope="module")
def converted(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("g2")
    src = tmp / "archives"
    for name, (eps, knobs) in ARCHIVES.items():
        write_g2_archive(src, name, eps, **knobs)
    (src / "g2_broken.tar.gz").write_bytes(b"\x1f\x8b not really gzip")
    out = tmp / "out"
    rc = convert_main(["agibot-g2", str(src), "--out", str(out), "--quiet"])
    ds = LeRobotDataset("rhinovla/agibot_g2_test", root=out, video_backend="pyav")
    sidecar = json.loads((out / "meta" / "rhinovla.json").read_text())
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


def test_archives_convert_into_one_valid_dataset(converted):
    rc, ds, sidecar, by_source, reasons, out, src = converted
    assert rc == 0
    assert sorted(by_source) == WRITTEN and ds.num_episodes == 5 and ds.num_frames == 5 * 12
    assert sorted(reasons) == ["g2_a/episode_000002", "g2_bad/episode_000000", "g2_broken/*"]
    report = validate_dataset(out)
    assert report.ok, report.format()
    assert sidecar["robot"] == "agibot_g2" and sidecar["instance_id"] == 10
    videos = sorted(k for k, v in ds.meta.features.items() if v["dtype"] == "video")
    assert videos == sorted(f"observation.images.{v}_rgb" for v in ("head", "left_wrist", "right_wrist", "back_left", "back_right"))
    assert by_source["g2_a/episode_000000"]["task"] == "Pick up the bottle and place it on the tray"


def test_different_sub_field_orders_give_identical_slot_values(converted):
    a = of(converted, "g2_a/episode_000000")
    for other in ("g2_b/episode_000000", "g2_c/episode_000005"):
        b = of(converted, other)
        for k in a:
            np.testing.assert_array_equal(a[k], b[k], err_msg=f"{other} {k}")


def test_slots_are_placed_by_sub_field_and_joint_name(converted):
    a = of(converted, "g2_a/episode_000000")
    tr = g2_truth(G2Episode(0, seed=SEED))
    st, sm, ac, am = a["observation.state"], a["mask.state"], a["action"], a["mask.action"]
    np.testing.assert_allclose(st[:, ARM0], tr["left_arm"], atol=1e-6)
    np.testing.assert_allclose(st[:, ARM1], tr["right_arm"], atol=1e-6)
    # raw head is (yaw, pitch, roll): placed by name into roll D48, pitch D49, yaw D50
    np.testing.assert_allclose(st[:, HEAD], tr["head"][:, [2, 1, 0]], atol=1e-6)
    # raw waist is (lift, torso_pitch, roll, pitch, yaw) -> D52, D51, D55, D56, D57
    np.testing.assert_allclose(st[:, [TORSO_LIFT, TORSO_PITCH] + WAIST], tr["waist"], atol=1e-6)
    np.testing.assert_allclose(ac[:, ARM0 + ARM1], np.concatenate([tr["action_left_arm"], tr["action_right_arm"]], 1), atol=1e-6)
    np.testing.assert_allclose(ac[:, HEAD], tr["action_head"][:, [2, 1, 0]], atol=1e-6)
    assert np.flatnonzero(sm.all(axis=0)).tolist() == ALL_G2 and np.flatnonzero(sm.any(axis=0)).tolist() == ALL_G2
    assert np.flatnonzero(am.all(axis=0)).tolist() == ALL_G2
    assert (st[~sm] == 0).all() and (ac[~am] == 0).all()
    assert (a["instance_id"] == 10).all()


def test_gripper_state_in_minus_091_to_0_becomes_a_closed_ratio(converted):
    a = of(converted, "g2_a/episode_000000")
    tr = g2_truth(G2Episode(0, seed=SEED))
    # state raw = -0.91 * closed (0 = open): closed_ratio with open 0.0, closed -0.91
    np.testing.assert_allclose(a["observation.state"][:, [G0, G1]], tr["gripper_closed"], atol=1e-6)
    np.testing.assert_allclose(a["action"][:, [G0, G1]], tr["action_gripper_closed"], atol=1e-6)
    assert a["mask.state"][:, [G0, G1]].all() and a["mask.action"][:, [G0, G1]].all()


def test_inverted_state_gripper_is_masked_never_inverted(converted):
    _, _, _, by_source, _, _, _ = converted
    a = of(converted, "g2_a/episode_000001")
    tr = g2_truth(G2Episode(1, seed=101))
    assert not a["mask.state"][:, [G0, G1]].any() and (a["observation.state"][:, [G0, G1]] == 0).all()
    np.testing.assert_allclose(a["action"][:, [G0, G1]], tr["action_gripper_closed"], atol=1e-6)
    warnings = " ".join(by_source["g2_a/episode_000001"]["warnings"])
    assert "gripper_0" in warnings and "gripper_1" in warnings and "disagrees in polarity" in warnings


def test_tar_gz_archive_converts(converted):
    _, _, _, by_source, _, _, src = converted
    assert (src / "g2_c.tar.gz").is_file() and not (src / "g2_c").exists()
    meta = by_source["g2_c/episode_000005"]["metadata"]
    assert meta["archive"].endswith("g2_c.tar.gz") and meta["episode_index"] == 5 and meta["robot_type"] == "g2a"


def test_videos_follow_the_view_map(converted):
    _, ds, _, by_source, _, _, _ = converted
    ep = ds.meta.episodes[by_source["g2_c/episode_000005"]["episode_index"]]
    item = ds[ep["dataset_from_index"] + 3]
    for role, cam in (("head", "head_color"), ("left_wrist", "hand_left_color"), ("back_right", "back_right_fisheye_color")):
        img = item[f"observation.images.{role}_rgb"].numpy()  # (C, H, W) float in [0, 1]
        want = np.array(default_color(f"observation.images.{cam}", G2_CAMERAS, 5, 3)) / 255.0
        assert np.abs(img.reshape(3, -1).mean(1) - want).max() < 0.03, (role, img.reshape(3, -1).mean(1), want)


def test_unnamed_head_and_waist_joints_stay_masked(converted):
    _, _, _, by_source, _, _, _ = converted
    a, ref = of(converted, "g2_nonames/episode_000000"), of(converted, "g2_a/episode_000000")
    mapped = ARM0 + ARM1 + [G0, G1]
    assert np.flatnonzero(a["mask.state"].any(axis=0)).tolist() == sorted(mapped)
    assert np.flatnonzero(a["mask.action"].any(axis=0)).tolist() == sorted(mapped)
    np.testing.assert_array_equal(a["observation.state"][:, mapped], ref["observation.state"][:, mapped])
    warnings = " ".join(by_source["g2_nonames/episode_000000"]["warnings"])
    assert "observation.state[head] has no column names (needed: head_roll)" in warnings
    assert "state[torso_lift] not mapped, slot(s) torso_lift masked" in warnings


def test_missing_field_descriptions_entry_quarantines_the_archive(converted):
    reasons = converted[4]
    r = reasons["g2_bad/episode_000000"]
    assert "g2_bad/meta/info.json: field_descriptions of observation.state have no sub-field 'left_arm' (required by state[left_arm])" in r


def test_unreadable_archive_is_quarantined_as_a_whole(converted):
    assert "g2_broken.tar.gz: unreadable archive" in converted[4]["g2_broken/*"]


def test_corrupt_mp4_is_quarantined(converted):
    r = converted[4]["g2_a/episode_000002"]
    assert "videos/chunk-000/observation.images.hand_left_color/episode_000002.mp4: corrupt or unreadable video" in r


def test_archive_problems_are_found_before_reading_episodes(tmp_path):
    mapping = get_robot_mapping("agibot_g2")
    root = write_g2_archive(tmp_path, "g2_one_cam", [G2Episode(0, n_frames=3)], cameras=G2_CAMERAS[:1])
    info = json.loads((root / "meta/info.json").read_text())
    info["fps"] = 15
    (root / "meta/info.json").write_text(json.dumps(info))
    arc = prepare_archive(root, mapping)
    text = " ".join(arc.problems)
    assert "fps 15 but the mapping agibot_g2.yaml is 30 fps" in text
    assert "no video feature 'observation.images.hand_left_color' for view observation.images.left_wrist_rgb" in text
    arc.source.close()
    with pytest.raises(RhinoVLAError, match="no LeRobot v2.1 archive"):
        find_archives(tmp_path / "g2_one_cam" / "meta")
    assert find_archives(root) == [root]


def test_command_line_exit_codes(converted, tmp_path, capsys):
    src = converted[6]
    # unknown robot: usage/schema error before anything is written
    assert convert_main(["agibot-g2", str(src), "--out", str(tmp_path / "x"), "--robot", "nope", "--quiet"]) == 2
    assert "unknown robot 'nope'" in capsys.readouterr().err and not (tmp_path / "x").exists()
    assert convert_main(["agibot-g2", "--out", str(tmp_path / "y")]) == 2
    # sharded options (where the CLI has them) are refused, not silently ignored
    try:
        rc = convert_main(["agibot-g2", str(src), "--out", str(tmp_path / "w"), "--workers", "2", "--quiet"])
    except SystemExit as err:  # a CLI without --workers: argparse usage error
        rc = err.code
    assert rc == 2 and not (tmp_path / "w").exists()
    # --episodes keeps only those indices; none of them in the archive -> nothing converted, exit 1
    assert convert_main(["agibot-g2", str(src / "g2_c.tar.gz"), "--out", str(tmp_path / "z"), "--episodes", "7", "--quiet"]) == 1
    assert not (tmp_path / "z" / "data").exists()
