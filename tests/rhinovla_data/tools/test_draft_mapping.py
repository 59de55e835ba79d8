"""`rhinovla-convert lerobot SRC --draft-mapping FILE` (issue 26 section 5): a draft robot YAML from
the dataset's feature names, shapes and value ranges, every guess commented, unknowns TODO, and a
converter that refuses the file while a TODO is left. One fixture per naming scheme the drafter
knows (SO-100/101, Unitree, ALOHA, numbered joints), in the units real exports record (rad, deg,
lerobot's normalized ranges, servo ticks), plus names it does not know and hand joints.
"""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from converters.fixtures import lerobot as fx
from rhinovla_cli.convert import main as convert_main
from rhinovla_data.contract.errors import SchemaError
from rhinovla_data.contract.mapping import get_robot_mapping, parse_robot_mapping, todo_places
from rhinovla_data.tools.draft_mapping import draft_mapping

SO = ["shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll", "gripper"]
ALOHA = ["waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate", "gripper"]


def _dataset(tmp, names, values, cameras=(), version="v3.0", nested=False):
    k = len(names)
    feats = {f: {"dtype": "float32", "shape": [k], "names": [names] if nested else names} for f in ("observation.state", "action")}
    eps = [fx.FixtureEpisode(i, {"observation.state": values(i), "action": values(i + 7)}, "pick the cube") for i in range(2)]
    write = fx.write_v21_dataset if version == "v2.1" else fx.write_v30_dataset
    return write(tmp / "src", features=feats, episodes=eps, cameras=list(cameras), fps=30, video_size=(24, 32))


def _values(lo, hi, k, n=40, integer=False):
    def make(seed):
        v = np.random.default_rng(seed).uniform(lo, hi, (n, k))
        return np.round(v) if integer else v
    return make


def _entries(doc, kind):
    return {e["name"]: e for e in doc[kind]}


def test_so101_bimanual_normalized(tmp_path):
    names = [f"{s}_{j}.pos" for s in ("left", "right") for j in SO]
    lo = np.array([-100, -100, -100, -100, -100, 0] * 2, float)
    hi = np.array([100, 100, 100, 100, 100, 100] * 2, float)
    src = _dataset(tmp_path, names, lambda s: np.random.default_rng(s).uniform(lo, hi, (40, 12)),
                   cameras=["observation.images.left_wrist", "observation.images.front"])
    text = draft_mapping(src, "bi_so101")
    doc = yaml.safe_load(text)
    st = _entries(doc, "state")
    assert st["arm0"]["slots"] == [f"arm0_joint{i}" for i in range(5)] and st["arm1"]["slots"] == [f"arm1_joint{i}" for i in range(5)]
    assert st["arm0"]["sources"][0]["names"] == [f"left_{j}.pos" for j in SO[:5]]
    assert st["arm0"]["unit"] == "norm_m100_100" and st["arm0"]["conversion"] == {"kind": "range_to_rad", "at_min": "TODO", "at_max": "TODO"}
    assert st["gripper0"]["slots"] == ["gripper_0"] and st["gripper1"]["slots"] == ["gripper_1"]
    assert st["gripper1"]["unit"] == "norm_0_100" and st["gripper1"]["conversion"]["open"] == "TODO"
    assert st["gripper0"]["verify_polarity_with"] == "gripper0"
    assert [(v["source"], v["role"]) for v in doc["views"]] == [("observation.images.left_wrist", "left_wrist"), ("observation.images.front", "front")]
    assert "SO-100/101 joint names" in text and "lerobot's RANGE_M100_100 normalization" in text
    with pytest.raises(SchemaError) as err:
        parse_robot_mapping(doc, "bi_so101.yaml")
    assert all("still TODO" in p for p in err.value.problems)
    assert {p.split(":")[0] for p in err.value.problems} >= {"state[arm0].conversion.at_min", "action[gripper1].conversion.closed"}


