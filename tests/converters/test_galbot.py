"""Galbot G1 from every public form, by name: protobuf MCAP recordings, the galbot-mcap2lerobot
23-D export, RoboCOIN 21-D and 38-D releases (fixtures in those layouts: converters/fixtures/galbot.py);
a release in no known layout is refused naming the expected and the found names."""

from __future__ import annotations

import dataclasses
import json
import logging

import numpy as np
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from converters import galbot, rosbag
from converters.fixtures import galbot as fx
from converters.fixtures.galbot import FPS, T0_NS, GalbotEpisode, colour, truth
from rhinovla_cli.convert import main as convert_main
from rhinovla_data.contract.errors import EpisodeError
from rhinovla_data.contract.mapping import get_robot_mapping
from rhinovla_data.contract.sidecar import read_sidecar
from rhinovla_data.check.validate import validate_dataset
from rhinovla_data.write.shards import RunOptions

OPTS = RunOptions(progress=False)
L, R, G0, G1 = slice(0, 7), slice(7, 14), 14, 15


def dataset(root):
    return LeRobotDataset("rhinovla/galbot", root=root, video_backend="pyav")


def episode(root, source: str) -> tuple[LeRobotDataset, dict, dict[str, np.ndarray]]:
    """(dataset, episode meta, its per-frame arrays) of the episode converted from `source`."""
    side = read_sidecar(root, episodes=True)
    e = next(e for e in side["episodes"] if e["source"] == source)
    ds = dataset(root)
    ep = ds.meta.episodes[e["episode_index"]]
    rows = ds.hf_dataset.select(range(ep["dataset_from_index"], ep["dataset_to_index"]))
    return ds, {**e, **ep}, {k: np.asarray(rows[k]) for k in ("observation.state", "mask.state", "action", "mask.action")}


def nearest(t: np.ndarray, hz: float, every: int = 1) -> np.ndarray:
    """Times of the messages of a `hz / every` stream starting at 0 nearest to t (ties: the earlier)."""
    period = every / hz
    return np.ceil(t / period - 0.5) * period


# -- protobuf MCAP ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def mcap_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("galbot_mcap")
    eps = [GalbotEpisode(0), GalbotEpisode(1, n_frames=9)]
    for e in eps:
        fx.write_mcap(tmp / "mcap", e)
    return galbot.convert(tmp / "mcap", tmp / "out", options=OPTS), tmp / "out", eps


def test_protobuf_mcap_slots_from_the_sensor_and_target_topics(mcap_run):
    summary, out, eps = mcap_run
    assert summary.episodes == 2 and not summary.quarantined
    assert validate_dataset(out).ok
    for e in eps:
        ds, ep, a = episode(out, f"galbot_{e.index}")
        t = np.arange(e.n_frames + 1) / FPS  # the head camera's frames (n + 1 messages) are the grid
        assert ep["metadata"]["start_ns"] == T0_NS  # header stamps, not the log times 5 ms later
        s, c = truth(e, nearest(t, fx.SENSOR_HZ)), truth(e, nearest(t, fx.TARGET_HZ))
        g = truth(e, nearest(t, fx.TARGET_HZ, every=5))  # gripper targets: every 5th target message
        np.testing.assert_allclose(a["observation.state"][:, L], s["left"], atol=1e-6)  # joint_sensor_map/left_arm by name
        np.testing.assert_allclose(a["observation.state"][:, R], s["right"], atol=1e-6)
        np.testing.assert_allclose(a["observation.state"][:, G0], 1 - s["left_grip"] / 100, atol=1e-6)  # raw/1000 m, 0.1 m open
        np.testing.assert_allclose(a["action"][:, L], c["left_cmd"], atol=1e-6)  # target_group_trajectory_map, joint_names
        np.testing.assert_allclose(a["action"][:, R], c["right_cmd"], atol=1e-6)
        np.testing.assert_allclose(a["action"][:, G1], 1 - g["right_grip_cmd"] / 100, atol=1e-6)
        assert a["mask.state"].all(axis=0).tolist() == [i < 16 for i in range(72)]  # head, leg, chassis masked
        assert a["mask.action"].all(axis=0).tolist() == [i < 16 for i in range(72)]
    ds, ep, _ = episode(out, "galbot_0")
    item = ds[ep["dataset_from_index"] + 4]
    for view, cam in (("head_rgb", 0), ("left_wrist_rgb", 2), ("right_wrist_rgb", 3)):  # head = the left eye
        np.testing.assert_allclose((item[f"observation.images.{view}"].mean(dim=(1, 2)) * 255).numpy(), colour(cam, 4, 0), atol=6)


