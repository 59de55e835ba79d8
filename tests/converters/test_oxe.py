"""Open X-Embodiment RLDS shards (no TensorFlow) and LeRobot ports -> the LeRobot v3.0 slot contract."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from converters.fixtures import oxe as fx
from converters.fixtures.readback import episode_arrays
from converters.oxe import DATASETS, ROBOTS, convert, dataset_mapping, lerobot_field
from rhinovla_cli.convert import main as cli_main
from rhinovla_data.contract.errors import RhinoVLAError
from rhinovla_data.contract.mapping import robot_mappings
from rhinovla_data.contract.schema import slot_space
from rhinovla_data.contract.sidecar import read_sidecar
from rhinovla_data.contract.units import apply_conversion
from rhinovla_data.sources.tfrecord import read_rlds_episodes
from rhinovla_data.check.validate import validate_dataset
from rhinovla_data.sources.tfrecord.scan import scan_shard
from rhinovla_data.write.shards import RunOptions

S = slot_space()
ARM0 = [S.index(f"arm0_joint{j}") for j in range(7)]
G0 = S.index("gripper_0")
REAL = Path(__file__).resolve().parents[3] / "shared" / "data" / "real"
BRIDGE = REAL / "rlds_bridge" / "1.0.0"


def read_back(out: Path):
    ds = LeRobotDataset("rhinovla/oxe_test", root=out, video_backend="pyav")
    sidecar = read_sidecar(out, episodes=True)
    return ds, sidecar



def expected_slots(mapping, kind: str, values: dict[str, np.ndarray], n: int) -> tuple[np.ndarray, np.ndarray]:
    """Slot values / mask the mapping should give, computed from the fixture's raw values."""
    vals, mask = np.zeros((n, 72)), np.zeros((n, 72), bool)
    for e in getattr(mapping, kind):
        src = next(s for s in e.sources if s.field.removeprefix("steps/") in values)
        raw = values[src.field.removeprefix("steps/")].reshape(n, -1)[:, list(src.index)]
        conv = apply_conversion(e.conversion, raw)
        if e.units[0] != "rad":
            conv = np.clip(conv, 0, 1)
        vals[:, list(e.slot_indices)] = conv
        mask[:, list(e.slot_indices)] = True
    return vals, mask


# -- the mappings ----------------------------------------------------------------------------


def test_every_oxe_mapping_loads_and_matches_its_fixture_layout():
    robots = robot_mappings()
    shipped = {r for r, m in robots.items() if m.converter == "oxe"}
    assert shipped == set(ROBOTS) and len(DATASETS) >= 15
    ids = [robots[r].instance_id for r in ROBOTS]
    assert len(set(ids)) == len(ids) and min(ids) >= 100
    for name in DATASETS:
        m = dataset_mapping(name)
        assert m.robot == f"oxe_{name}" and m.converter == "oxe" and m.views
        lay = fx.LAYOUTS[name]
        for e in m.state + m.action:
            for s in e.sources:
                key = s.field.removeprefix("steps/")
                assert key in lay.steps, f"{name}: {s.field} not in the fixture layout"
                width = int(np.prod(lay.steps[key].shape or (1,)))
                assert max(s.index) < width, f"{name}: {s.field}{list(s.index)} outside width {width}"
        for v in m.views:
            assert lay.steps[v.source.removeprefix("steps/")].kind == "image", f"{name}: view {v.source}"
        # the mapping's gripper conventions agree with the fixture's declared raw conventions
        g = fx.gripper_closed(fx.OxeEpisode(n_steps=9))
        for e in m.state + m.action:
            if e.slots != ("gripper_0",):
                continue
            for s in e.sources:
                kind = lay.grippers[(s.field.removeprefix("steps/"), s.index[0])]
                got = apply_conversion(e.conversion, fx.gripper_raw(kind, g)[:, None])[:, 0]
                np.testing.assert_allclose(got, fx.gripper_truth(kind, g), atol=1e-9, err_msg=f"{name}: {s.field}")
    # joint slices from SPEC section 4
    assert dataset_mapping("stanford_hydra").entry("state", "arm").sources[0].index == tuple(range(10, 17))
    assert dataset_mapping("berkeley_autolab_ur5").declared_slots("state") == tuple(ARM0[:6])
    assert dataset_mapping("bridge").declared_slots("state") == (G0,)  # end-effector state: joints masked


