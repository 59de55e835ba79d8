"""Robot mapping values that used to crash a conversion or be accepted silently (issue 29 sections 2, 3).

- instance_id: 2**63 passed the check and overflowed the int64 column at write time; its
  neighbours (2**64, negative, bool, float, text, null) must all be refused by name.
- converter: a mapping whose `converter:` names another family was read by any family (its fields
  then mean nothing); every family must refuse every other family's mapping, naming both.
"""

from __future__ import annotations

import copy

import pytest
import yaml

from rhinovla_cli.convert import main as convert_main
from rhinovla_data.contract.errors import SchemaError
from rhinovla_data.contract.mapping import family_key, get_robot_mapping, parse_robot_mapping, robot_mappings

BAD_IDS = [2**63, 2**64, -1, -(2**63), True, False, 1.0, 1.5, float("nan"), "3", None, [1]]


@pytest.mark.parametrize("value", BAD_IDS, ids=repr)
def test_an_instance_id_outside_int64_or_not_an_integer_is_refused(value):
    doc = copy.deepcopy(robot_mappings()["agibot_g1"].document)
    doc["instance_id"] = value
    with pytest.raises(SchemaError) as err:
        parse_robot_mapping(doc, "x.yaml")
    assert f"instance_id: expected an integer in [0, {2**63 - 1}] (the dataset's int64 column), got {value!r}" in str(err.value)


@pytest.mark.parametrize("value", [0, 2**63 - 1])
def test_the_ends_of_the_int64_range_are_accepted(value):
    doc = copy.deepcopy(robot_mappings()["agibot_g1"].document)
    doc["instance_id"] = value
    assert parse_robot_mapping(doc, "x.yaml").instance_id == value


@pytest.mark.parametrize("value", [5, "", ["agibot"], None])
def test_converter_must_be_a_name(value):
    doc = copy.deepcopy(robot_mappings()["agibot_g1"].document)
    doc["converter"] = value
    with pytest.raises(SchemaError, match=r"converter: expected a name"):
        parse_robot_mapping(doc, "x.yaml")


FAMILIES = ["agibot", "agibot-g2", "galbot", "lerobot", "oxe"]
ROBOT_OF = {"agibot": "agibot_g1", "agibot-g2": "agibot_g2", "galbot": "galbot_g1", "lerobot": "unitree_g1_dex1", "oxe": "oxe_bridge"}


@pytest.mark.parametrize("family", FAMILIES)
@pytest.mark.parametrize("robot_family", FAMILIES)
def test_a_family_refuses_a_mapping_written_for_another_family(family, robot_family):
    robot = ROBOT_OF[robot_family]
    if family == robot_family:
        assert get_robot_mapping(robot, family).robot == robot
        return
    with pytest.raises(SchemaError) as err:
        get_robot_mapping(robot, family)
    msg = str(err.value)
    assert f"converter: {family_key(robot_family)!r}, but this is `rhinovla-convert {family}`" in msg
    assert f"use `rhinovla-convert {robot_family}`" in msg


@pytest.mark.parametrize("family, other", [("agibot", "oxe"), ("lerobot", "agibot"), ("agibot", "rosbag")])
def test_the_command_line_exits_2_for_a_mapping_file_of_another_family(tmp_path, capsys, family, other):
    doc = copy.deepcopy(robot_mappings()["agibot_g1" if family == "agibot" else "unitree_g1_dex1"].document)
    doc["converter"] = other
    robot = tmp_path / "robot.yaml"
    robot.write_text(yaml.safe_dump(doc, sort_keys=False))
    src = tmp_path / "src"
    src.mkdir()
    assert convert_main([family, str(src), "--robot", str(robot), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert f"converter: {other!r}, but this is `rhinovla-convert {family}`" in err
    assert not (tmp_path / "out").exists()
