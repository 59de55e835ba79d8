"""ROS bags -> LeRobot v3.0 slot contract: fixture bags round-trip through lerobot, the real test
bags, and one test per bad input pinning the quarantine reason."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from converters import rosbag
from converters.fixtures.readback import episode_arrays
from converters.fixtures.rosbag import (
    GRIPPER_OPEN_M,
    LOG_DELAY_NS,
    FixtureBag,
    camera_colour,
    command_truth,
    gripper_truth,
    joint_orders,
    joint_truth,
    seconds,
    topic_stamps,
    wrist_colour,
    write_bags,
    write_mapping,
)
from rhinovla_cli.convert import main as convert_main
from rhinovla_data.contract.errors import EpisodeError, SchemaError
from rhinovla_data.contract.schema import slot_space
from rhinovla_data.contract.sidecar import read_sidecar
from rhinovla_data.sources.frames import FrameSourceError
from rhinovla_data.check.validate import validate_dataset
from rhinovla_data.write.shards import RunOptions

S = slot_space()
ARM = [S.index(f"arm0_joint{j}") for j in range(3)]
G0 = S.index("gripper_0")
CONFIG = Path(__file__).resolve().parents[2] / "configs" / "rosbag" / "ros2_test_bag.yaml"
REQUIRED = ("/joint_states", "/arm_controller/command", "/camera/image_raw", "/wrist/image/compressed")
FPS, TOL_MS = 10, 50.0

GOOD = [
    FixtureBag("clean_mcap", storage="mcap", seed=11),
    FixtureBag("clean_sqlite3", storage="sqlite3", seed=12, camera_encoding="bgr8"),
    FixtureBag("camera_gap", storage="mcap", seed=13, camera_gap_s=(0.8, 1.2)),
    FixtureBag("no_gripper", storage="sqlite3", seed=14, gripper=False, camera_encoding="mono8"),
    FixtureBag("noetic", storage="ros1", seed=15),  # a ROS 1 .bag
]


def expected_alignment(bag: FixtureBag, fps: int = FPS, tol_ms: float = TOL_MS) -> dict:
    """Brute-force nearest alignment of the fixture's stamps, independent of rhinovla_data.sources.ros."""
    st = topic_stamps(bag)
    start = max(int(st[t].min()) for t in REQUIRED)
    end = min(int(st[t].max()) for t in REQUIRED)
    grid, k = [], 0
    while start + round(k * 1e9 / fps) <= end:
        grid.append(start + round(k * 1e9 / fps))
        k += 1
    pick = {t: [] for t in st}
    ok = {t: [] for t in st}
    kept = []
    for g in grid:
        near = {t: int(np.argmin(np.abs(s - g))) for t, s in st.items()}
        within = {t: abs(int(st[t][i]) - g) <= tol_ms * 1e6 for t, i in near.items()}
        if all(within[t] for t in REQUIRED):
            kept.append(g)
            for t in st:
                pick[t].append(near[t])
                ok[t].append(within[t])
    return {"grid": len(grid), "kept": kept, "pick": {t: np.array(v) for t, v in pick.items()},
            "ok": {t: np.array(v, bool) for t, v in ok.items()}, "stamps": st}


