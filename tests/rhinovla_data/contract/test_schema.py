"""The slot table, the View Registry and robot mappings are data validated on load."""

from __future__ import annotations

import copy
import re
from pathlib import Path

import pytest
import yaml

from rhinovla_data.contract.errors import SchemaError
from rhinovla_data.contract.mapping import get_robot_mapping, parse_robot_mapping, robot_mappings
from rhinovla_data.contract.schema import load_yaml, parse_slot_space, parse_view_registry, schema_dir, slot_space, view_registry


def test_slot_table_matches_the_spec():
    s = slot_space()
    assert s.dim == 72
    assert [s.slots[i].name for i in (0, 6, 7, 13, 14, 15)] == [
        "arm0_joint0", "arm0_joint6", "arm1_joint0", "arm1_joint6", "gripper_0", "gripper_1",
    ]
    assert [s.slots[i].name for i in range(48, 61)] == [
        "head_roll", "head_pitch", "head_yaw", "torso_pitch", "torso_lift", "leg_fold_0", "leg_fold_1",
        "waist_roll", "waist_pitch", "waist_yaw", "base_vx", "base_vy", "base_yaw_rate",
    ]
    assert s.reserved_indices == tuple(range(61, 72))
    assert s.slot("gripper_0").unit == "closed_ratio" and s.slot("gripper_0").limits == (0.0, 1.0)
    assert s.slot("torso_lift").unit == "m" and s.slot("base_vx").unit == "m/s" and s.slot("base_yaw_rate").unit == "rad/s"
    assert s.slot("gripper_0").label == "D14 gripper_0 closed_ratio"


def test_hand_allocation_is_4_3_3_3_3_thumb_to_little():
    s = slot_space()
    for start, h in ((16, 0), (32, 1)):
        names = [s.slots[start + k].name for k in range(16)]
        assert names[:4] == [f"hand{h}_thumb_abd", f"hand{h}_thumb_opp", f"hand{h}_thumb_mcp", f"hand{h}_thumb_ip"]
        for k, finger in enumerate(["index", "middle", "ring", "little"]):
            assert names[4 + 3 * k : 7 + 3 * k] == [f"hand{h}_{finger}_abd", f"hand{h}_{finger}_mcp", f"hand{h}_{finger}_pip"]


def _slots_doc():
    return load_yaml(schema_dir() / "slots72.yaml")


def test_slot_table_errors_name_file_and_key():
    doc = _slots_doc()
    doc["slots"][5]["name"] = "arm0_joint4"
    doc["slots"][20]["unit"] = "furlong"
    doc["slots"][3]["limits"] = [1.0, -1.0]
    with pytest.raises(SchemaError) as e:
        parse_slot_space(doc, "slots.yaml")
    msg = str(e.value)
    assert "slots.yaml: slots[5].name: duplicate slot 'arm0_joint4' (also slots[4])" in msg
    assert "slots.yaml: slots[20].unit: unknown unit 'furlong'" in msg
    assert "slots.yaml: slots[3].limits: expected [low, high] with low < high, got [1.0, -1.0]" in msg


def test_view_registry_renders_the_tag_before_each_image():
    v = view_registry()
    assert set(v.roles) == {"head", "head_left", "head_right", "head_back", "front", "overhead", "left_wrist", "right_wrist", "wrist", "back_left", "back_right", "third_person"}
    assert v.parse_feature_key("observation.images.head_left_rgb") == ("head_left", "rgb")
    assert set(v.modalities) == {"rgb", "depth", "rgbd"}
    prompt = v.render_prompt("Fold the towel.", [("head", "rgb"), ("left_wrist", "rgb"), ("head", "depth")])
    assert prompt == "Task: Fold the towel.\nViews:\n[head | rgb] <image>\n[left_wrist | rgb] <image>\n[head | depth] <image>"
    assert v.feature_key("right_wrist", "rgb") == "observation.images.right_wrist_rgb"
    assert v.parse_feature_key("observation.images.back_left_depth") == ("back_left", "depth")
    with pytest.raises(KeyError, match="unknown view role 'chest'; known roles: head"):
        v.feature_key("chest", "rgb")


def test_view_registry_errors():
    doc = load_yaml(schema_dir() / "views.yaml")
    doc["prompt"]["view_line"] = "{image_token} [{role} | {modality}]"
    doc["roles"]["Left Wrist"] = "x"
    with pytest.raises(SchemaError) as e:
        parse_view_registry(doc, "views.yaml")
    assert "views.yaml: prompt.view_line: the [role | modality] tag must come before {image_token}" in str(e.value)
    assert "views.yaml: roles.Left Wrist: names are lower_snake_case identifiers" in str(e.value)


def test_shipped_robots_load_with_unique_instance_ids():
    robots = robot_mappings()
    assert {"agibot_g1", "agibot_g1_dexhand"} <= set(robots)
    assert len({m.instance_id for m in robots.values()}) == len(robots)
    with pytest.raises(KeyError, match="unknown robot 'agibot_g9'; known robots: agibot_g1, agibot_g1_dexhand"):
        get_robot_mapping("agibot_g9")