def test_a_filled_draft_converts_and_writes_the_formula(tmp_path):
    """The user decides the TODOs the comments name; the file converts, slots hold the formula."""
    names = [f"{j}.pos" for j in SO]
    lo, hi = np.array([-100] * 5 + [0], float), np.array([100] * 6, float)
    # action = state (seed % 7): the grippers agree, so the state gripper is not masked by the polarity check
    src = _dataset(tmp_path, names, lambda s: np.random.default_rng(s % 7).uniform(lo, hi, (40, 6)), cameras=["observation.images.wrist"])
    path = tmp_path / "so101.yaml"
    assert convert_main(["lerobot", str(src), "--draft-mapping", str(path)]) == 0
    assert convert_main(["lerobot", str(src), "--robot", str(path), "--out", str(tmp_path / "o"), "--quiet"]) == 2  # TODOs left
    text = path.read_text().replace("at_min: TODO", "at_min: -1.5").replace("at_max: TODO", "at_max: 1.5")
    path.write_text(text.replace("open: TODO", "open: 100.0").replace("closed: TODO", "closed: 0.0"))
    assert todo_places(yaml.safe_load(path.read_text())) == []
    get_robot_mapping(str(path))
    out = tmp_path / "out"
    assert convert_main(["lerobot", str(src), "--robot", str(path), "--out", str(out), "--quiet"]) == 0
    import pyarrow.parquet as pq

    t = pq.read_table(sorted((out / "data").glob("*/*.parquet"))[0]).to_pandas()
    state = np.stack(t["observation.state"].to_numpy())[:40]
    raw = np.random.default_rng(0).uniform(lo, hi, (40, 6))
    np.testing.assert_allclose(state[:, :5], -1.5 + (raw[:, :5] + 100) / 200 * 3.0, atol=1e-5)
    np.testing.assert_allclose(state[:, 14], 1 - raw[:, 5] / 100, atol=1e-5)


def test_unitree_names_in_radians(tmp_path):
    arm = fx.UNITREE_ARM
    names = [f"kLeft{j}" for j in arm] + [f"kRight{j}" for j in arm] + ["kLeftGripper", "kRightGripper"]
    src = _dataset(tmp_path, names, _values(-1.2, 1.2, 16), cameras=fx.UNITREE_CAMERAS, version="v2.1", nested=True)
    doc = yaml.safe_load(draft_mapping(src, "g1"))
    st = _entries(doc, "state")
    assert st["arm0"]["slots"] == [f"arm0_joint{i}" for i in range(7)] and st["arm0"]["unit"] == "rad" and "conversion" not in st["arm0"]
    assert st["arm1"]["sources"][0]["names"][0] == "kRightShoulderPitch"
    assert st["gripper0"]["conversion"] == {"kind": "closed_ratio", "open": "TODO", "closed": "TODO"}
    roles = [v["role"] for v in doc["views"]]
    assert roles == ["head", "TODO", "left_wrist", "right_wrist"]  # the right eye of the head pair: head is taken


def test_aloha_names(tmp_path):
    names = [f"{s}_{j}" for s in ("left", "right") for j in ALOHA]
    lo = np.array([-1.5] * 6 + [0.0], float)
    hi = np.array([1.5] * 6 + [1.0], float)
    src = _dataset(tmp_path, names, lambda s: np.random.default_rng(s).uniform(np.r_[lo, lo], np.r_[hi, hi], (40, 14)),
                   cameras=["observation.images.cam_high", "observation.images.cam_low", "observation.images.cam_left_wrist"])
    doc = yaml.safe_load(draft_mapping(src, "aloha"))
    st = _entries(doc, "state")
    assert st["arm0"]["slots"] == [f"arm0_joint{i}" for i in range(6)] and st["arm1"]["sources"][0]["names"][-1] == "right_wrist_rotate"
    assert st["gripper1"]["unit"] == "normalized"
    assert [v["role"] for v in doc["views"]] == ["overhead", "front", "left_wrist"]


@pytest.mark.parametrize(("names", "lo", "hi", "integer", "unit", "conv"), [
    ([f"joint_{i}" for i in range(1, 8)], -170, 170, False, "deg", {"kind": "deg_to_rad"}),
    ([f"j{i}" for i in range(6)], -3.0, 3.0, False, "rad", None),
    ([f"joint{i}.pos" for i in range(6)], -100, 100, False, "norm_m100_100", {"kind": "range_to_rad", "at_min": "TODO", "at_max": "TODO"}),
    ([f"arm_joint_{i}" for i in range(1, 6)], 0, 4095, True, "ticks", {"kind": "ticks_to_rad", "resolution": 4096, "zero": "TODO"}),
    ([f"left_arm_joint_{i}_rad" for i in range(1, 8)], -9.0, 9.0, False, "rad", None),  # the name says rad
])
def test_numbered_joints_and_units_from_ranges(tmp_path, names, lo, hi, integer, unit, conv):
    src = _dataset(tmp_path, names, _values(lo, hi, len(names), integer=integer))
    doc = yaml.safe_load(draft_mapping(src, "arm"))
    arm = _entries(doc, "state")["arm0"]
    assert arm["slots"] == [f"arm0_joint{i}" for i in range(len(names))]
    assert arm["unit"] == unit and arm.get("conversion") == conv