@pytest.fixture(scope="module")
def no_target_run(tmp_path_factory):
    """MCAP files without singorix/wbcs/target and without the left arm camera."""
    tmp = tmp_path_factory.mktemp("galbot_nt")
    cams = tuple(c for c in fx.CAMERA_TOPICS if c != "/left_arm_camera/color/image_raw")
    eps = [GalbotEpisode(2), GalbotEpisode(3)]
    for e in eps:
        fx.write_mcap(tmp / "mcap", e, target=False, cameras=cams)
    logger = logging.getLogger("rhinovla_data.write.shards")
    records: list[logging.LogRecord] = []
    handler = logging.Handler()
    handler.emit = records.append
    logger.addHandler(handler)
    try:
        summary = galbot.convert(tmp / "mcap", tmp / "out", options=OPTS)
    finally:
        logger.removeHandler(handler)
    return summary, tmp / "out", eps, [r.getMessage() for r in records]


def test_without_a_target_topic_the_action_is_the_next_state(no_target_run):
    summary, out, eps, _ = no_target_run
    assert summary.episodes == 2 and not summary.quarantined
    _, ep, a = episode(out, "galbot_2")
    st, am = a["observation.state"], a["mask.action"]
    np.testing.assert_allclose(a["action"][:-1, :16], st[1:, :16], atol=1e-7)  # action[t] = state[t+1], grippers too
    assert am[:-1, :16].all() and not am[-1].any()  # the last frame has no next state: masked, not repeated
    assert any("action[left_arm]: not recorded" in w and "derived from the next state" in w for w in ep["warnings"])


def test_an_optional_camera_missing_everywhere_is_dropped_with_a_warning(no_target_run):
    summary, out, _, logged = no_target_run
    assert summary.dropped_views == ["observation.images.left_wrist_rgb"]
    info = json.loads((out / "meta" / "info.json").read_text())
    assert sorted(k for k in info["features"] if k.startswith("observation.images.")) == [
        "observation.images.head_rgb", "observation.images.right_wrist_rgb"]
    assert any("optional view observation.images.left_wrist_rgb" in m and "/left_arm_camera/color/image_raw" in m for m in logged)


def test_fin_and_sync_files_of_one_recording_convert_once(tmp_path):
    for name in ("rec_a.FIN", "rec_a.SYNC", "rec_b.FIN"):
        fx.write_mcap(tmp_path, GalbotEpisode(0, n_frames=2), name=name)
    assert [r.source_id for r in galbot.discover(tmp_path)] == ["rec_a.SYNC", "rec_b.FIN"]


def test_a_missing_sensor_group_quarantines_naming_the_field(tmp_path):
    m = get_robot_mapping("galbot_g1")
    path = fx.write_mcap(tmp_path, GalbotEpisode(0, n_frames=3))
    arm = m.entry("state", "left_arm")
    typo = dataclasses.replace(arm.sources[0], field=arm.sources[0].field.replace("/left_arm/", "/left_arms/"))
    m = dataclasses.replace(m, state=tuple(dataclasses.replace(e, sources=(typo,)) if e is arm else e for e in m.state))
    with pytest.raises(EpisodeError) as err:
        rosbag.load_episode(rosbag.BagRef(path), m)
    n = len(np.arange(0, 3 / FPS + 0.05, 1 / fx.SENSOR_HZ))
    assert err.value.file == str(path)
    assert (f"bag galbot_0: field singorix/wbcs/sensor/joint_sensor_map/left_arms/position: none of the {n} message(s) of topic "
            "singorix/wbcs/sensor carries it (rule: a required field must be recorded)") in str(err.value)


# -- LeRobot releases, by name -----------------------------------------------------------------


@pytest.fixture(scope="module")
def releases(tmp_path_factory):
    """The 23-D export (AV1) in its own run; RoboCOIN 21-D and 38-D (H.264) with two refused releases in
    another (one dataset needs identical video streams to stream-copy them)."""
    tmp = tmp_path_factory.mktemp("galbot_lerobot")
    eps = {"a_g23": GalbotEpisode(0), "b_rc21": GalbotEpisode(0, seed=4), "c_rc38": GalbotEpisode(0, seed=5, n_frames=10)}
    fx.write_galbot_lerobot(tmp / "export" / "a_g23", [eps["a_g23"]])
    src = tmp / "src"
    fx.write_robocoin(src / "b_rc21", [eps["b_rc21"]])
    fx.write_robocoin(src / "c_rc38", [eps["c_rc38"]], variant="38")
    fx.write_galbot_lerobot(src / "d_g25", [GalbotEpisode(1)], extra_columns=2)  # 25-D: no known layout
    fx.write_galbot_lerobot(src / "e_unnamed", [GalbotEpisode(2)], names=None)  # 23 columns without names
    export = galbot.convert(tmp / "export", tmp / "out_export", options=OPTS)
    summary = galbot.convert(src, tmp / "out", options=OPTS)
    outs = {"a_g23": tmp / "out_export", "b_rc21": tmp / "out", "c_rc38": tmp / "out"}
    return summary, outs, eps, export