def _g1():
    return copy.deepcopy(get_robot_mapping("agibot_g1").document)


def _problems(doc) -> str:
    with pytest.raises(SchemaError) as e:
        parse_robot_mapping(doc, "robot.yaml")
    return str(e.value)


def test_unknown_slot_name_suggests_the_closest():
    doc = _g1()
    doc["state"][0]["slots"][3] = "arm0_jont3"
    assert "robot.yaml: state[left_arm].slots[3]: unknown slot 'arm0_jont3' (did you mean 'arm0_joint3'?)" in _problems(doc)


def test_duplicate_slot():
    doc = _g1()
    doc["state"][1]["slots"][0] = "arm0_joint0"
    assert "robot.yaml: state[right_arm].slots[0]: duplicate slot 'arm0_joint0' (already written by state[left_arm])" in _problems(doc)


def test_unit_mismatch():
    doc = _g1()
    head = next(e for e in doc["state"] if e["name"] == "head")
    head["unit"] = "deg"
    msg = _problems(doc)
    assert "robot.yaml: state[head].unit[0]: unit mismatch: raw 'deg' with conversion 'identity' gives 'deg', slot 'head_pitch' is 'rad'" in msg
    head["conversion"] = {"kind": "deg_to_rad"}
    parse_robot_mapping(doc, "robot.yaml")  # declaring the conversion fixes it


def test_a_mapping_may_not_write_a_reserved_slot():
    doc = _g1()
    doc["action"][-1]["slots"][1] = "reserved_61"
    assert "robot.yaml: action[base_velocity].slots[1]: 'reserved_61' is reserved (D61-D71 are always masked and never written)" in _problems(doc)


def test_other_mapping_rules_are_all_reported_at_once():
    doc = _g1()
    doc["slot_schema_version"] = 99
    doc["instance_id"] = -1
    doc["state"][0]["sources"][0]["index"] = [0, 1, 2]
    doc["state"][2]["conversion"] = {"kind": "closed_ratio", "open": 0.0}
    doc["views"][0]["role"] = "chest"
    doc["views"][2]["role"] = "left_wrist"
    doc["colour"] = "red"
    msg = _problems(doc)
    for expected in (
        "slot_schema_version: 99 but slots72.yaml is version 1",
        "instance_id: expected an integer in [0, 9223372036854775807] (the dataset's int64 column), got -1",
        "state[left_arm].sources[0].index: expected 7 column indices >= 0 (one per slot), got [0, 1, 2]",
        "state[left_gripper].conversion.closed: missing (required by 'closed_ratio')",
        "views[head_color]: unknown view role 'chest'",
        "views[hand_right_color]: view 'observation.images.left_wrist_rgb' already used by camera 'hand_left_color'",
        "colour: unknown key",
    ):
        assert f"robot.yaml: {expected}" in msg, (expected, msg)


def test_invalid_yaml_names_the_file(tmp_path):
    p = tmp_path / "broken.yaml"
    p.write_text("robot: [unclosed\n")
    with pytest.raises(SchemaError, match="broken.yaml: not valid YAML"):
        get_robot_mapping(str(p))


def test_the_mapping_documents_round_trip_through_yaml():
    for m in robot_mappings().values():
        again = parse_robot_mapping(yaml.safe_load(yaml.safe_dump(m.document)), m.path)
        assert again.declared_slots("state") == m.declared_slots("state")