def test_unknown_dataset_is_an_error_listing_the_known_ones(tmp_path, capsys):
    with pytest.raises(RhinoVLAError, match=r"unknown OXE dataset 'bridgee'; known datasets: austin_buds, .*bridge, droid"):
        convert(tmp_path, tmp_path / "out", "bridgee")
    assert cli_main(["oxe", str(tmp_path), "--dataset", "nope", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "unknown OXE dataset 'nope'" in err and "toto" in err and "droid" in err
    assert not (tmp_path / "out").exists()
    assert lerobot_field("steps/observation/joint_position") == "observation.joint_position"
    assert lerobot_field("steps/action") == "action"


# -- fixture shards per dataset ---------------------------------------------------------------

CHECKED = ("toto", "droid", "stanford_hydra", "austin_buds", "viola", "berkeley_autolab_ur5", "jaco_play")


@pytest.fixture(scope="module", params=CHECKED)
def fixture_conversion(request, tmp_path_factory):
    name = request.param
    tmp = tmp_path_factory.mktemp(f"oxe_{name}")
    eps = [fx.OxeEpisode(seed=1, n_steps=6, task="scoop the beans"), fx.OxeEpisode(seed=2, n_steps=7, task="pour into the cup", task_from_step=2)]
    src = fx.write_rlds(tmp / name, name, eps)
    summary = convert(src, tmp / "out", name, options=RunOptions(progress=False))
    return name, eps, summary, tmp / "out"


def test_fixture_shards_convert_with_the_declared_slots(fixture_conversion):
    name, eps, summary, out = fixture_conversion
    assert summary.episodes == 2 and not summary.quarantined, summary.quarantined
    report = validate_dataset(out)
    assert report.ok, report.format()
    ds, sidecar = read_back(out)
    m = dataset_mapping(name)
    assert sidecar["robot"] == f"oxe_{name}" and sidecar["instance_id"] == m.instance_id
    assert sorted(k for k, v in ds.meta.features.items() if v["dtype"] == "video") == sorted(v.key for v in m.views)
    for i, ep in enumerate(eps):
        a = episode_arrays(ds, i)
        tr = fx.truth(name, ep)
        for kind, vk, mk in (("state", "observation.state", "mask.state"), ("action", "action", "mask.action")):
            want, want_mask = expected_slots(m, kind, tr["values"], ep.n_steps)
            np.testing.assert_array_equal(a[mk], want_mask, err_msg=f"{name} {kind} mask")
            np.testing.assert_allclose(a[vk], want, atol=1e-6, err_msg=f"{name} {kind}")
        assert (a["instance_id"] == m.instance_id).all()
        # the first non-empty step's instruction is the task
        assert sidecar["episodes"][i]["task"] == ep.task
    # a decoded camera frame is the generated image (JPEG + AV1 round trip: approximate)
    item = ds[0]
    key = m.views[0].key
    img = (item[key].permute(1, 2, 0).numpy() * 255).astype(np.float64)
    cam_index = fx.LAYOUTS[name].cameras.index(m.views[0].source.removeprefix("steps/"))
    want = fx.frame_rgb(cam_index, 1, 0).astype(np.float64)
    assert np.abs(img - want).mean() < 12
    if name == "droid":  # absolute joint targets; gripper 0 = open / 1 = closed in state and action
        a, tr = episode_arrays(ds, 0), fx.truth("droid", eps[0])
        np.testing.assert_allclose(a["observation.state"][:, ARM0], tr["values"]["observation/joint_position"], atol=1e-6)
        np.testing.assert_allclose(a["action"][:, ARM0], tr["values"]["action_dict/joint_position"], atol=1e-6)
        np.testing.assert_allclose(a["observation.state"][:, G0], tr["gripper"][("observation/gripper_position", 0)], atol=1e-6)
        # the polarities agree, so the state gripper stays active and nothing is warned about
        assert a["mask.state"][:, G0].all() and not sidecar["episodes"][0]["warnings"]


# -- the real BridgeData V2 shard --------------------------------------------------------------


@pytest.mark.skipif(not BRIDGE.is_dir(), reason="../shared/data/real/rlds_bridge is not present")
def test_the_real_bridge_shard_converts(tmp_path):
    summary = convert(BRIDGE, tmp_path / "out", "bridge", options=RunOptions(progress=False, shard_size=32))
    assert summary.episodes == 25 and summary.frames == 250 and not summary.quarantined
    report = validate_dataset(tmp_path / "out")
    assert report.ok, report.format()
    ds, sidecar = read_back(tmp_path / "out")
    raw = list(read_rlds_episodes(next(BRIDGE.glob("*.tfrecord-*"))))
    assert [e["task"] for e in sidecar["episodes"]] == [r["steps"]["language_instruction"][0] for r in raw]
    assert sidecar["active_state_slots"] == [G0] and sidecar["active_action_slots"] == [G0]
    assert sorted(sidecar["view_map"]) == ["observation.images.overhead_rgb", "observation.images.third_person_rgb"]
    for i in (0, 24):
        a = episode_arrays(ds, i)
        st, ac = raw[i]["steps"]["observation/state"], raw[i]["steps"]["action"]
        np.testing.assert_allclose(a["observation.state"][:, G0], np.clip(1 - st[:, 6], 0, 1), atol=1e-6)
        np.testing.assert_allclose(a["action"][:, G0], 1 - ac[:, 6], atol=1e-6)
        assert a["mask.state"][:, G0].all() and a["mask.action"][:, G0].all()
        assert not a["mask.state"][:, ARM0].any() and not a["mask.action"][:, ARM0].any()
    # image_0 (-> overhead) decodes to the JPEG's pixels (BGR -> RGB), up to video compression
    item = ds[0]
    img = item["observation.images.overhead_rgb"].permute(1, 2, 0).numpy() * 255
    jpeg = cv2.cvtColor(cv2.imdecode(np.frombuffer(raw[0]["steps"]["observation/image_0"][0], np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    assert img.shape == (64, 64, 3) and np.abs(img - jpeg).mean() < 12


# -- bad input ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "args, expect",
    [
        (["--robot", "BAD"], "bad_bridge.yaml does not fit " + str(BRIDGE / "features.json") + ", so nothing was written: "
         "state[gripper]: steps/observation/state is declared 7 wide, the mapping reads column 72"),
        (["--episodes", "3", "25"], "--episodes 25: not in the source (it holds 0, 1, 2,"),
        (["--max-episodes", "-1"], "--max-episodes: expected a whole number >= 1, got -1"),
        (["--shard-size", "-1"], "--shard-size: expected a whole number >= 1, got -1"),
        (["--workers", "0"], "--workers: expected a whole number >= 1, got 0"),
    ],
)
@pytest.mark.skipif(not BRIDGE.is_dir(), reason="../shared/data/real/rlds_bridge is not present")
def test_bad_options_exit_2_before_anything_is_written(tmp_path, capsys, args, expect):
    """Issue 17 item 5: these used to exit 1 after creating OUT (or convert nothing and exit 0)."""
    bad = tmp_path / "bad_bridge.yaml"
    bad.write_text(Path(robot_mappings()["oxe_bridge"].path).read_text().replace("index: [6]}]", "index: [72]}]"))
    args = [str(bad) if a == "BAD" else a for a in args]
    out = tmp_path / "out"
    assert cli_main(["oxe", str(BRIDGE), "--dataset", "bridge", "--out", str(out), "--quiet", *args]) == 2
    assert expect in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad_bridge.yaml"]



def test_bad_crc_corrupt_frames_blank_cameras_and_missing_task_are_quarantined(tmp_path):
    eps = [
        fx.OxeEpisode(seed=1),  # shard 0, record 0: data CRC broken below
        fx.OxeEpisode(seed=2),  # shard 1, record 0: good
        fx.OxeEpisode(seed=3),  # shard 0, record 1: follows the damaged record
        fx.OxeEpisode(seed=4, corrupt_frame=("observation/image", 3)),  # shard 1, record 1
        fx.OxeEpisode(seed=5),  # shard 0, record 2
        fx.OxeEpisode(seed=6, blank_camera="observation/image"),  # shard 1, record 2
        fx.OxeEpisode(seed=7),  # shard 0, record 3 (after the damage too)
        fx.OxeEpisode(seed=8, no_task=True),  # shard 1, record 3
    ]
    src = fx.write_rlds(tmp_path / "toto", "toto", eps, shards=2)
    shard0, shard1 = sorted(src.glob("*.tfrecord-*"))
    fx.corrupt_record(shard0, 0)
    summary = convert(src, tmp_path / "out", "toto", options=RunOptions(progress=False))
    assert summary.episodes == 1
    q = {e.episode: " ".join(e.reasons) for e in summary.quarantined}
    assert len(q) == 7
    assert "data CRC mismatch" in q[f"{shard0.name}/episode_000000"] and "record 0 at byte offset 0" in q[f"{shard0.name}/episode_000000"]
    for r in (1, 2, 3):
        assert "follows damaged record 0" in q[f"{shard0.name}/episode_{r:06d}"]
    assert "frame 3: image fails to decode" in q[f"{shard1.name}/episode_000001"]
    assert "blank placeholder frames" in q[f"{shard1.name}/episode_000002"]
    assert "no task text" in q[f"{shard1.name}/episode_000003"]
    listed = json.loads((tmp_path / "out" / "meta" / "quarantine.json").read_text())
    assert listed["count"] == 7
    assert validate_dataset(tmp_path / "out").ok
    _, sidecar = read_back(tmp_path / "out")
    assert [e["source"] for e in sidecar["episodes"]] == [f"{shard1.name}/episode_000000"]


def test_truncated_shard_quarantines_the_unreadable_rest(tmp_path):
    src = fx.write_rlds(tmp_path / "droid", "droid", [fx.OxeEpisode(seed=s, n_steps=3) for s in range(3)])
    shard = next(src.glob("*.tfrecord-*"))
    fx.truncate_shard(shard, 1)
    refs, errors = scan_shard(shard)
    assert [r.record for r in refs] == [0]
    assert len(errors) == 1 and errors[0].episode.endswith("episode_000001+")
    assert "truncated file" in errors[0].reasons[0] and "record 1" in errors[0].reasons[0]


# -- LeRobot-format ports ----------------------------------------------------------------------


def convert_toto_port(src, out, eps):
    """Convert a toto LeRobot port; every episode's arm state and task must come through. Returns (dataset, sidecar)."""
    summary = convert(src, out, "toto", options=RunOptions(progress=False))
    assert summary.episodes == len(eps) and not summary.quarantined, summary.quarantined
    assert validate_dataset(out).ok
    ds, sidecar = read_back(out)
    for i, ep in enumerate(eps):
        a = episode_arrays(ds, i)
        np.testing.assert_allclose(a["observation.state"][:, ARM0], fx.step_values("toto", ep)["observation/state"], atol=1e-6)
        assert a["mask.state"][:, ARM0].all() and not a["mask.action"].any()
        assert sidecar["episodes"][i]["task"] == ep.task and sidecar["episodes"][i]["length"] == ep.n_steps
    return ds, sidecar


def test_a_lerobot_port_converts_with_the_same_mapping(tmp_path):
    eps = [fx.OxeEpisode(seed=1, n_steps=5, task="scoop the beans"), fx.OxeEpisode(seed=2, n_steps=4, task="pour")]
    root = fx.write_lerobot_port(tmp_path / "toto_port", "toto", eps, fps=30)
    ds, sidecar = convert_toto_port(root, tmp_path / "out", eps)
    assert list(sidecar["view_map"]) == ["observation.images.third_person_rgb"]
    # a port that lacks the mapped field quarantines its episodes with a reason naming the translation
    root2 = fx.write_lerobot_port(tmp_path / "wrong_port", "droid", eps[:1], fps=30)
    with pytest.raises(RhinoVLAError):
        convert(root2, tmp_path / "out2", "toto", options=RunOptions(progress=False, workers=2))
    s2 = convert(root2, tmp_path / "out2", "toto", options=RunOptions(progress=False))
    assert s2.episodes == 0 and "observation.<k>" in " ".join(s2.quarantined[0].reasons)


def test_a_lerobot_v30_port_built_with_lerobot_converts(tmp_path):
    """A v3.0 port (what lerobot 0.6 writes for the hub): shared parquet / mp4, read by segment."""
    eps = [fx.OxeEpisode(seed=3, n_steps=5, task="scoop the beans"), fx.OxeEpisode(seed=4, n_steps=6, task="pour")]
    h, w = fx.IMAGE_SIZE
    features = {
        "observation.state": {"dtype": "float32", "shape": (7,), "names": None},
        "action": {"dtype": "float32", "shape": (7,), "names": None},
        "observation.images.image": {"dtype": "video", "shape": (h, w, 3), "names": ["height", "width", "channels"]},
    }
    ds = LeRobotDataset.create("oxe/toto_port", fps=30, features=features, root=tmp_path / "port", robot_type="toto", use_videos=True)
    for ep in eps:
        state = fx.step_values("toto", ep)["observation/state"].astype(np.float32)
        for i in range(ep.n_steps):
            ds.add_frame({"observation.state": state[i], "action": np.zeros(7, np.float32),
                          "observation.images.image": fx.frame_rgb(0, ep.seed, i), "task": ep.task})
        ds.save_episode()
    ds.finalize()
    out, sidecar = convert_toto_port(tmp_path / "port", tmp_path / "out", eps)
    img = out[eps[0].n_steps]["observation.images.third_person_rgb"].permute(1, 2, 0).numpy() * 255  # episode 1, frame 0
    assert np.abs(img - fx.frame_rgb(0, eps[1].seed, 0)).mean() < 15