def test_two_numbered_arms_are_ordered_and_flagged(tmp_path):
    names = [f"arm{a}_j{i}" for a in (1, 2) for i in range(1, 7)]  # bi_so101_cloth_v21's names
    src = _dataset(tmp_path, names, _values(800, 3300, 12, integer=True))
    text = draft_mapping(src, "cloth")
    st = _entries(yaml.safe_load(text), "state")
    assert st["arm0"]["sources"][0]["names"][0] == "arm1_j1" and st["arm1"]["sources"][0]["names"][0] == "arm2_j1"
    assert "check which side it is" in text


def test_unknown_names_and_hands_are_todo(tmp_path):
    names = ["foo", "bar", "left_hand_joint_1", "left_hand_joint_2", "left_gripper"]
    src = _dataset(tmp_path, names, _values(-1.0, 1.0, 5))
    text = draft_mapping(src, "odd")
    st = _entries(yaml.safe_load(text), "state")
    assert st["unknown"]["slots"] == ["TODO", "TODO"] and st["hand0"]["slots"] == ["TODO", "TODO"]
    assert "4-3-3-3-3, thumb to little: thumb_abd" in text and "or delete this entry" in text
    places = todo_places(yaml.safe_load(text))
    assert "state[unknown].slots[0]" in places and "state[hand0].slots[1]" in places


def test_unnamed_columns_are_drafted_by_index(tmp_path):
    feats = {f: {"dtype": "float32", "shape": [4], "names": None} for f in ("observation.state", "action")}
    eps = [fx.FixtureEpisode(0, {f: np.zeros((5, 4)) for f in feats}, "x")]
    src = fx.write_v30_dataset(tmp_path / "src", features=feats, episodes=eps, fps=10)
    st = _entries(yaml.safe_load(draft_mapping(src, "n")), "state")
    assert st["unknown"]["sources"] == [{"field": "observation.state", "index": [0, 1, 2, 3]}]


def test_views_without_files_are_drafted_optional(tmp_path):
    src = fx.write_v30_dataset(tmp_path / "src", features={f: {"dtype": "float32", "shape": [2], "names": ["j0", "j1"]} for f in ("observation.state", "action")},
                               episodes=[fx.FixtureEpisode(0, {f: np.zeros((5, 2)) for f in ("observation.state", "action")}, "x")],
                               cameras=["observation.images.front", "observation.images.cam0"], fps=10, missing_videos=["observation.images.front"])
    doc = yaml.safe_load(draft_mapping(src, "v"))
    assert doc["views"][0] == {"camera": "front", "source": "observation.images.front", "role": "front", "modality": "rgb", "required": False}
    assert doc["views"][1]["role"] == "TODO" and "required" not in doc["views"][1]


def test_the_draft_command_keeps_an_existing_file(tmp_path, capsys):
    src = _dataset(tmp_path, ["j0", "j1"], _values(-1, 1, 2))
    path = tmp_path / "mine.yaml"
    path.write_text("# my own work\n")
    assert convert_main(["lerobot", str(src), "--draft-mapping", str(path)]) == 2
    assert "exists" in capsys.readouterr().err and path.read_text() == "# my own work\n"
    assert convert_main(["lerobot", str(src), "--draft-mapping", str(path), "--overwrite"]) == 0
    assert yaml.safe_load(path.read_text())["robot"] == "mine"


def test_todo_places_name_every_leftover_and_ignore_comments():
    doc = yaml.safe_load("robot: r  # TODO: a comment is fine\nviews:\n  - {camera: c0, role: TODO}\nstate:\n  - {name: a, slots: [x, TODO]}\n")
    assert todo_places(doc) == ["views[c0].role", "state[a].slots[1]"]