@pytest.mark.parametrize(
    "case, expect",
    [
        ("directory", "is a directory, not a YAML file"),
        ("latin1", "not UTF-8 text"),
        ("duplicate_key", "duplicate key 'fps' (first at line"),
        ("fps_true", "fps: expected a positive integer, got True"),
        ("polarity_list", "verify_polarity_with: expected the name of an action entry, got ['left_gripper']"),
        ("nan_parameter", "state[left_gripper].conversion.closed: expected a finite number, got nan"),
        ("inf_parameter", "state[left_gripper].conversion.open: expected a finite number, got -inf"),
        ("instance_id_taken", "instance_id: 1 is already robot 'agibot_g1_dexhand' (schemas/robots/)"),
        ("alias_bomb", "aliases expand to more than 100,000 nodes (rule: no alias bombs"),
        ("instance_id_moved", "instance_id: robot 'agibot_g1' is instance_id 0 in schemas/robots/, not 77"),
    ],
)
def test_broken_robot_files_are_schema_errors_naming_the_file(tmp_path, case, expect):
    """Issue 17 item 5: config errors are `file: problem` (exit 2), never tracebacks or silent."""
    from rhinovla_data.contract.errors import SchemaError
    from rhinovla_data.contract.mapping import load_robot_mapping, robot_mappings

    src = Path(robot_mappings()["agibot_g1"].path).read_text(encoding="utf-8")
    path = tmp_path / "robot.yaml"
    if case == "directory":
        path.mkdir()
    elif case == "latin1":
        path.write_bytes(src.replace("AgiBot G1, bimanual", "AgiBot G1 \u00e9, bimanual").encode("latin-1"))
    elif case == "duplicate_key":
        path.write_text(src.replace("fps: 30\n", "fps: 30\nfps: 15\n", 1))
    elif case == "fps_true":
        path.write_text(src.replace("fps: 30\n", "fps: true\n", 1))
    elif case == "nan_parameter":
        path.write_text(src.replace("closed: 120.0}", "closed: .nan}", 1))
    elif case == "inf_parameter":
        path.write_text(src.replace("open: 0.0,", "open: -.inf,", 1))
    elif case == "instance_id_taken":  # a user robot (new name) under a shipped robot's id
        path.write_text(src.replace("robot: agibot_g1\n", "robot: my_g1\n", 1).replace("instance_id: 0\n", "instance_id: 1\n", 1))
    elif case == "alias_bomb":  # issue 17 item 8: 5 KB that expand to 10^9 strings (and a 228 MB sidecar)
        rows = ['a0: &a0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
        rows += [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, 10)]
        path.write_text(src + "\n".join(rows) + "\n")
    elif case == "instance_id_moved":  # a shipped robot's name under another id
        path.write_text(src.replace("instance_id: 0\n", "instance_id: 77\n", 1))
    else:
        path.write_text(src.replace("verify_polarity_with: left_gripper", "verify_polarity_with: [left_gripper]", 1))
    with pytest.raises(SchemaError, match=re.escape(expect)) as err:
        get_robot_mapping(str(path)) if case.startswith("instance_id") else load_robot_mapping(path)
    assert str(path) in str(err.value)
    with pytest.raises(SchemaError, match=re.escape(expect)) as err:  # as --robot gives it, a directory with its slash too
        get_robot_mapping(str(path) + ("/" if case == "directory" else ""))
    assert str(path) in str(err.value)


def test_the_shipped_ids_read_from_top_lines_equal_the_parsed_robots(tmp_path):
    """shipped_ids (each file's top-level robot: / instance_id: lines) is what parsing every shipped
    robot gives, and a shipped robot by name is the same mapping; a directory whose files do not
    have those lines is parsed in full instead."""
    from rhinovla_data.contract.mapping import shipped_ids

    robots = robot_mappings()
    assert shipped_ids() == {m.robot: m.instance_id for m in robots.values()}
    for name, m in robots.items():
        assert get_robot_mapping(name) == m
    src = Path(robots["agibot_g1"].path).read_text(encoding="utf-8")
    assert "\nrobot:" in src
    (tmp_path / "agibot_g1.yaml").write_text(src.replace("\nrobot:", "\nrobot :"), encoding="utf-8")  # valid YAML, another spelling
    assert shipped_ids(str(tmp_path)) == {"agibot_g1": robots["agibot_g1"].instance_id}


def test_an_anchorless_text_holds_at_most_two_nodes_a_character():
    """The bound _load_bounded relies on to skip counting short texts without anchors: generated
    texts of the densest constructs (flow and block collections of empty keys and values, nested
    and mixed) never compose to more than 2 nodes per character (+1); a dense text longer than
    SHORT_YAML is still counted, and refused past MAX_YAML_NODES."""
    import random

    import yaml

    from rhinovla_data.contract.schema import _SAFE_LOADER, MAX_YAML_NODES, SHORT_YAML, _expanded_nodes, _load_bounded

    rng = random.Random(27)
    atoms = ["a", "{a}", "{a,b}", "{?}", "{? a}", "[a]", "[]", "{}", "[{a}]", "{a: [b]}", "?", "? ?", "- ?"]

    def doc() -> str:
        if rng.random() < 0.4:  # any string of YAML's indicators (those that parse)
            return "".join(rng.choice("?-:,[]{} \na") for _ in range(rng.randint(1, 24)))
        if rng.random() < 0.5:  # one flow collection
            return "[" + ",".join(rng.choice(atoms[:10]) for _ in range(rng.randint(1, 40))) + "]"
        return "\n".join(rng.choice([f"k{i}: {rng.choice(atoms)}", f"{rng.choice(atoms)}", "?", "? ? ?"]) for i in range(rng.randint(1, 30)))

    counted = 0
    for _ in range(3000):
        text = doc()
        try:
            node = _SAFE_LOADER(text).get_single_node()
        except yaml.YAMLError:
            continue
        if node is not None:
            counted += 1
            assert _expanded_nodes(node) <= 2 * len(text) + 1, text
    assert counted > 500
    dense = "[" + ",".join(["{a}"] * (SHORT_YAML // 4 + 10)) + "]"  # longer than SHORT_YAML: counted
    assert len(dense) > SHORT_YAML and _load_bounded(dense) is not None
    with pytest.raises(yaml.constructor.ConstructorError, match="more than"):
        _load_bounded("[" + ",".join(["{a,b}"] * (MAX_YAML_NODES // 4)) + "]")