@pytest.fixture(scope="module")
def converted(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("rosbag")
    write_bags(tmp / "bags", GOOD)
    mapping = write_mapping(tmp / "fixture_arm.yaml")
    rows: list[dict] = []
    summary = rosbag.convert([tmp / "bags"], tmp / "out", mapping, options=RunOptions(progress=False), settings=rosbag.Settings(tolerance_ms=TOL_MS), episodes=rows)
    ds = LeRobotDataset("rhinovla/fixture_arm", root=tmp / "out", video_backend="pyav")
    sidecar = read_sidecar(tmp / "out", episodes=True)
    by_source = {e["source"]: e for e in sidecar["episodes"]}
    return summary, ds, by_source, rows, tmp



def test_every_fixture_bag_converts_and_validates(converted):
    summary, ds, by_source, rows, tmp = converted
    assert summary.episodes == len(GOOD) and not summary.quarantined
    assert sorted(by_source) == sorted(b.name for b in GOOD)
    report = validate_dataset(tmp / "out")
    assert report.ok, report.format()
    videos = sorted(k for k, v in ds.meta.features.items() if v["dtype"] == "video")
    assert videos == ["observation.images.third_person_rgb", "observation.images.wrist_rgb"]
    assert ds.meta.fps == FPS


@pytest.mark.parametrize("bag", GOOD, ids=lambda b: b.name)
def test_frames_kept_and_dropped_match_a_brute_force_alignment(converted, bag):
    _, ds, by_source, rows, _ = converted
    exp = expected_alignment(bag)
    ep = by_source[bag.name]
    md = ep["metadata"]
    assert (md["grid_frames"], md["kept_frames"], md["dropped_frames"]) == (exp["grid"], len(exp["kept"]), exp["grid"] - len(exp["kept"]))
    assert ep["length"] == len(exp["kept"]) == ds.meta.episodes[ep["episode_index"]]["length"]
    assert md["start_ns"] == exp["kept"][0]
    row = next(r for r in rows if r["source"] == bag.name)
    assert (row["grid"], row["kept"], row["dropped"], row["status"]) == (exp["grid"], len(exp["kept"]), md["dropped_frames"], "written")
    if bag.camera_gap_s:
        # 0.8-1.2 s without camera messages: the grid frames farther than 50 ms from one are dropped
        assert md["dropped_frames"] >= 2 and md["dropped_by_topic"] == {"/camera/image_raw": md["dropped_frames"]}
        assert any("dropped" in w and "/camera/image_raw" in w for w in ep["warnings"])
    else:
        assert md["dropped_frames"] == 0


@pytest.mark.parametrize("bag", GOOD, ids=lambda b: b.name)
def test_joints_by_name_commands_and_gripper_at_the_aligned_stamps(converted, bag):
    _, ds, by_source, _, _ = converted
    exp = expected_alignment(bag)
    st, pick, ok = exp["stamps"], exp["pick"], exp["ok"]
    a = episode_arrays(ds, by_source[bag.name]["episode_index"])
    state, smask, action, amask = a["observation.state"], a["mask.state"], a["action"], a["mask.action"]
    # the name order differs between messages: only a by-name mapping gets these values right
    assert len(set(joint_orders(bag, len(st["/joint_states"])))) > 1
    np.testing.assert_allclose(state[:, ARM], joint_truth(seconds(st["/joint_states"][pick["/joint_states"]])), atol=1e-6)
    np.testing.assert_allclose(action[:, ARM], command_truth(seconds(st["/arm_controller/command"][pick["/arm_controller/command"]])), atol=1e-6)
    assert smask[:, ARM].all() and amask[:, ARM].all()
    if bag.gripper:
        g_ok = ok["/gripper/width"]
        width = gripper_truth(seconds(st["/gripper/width"][pick["/gripper/width"]]))
        np.testing.assert_allclose(state[g_ok, G0], 1.0 - width[g_ok] / GRIPPER_OPEN_M, atol=1e-6)
        assert smask[:, G0].tolist() == g_ok.tolist()
    else:
        assert not smask[:, G0].any()  # optional topic absent: slot masked, episode kept
    others = [i for i in range(72) if i not in ARM + [G0]]
    assert not smask[:, others].any() and not amask[:, others].any()
    assert (state[~smask] == 0).all() and (action[~amask] == 0).all()
    assert (a["instance_id"] == 201).all()


@pytest.mark.parametrize("bag", [GOOD[0], GOOD[1], GOOD[3], GOOD[4]], ids=lambda b: b.name)
def test_decoded_images_are_the_aligned_messages(converted, bag):
    _, ds, by_source, _, _ = converted
    exp = expected_alignment(bag)
    st, pick = exp["stamps"], exp["pick"]
    full_cam = topic_stamps(FixtureBag(bag.name, seed=bag.seed))["/camera/image_raw"]
    ep = ds.meta.episodes[by_source[bag.name]["episode_index"]]
    for f in range(0, len(exp["kept"]), 3):
        item = ds[int(ep["dataset_from_index"]) + f]
        cam = item["observation.images.third_person_rgb"].numpy() * 255  # (3, H, W)
        wrist = item["observation.images.wrist_rgb"].numpy() * 255
        k = int(np.searchsorted(full_cam, st["/camera/image_raw"][pick["/camera/image_raw"][f]]))
        want = camera_colour(k)
        if bag.camera_encoding == "mono8":
            want = (want[0],) * 3
        assert cam.shape == (3, bag.height, bag.width)
        assert np.abs(cam.reshape(3, -1).mean(axis=1) - want).max() < 4.5, (f, k)  # neighbours differ by 9
        assert np.abs(wrist.reshape(3, -1).mean(axis=1) - wrist_colour(pick["/wrist/image/compressed"][f])).max() < 5.5


# -- real bags (../shared/data/real/ros2_bags) --------------------------------------------------


def _real_header_stamps(bag_dir: Path, topics: list[str]) -> dict[str, list[tuple[int, object]]]:
    from rosbags.highlevel import AnyReader

    out: dict[str, list] = {t: [] for t in topics}
    with AnyReader([bag_dir]) as r:
        for c, _, raw in r.messages(connections=[c for c in r.connections if c.topic in topics]):
            m = r.deserialize(raw, c.msgtype)
            out[c.topic].append((m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, m))
    return out


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_real_bags_align_on_header_stamps_and_read_joints_by_name(real_data, storage):
    bag_dir = real_data / "ros2_bags" / f"test_bag_{storage}"
    mapping = rosbag.load_mapping(CONFIG)
    ep = rosbag.load_episode(rosbag.BagRef(bag_dir), mapping)
    topics = ["/test/sensor_msgs/joint_state", "/test/sensor_msgs/image", "/test/sensor_msgs/compressed_image"]
    msgs = _real_header_stamps(bag_dir, topics)
    # 2 messages per topic, header stamps ~60 ms apart: 2 frames at 30 fps (log times are 9.4 s apart)
    span = min(max(s for s, _ in msgs[t]) for t in topics) - max(min(s for s, _ in msgs[t]) for t in topics)
    assert 1 <= ep.n_frames == int(span * 30 // 10**9) + 1 <= 3
    assert ep.metadata["dropped_frames"] == 0 and ep.metadata["grid_frames"] == ep.n_frames
    js = msgs["/test/sensor_msgs/joint_state"]
    grid = ep.metadata["start_ns"] + np.round(np.arange(ep.n_frames) * 1e9 / 30).astype(np.int64)
    for f, g in enumerate(grid):
        _, m = min(js, key=lambda x: abs(x[0] - g))
        by_name = dict(zip(m.name, m.position, strict=True))
        np.testing.assert_allclose(ep.arrays.state[f, ARM], [by_name["joint1"], by_name["joint2"], by_name["joint3"]], atol=1e-7)
    assert ep.arrays.state_mask[:, ARM].all() and not ep.arrays.action_mask.any()
    assert ep.task == f"test_bag_{storage}"
    # the camera payloads are placeholders: a 30-byte "480x640 rgb8" image and a 10-byte "jpeg"
    with pytest.raises(FrameSourceError, match="image data truncated: 480x640 rgb8 with step 1920 needs 921600 bytes, message has 30"):
        ep.views[0].source.probe()


def test_real_bags_are_quarantined_for_their_placeholder_images(real_data, tmp_path):
    rows: list[dict] = []
    summary = rosbag.convert([real_data / "ros2_bags"], tmp_path / "out", CONFIG, options=RunOptions(progress=False), episodes=rows)
    assert summary.episodes == 0 and len(summary.quarantined) == 2
    assert [(r["source"], r["grid"], r["kept"], r["dropped"], r["status"]) for r in rows] == [
        ("test_bag_mcap", None, None, None, "quarantined"),  # counts are reported for written bags only
        ("test_bag_sqlite3", None, None, None, "quarantined"),
    ]
    for q in summary.quarantined:
        text = " ".join(q.reasons)
        assert f"bag {q.episode}: topic /test/sensor_msgs/image message 0" in text
        assert "image data truncated: 480x640 rgb8 with step 1920 needs 921600 bytes, message has 30" in text
        assert f"bag {q.episode}: topic /test/sensor_msgs/compressed_image message 0" in text
        assert "compressed image ('jpeg', 10 bytes) fails to decode" in text
    # nothing converted: OUT_DIR is not created, the quarantine report is written beside it
    assert not (tmp_path / "out").exists()
    quarantine = json.loads(Path(summary.quarantine_file).read_text())
    assert quarantine["count"] == 2


# -- bad input --------------------------------------------------------------------------------

BAD = {
    "missing_joints": FixtureBag("missing_joints", seed=31, drop_topics=("/joint_states",)),
    "missing_camera": FixtureBag("missing_camera", seed=32, drop_topics=("/camera/image_raw",)),
    "corrupt_jpeg": FixtureBag("corrupt_jpeg", seed=33, corrupt_jpeg_at=4),
}


@pytest.fixture(scope="module")
def bad_result(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("rosbag_bad")
    paths = write_bags(tmp / "bags", [FixtureBag("good", seed=30)] + list(BAD.values()))
    mapping = write_mapping(tmp / "fixture_arm.yaml")
    summary = rosbag.convert(paths, tmp / "out", mapping, options=RunOptions(progress=False))
    quarantine = json.loads((tmp / "out" / "meta" / "quarantine.json").read_text())
    reasons = {q["episode"]: " ".join(q["reasons"]) for q in quarantine["episodes"]}
    return summary, reasons, quarantine, tmp


def test_good_bag_converts_and_every_bad_one_is_quarantined(bad_result):
    summary, reasons, quarantine, tmp = bad_result
    assert summary.episodes == 1 and sorted(reasons) == sorted(BAD)
    assert all(q["file"].endswith(q["episode"]) for q in quarantine["episodes"])
    assert validate_dataset(tmp / "out").ok


def test_missing_required_topic(bad_result):
    r = bad_result[1]["missing_joints"]
    assert "bag missing_joints: state[arm]: no topic for field /joint_states/position in the bag" in r
    assert "(rule: a required entry's topic must be recorded; bag topics: /arm_controller/command, /camera/image_raw" in r


def test_missing_view_topic(bad_result):
    r = bad_result[1]["missing_camera"]
    assert "bag missing_camera: view observation.images.third_person_rgb (camera /camera/image_raw): topic /camera/image_raw is not in the bag" in r
    assert "rule: every mapped view's topic must be recorded" in r


def test_corrupt_jpeg(bad_result):
    r = bad_result[1]["corrupt_jpeg"]
    assert "bag corrupt_jpeg: topic /wrist/image/compressed message 4 (stamp " in r
    assert "compressed image ('jpeg', 10 bytes) fails to decode: a JPEG whose header is cut short or damaged (10 bytes)" in r


@pytest.fixture(scope="module")
def one_bag(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("rosbag_one")
    return write_bags(tmp, [FixtureBag("one", seed=40)])[0], tmp


def test_unknown_mapping_key_is_the_loaders_error(one_bag):
    bag, tmp = one_bag
    bad = write_mapping(tmp / "bad.yaml", fps_target=30)
    with pytest.raises(SchemaError, match=r"fps_target: unknown key \(known: robot, description, instance_id, converter"):
        rosbag.convert([bag], tmp / "never", bad, options=RunOptions(progress=False))
    assert not (tmp / "never").exists()


def test_mapping_of_another_converter_is_refused(one_bag):
    bag, tmp = one_bag
    other = write_mapping(tmp / "other.yaml", converter="agibot")
    with pytest.raises(Exception, match="mapping is for converter 'agibot'"):
        rosbag.convert([bag], tmp / "never", other, options=RunOptions(progress=False))


def test_positional_columns_on_a_shuffled_joint_state_are_refused(one_bag):
    bag, tmp = one_bag
    state = [{"name": "arm", "sources": [{"field": "/joint_states/position", "index": [0, 1, 2]}],
              "slots": ["arm0_joint0", "arm0_joint1", "arm0_joint2"], "unit": "rad"}]
    m = rosbag.load_mapping(write_mapping(tmp / "positional.yaml", state=state))
    with pytest.raises(EpisodeError) as err:
        rosbag.load_episode(rosbag.BagRef(bag), m)
    assert "state[arm]: field /joint_states/position selects columns by position but the joint name order changes" in str(err.value)


def test_unknown_message_field_lists_the_fields(one_bag):
    bag, tmp = one_bag
    state = [{"name": "arm", "sources": [{"field": "/joint_states/positions", "names": ["shoulder", "elbow", "wrist"]}],
              "slots": ["arm0_joint0", "arm0_joint1", "arm0_joint2"], "unit": "rad"}]
    m = rosbag.load_mapping(write_mapping(tmp / "typo.yaml", state=state))
    with pytest.raises(EpisodeError) as err:
        rosbag.load_episode(rosbag.BagRef(bag), m)
    assert ("field /joint_states/positions: the message (sensor_msgs/msg/JointState) has no field 'positions' "
            "(fields: header, name, position, velocity, effort)") in str(err.value)


def test_header_stamps_are_used_unless_log_time_is_asked_for(one_bag):
    bag, tmp = one_bag
    m = rosbag.load_mapping(write_mapping(tmp / "stamps.yaml"))
    st = topic_stamps(FixtureBag("one", seed=40))
    header = rosbag.load_episode(rosbag.BagRef(bag), m)
    logged = rosbag.load_episode(rosbag.BagRef(bag), m, rosbag.Settings(stamps="log"))
    # the command topic has no header (log time either way); the others are logged 7 ms after their stamp
    assert header.metadata["start_ns"] == max(int(st[t][0]) for t in REQUIRED)
    delay = {"/arm_controller/command": 0}
    assert logged.metadata["start_ns"] == max(int(st[t][0]) + delay.get(t, LOG_DELAY_NS) for t in REQUIRED)
    assert logged.metadata["stamps"] == "log"


def test_cli_prints_kept_and_dropped_frames(one_bag, tmp_path, capsys):
    bag, tmp = one_bag
    mapping = write_mapping(tmp / "cli.yaml")
    rc = convert_main(["rosbag", str(bag), "--mapping", str(mapping), "--out", str(tmp_path / "out"), "--quiet",
                       "--fps", "5", "--align", "hold", "--tolerance-ms", "120", "--task", "pick the cube"])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "| bag " in out and "| grid frames | kept | dropped | status" in out and "| one " in out and "VALID" in out
    ds = LeRobotDataset("rhinovla/fixture_arm", root=tmp_path / "out", video_backend="pyav")
    assert ds.meta.fps == 5 and ds.meta.tasks.index.tolist() == ["pick the cube"]


def test_cli_reports_a_mapping_error_with_exit_2(one_bag, tmp_path, capsys):
    bag, tmp = one_bag
    bad = write_mapping(tmp / "cli_bad.yaml", align="hold")
    rc = convert_main(["rosbag", str(bag), "--mapping", str(bad), "--out", str(tmp_path / "out")])
    assert rc == 2 and "align: unknown key (known: robot" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_demo_converts(tmp_path, capsys):
    rc = convert_main(["rosbag", "--demo", "--out", str(tmp_path / "demo"), "--quiet"])
    out = capsys.readouterr().out
    assert rc == 0 and "demo_corrupt_jpeg" in out and "quarantined" in out


def test_two_workers_keep_the_fps_override(one_bag, tmp_path):
    bag, tmp = one_bag
    mapping = write_mapping(tmp / "cli_workers.yaml")
    rc = convert_main(["rosbag", str(bag), str(bag), "--mapping", str(mapping), "--out", str(tmp_path / "out"), "--workers", "2", "--fps", "5", "--quiet"])
    assert rc == 0
    info = json.loads((tmp_path / "out" / "meta" / "info.json").read_text())
    assert info["fps"] == 5  # the override reached the worker processes


def test_real_bags_convert_and_validate_with_the_joint_only_example_mapping(real_data, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from rhinovla_data.check.validate import validate_dataset

    config = Path(CONFIG).with_name("ros2_test_bag_joints.yaml")
    rows: list[dict] = []
    summary = rosbag.convert([real_data / "ros2_bags"], tmp_path / "out", config, options=RunOptions(progress=False), episodes=rows)
    assert summary.episodes == 2 and not summary.quarantined
    assert [(r["source"], r["grid"], r["kept"], r["dropped"], r["status"]) for r in rows] == [
        ("test_bag_mcap", 2, 2, 0, "written"),
        ("test_bag_sqlite3", 2, 2, 0, "written"),
    ]
    report = validate_dataset(tmp_path / "out")
    assert report.ok, report.format()
    ds = LeRobotDataset("rhinovla/ros2", root=tmp_path / "out", video_backend="pyav")
    np.testing.assert_allclose(np.asarray(ds.hf_dataset["observation.state"])[:, :3], [[0.1, 0.2, 0.3]] * 4, atol=1e-6)