def test_known_layouts_convert_and_refused_ones_are_quarantined(releases):
    summary, outs, _, export = releases
    assert export.episodes == 1 and export.frames == 12 and not export.quarantined
    assert summary.episodes == 2 and summary.frames == 12 + 10  # one bad release never stops the run
    assert sorted(q.episode for q in summary.quarantined) == ["d_g25/episode_000001", "e_unnamed/episode_000002"]
    assert validate_dataset(outs["a_g23"]).ok and validate_dataset(outs["b_rc21"]).ok


def test_the_23d_export_reads_every_joint_by_name(releases):
    _, outs, eps, _ = releases
    tr = truth(eps["a_g23"])
    _, _, a = episode(outs["a_g23"], "a_g23/episode_000000")
    st = a["observation.state"]
    # leg 5 | head 2 come first in this layout: the 21-D positions would read leg_joint1.. as arm joints
    np.testing.assert_allclose(st[:, L], tr["left"], atol=1e-6)
    np.testing.assert_allclose(st[:, R], tr["right"], atol=1e-6)
    np.testing.assert_allclose(st[:, G0], 1 - tr["left_grip"] / 100, atol=1e-6)  # left_gripper_joint1 = raw / 1000 m
    np.testing.assert_allclose(st[:, G1], 1 - tr["right_grip"] / 100, atol=1e-6)
    np.testing.assert_allclose(a["action"][:-1, :16], st[1:, :16], atol=1e-6)  # the export's action is the next state
    assert a["mask.state"].all(axis=0).tolist() == [i < 16 for i in range(72)]


@pytest.mark.parametrize("source", ["b_rc21", "c_rc38"])
def test_robocoin_21d_and_38d_read_joints_and_open_scale_by_name(releases, source):
    _, outs, eps, _ = releases
    tr = truth(eps[source])
    ds, ep, a = episode(outs[source], f"{source}/episode_000000")
    st, ac = a["observation.state"], a["action"]
    np.testing.assert_allclose(st[:, L], tr["left"], atol=1e-6)
    np.testing.assert_allclose(st[:, R], tr["right"], atol=1e-6)
    np.testing.assert_allclose(st[:, G0], 1 - tr["left_grip"] / 100, atol=1e-6)  # gripper_open_scale_state: closed = 1 - scale
    np.testing.assert_allclose(ac[:, L], tr["left_cmd"], atol=1e-6)
    np.testing.assert_allclose(ac[:, R], tr["right_cmd"], atol=1e-6)
    np.testing.assert_allclose(ac[:, G1], 1 - tr["right_grip_cmd"] / 100, atol=1e-6)
    assert a["mask.state"].all(axis=0).tolist() == a["mask.action"].all(axis=0).tolist() == [i < 16 for i in range(72)]
    item = ds[ep["dataset_from_index"] + 2]  # cam_front_head_rgb (21-D) / cam_left_head_rgb (38-D) -> head
    np.testing.assert_allclose((item["observation.images.head_rgb"].mean(dim=(1, 2)) * 255).numpy(), colour(0, 2, 0), atol=6)


def test_a_release_in_no_known_layout_names_expected_and_found(releases):
    summary = releases[0]
    reasons = {q.episode: " ".join(q.reasons) for q in summary.quarantined}
    r = reasons["d_g25/episode_000001"]
    assert "d_g25/meta/info.json: observation.state (25-D) has names leg_joint1, leg_joint2," in r
    assert "right_gripper_joint1, extra_0, extra_1: matches no known Galbot G1 layout" in r
    assert ("expected one of: galbot-mcap2lerobot export (23-D: leg_joint1, leg_joint2, leg_joint3, leg_joint4, leg_joint5, "
            "head_joint1, head_joint2, left_arm_joint1,") in r
    assert "RoboCOIN 21-D (21-D: torso_joint_1_rad, torso_joint_2_rad, torso_joint_3_rad, head_joint_1_rad" in r
    assert "closest is galbot-mcap2lerobot export: unexpected extra_0, extra_1; width 25, expected 23" in r
    u = reasons["e_unnamed/episode_000002"]
    assert "e_unnamed/meta/info.json: observation.state has 23 columns and no column names" in u
    assert "rule: Galbot LeRobot releases are read by column name, in a known layout only" in u


def test_cli_demo_mcap(tmp_path, capsys):
    rc = convert_main(["galbot", "--demo", "mcap", "--out", str(tmp_path / "demo"), "--quiet"])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "VALID" in out
