"""Unit conversions the mapping schema offers (issue 26 section 3): grippers recorded as angles,
LeRobot's normalized motor ranges and raw servo ticks to radians, per-column parameters; the
normalized ones checked against lerobot 0.6's own MotorsBus._normalize."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
import yaml

from rhinovla_data.contract.errors import SchemaError
from rhinovla_data.contract.mapping import parse_robot_mapping
from rhinovla_data.contract.units import apply_conversion, check_conversion, complete_conversion


def _lerobot_normalize(ticks: dict[str, int], modes: dict[str, str], ranges: dict[str, tuple[int, int]]) -> dict[str, float]:
    """lerobot's own `MotorsBus._normalize` on a stand-in bus (no serial port, no servo SDK)."""
    from lerobot.motors import Motor, MotorCalibration, MotorNormMode
    from lerobot.motors.motors_bus import MotorsBus

    names = list(ticks)
    motors = {n: Motor(i + 1, "sts3215", MotorNormMode(modes[n])) for i, n in enumerate(names)}
    cal = {n: MotorCalibration(i + 1, 0, 0, *ranges[n]) for i, n in enumerate(names)}
    bus = SimpleNamespace(calibration=cal, motors=motors, apply_drive_mode=False, _id_to_name=lambda i: names[i - 1],
                          _id_to_model=lambda i: "sts3215", model_resolution_table={"sts3215": 4096})
    out = MotorsBus._normalize(bus, {i + 1: v for i, v in enumerate(ticks.values())})
    return {names[i - 1]: v for i, v in out.items()}


RANGES = {"pan": (737, 3483), "lift": (875, 3185), "grip": (1425, 2913)}


@pytest.mark.parametrize("tick", [737, 1000, 2110, 3000, 3483])
def test_lerobot_normalized_and_degrees_and_ticks_give_one_angle(tick):
    """The three forms lerobot records one servo in (RANGE_M100_100, DEGREES, raw ticks) convert to
    the same radians: angle = (tick - mid) * 2 pi / 4095, lerobot's DEGREES convention."""
    lo, hi = RANGES["pan"]
    mid = (lo + hi) / 2
    norm = _lerobot_normalize({"pan": tick}, {"pan": "range_m100_100"}, RANGES)["pan"]
    deg = _lerobot_normalize({"pan": tick}, {"pan": "degrees"}, RANGES)["pan"]
    at = lambda t: (t - mid) * 2 * math.pi / 4095
    spec = complete_conversion({"kind": "range_to_rad", "at_min": at(lo), "at_max": at(hi)}, ["norm_m100_100"])
    from_norm = apply_conversion(spec, np.array([[norm]]))[0, 0]
    from_deg = apply_conversion({"kind": "deg_to_rad"}, np.array([[deg]]))[0, 0]
    from_ticks = apply_conversion({"kind": "ticks_to_rad", "resolution": 4095, "zero": mid}, np.array([[tick]]))[0, 0]
    assert from_norm == pytest.approx(at(tick), abs=1e-9)
    assert from_deg == pytest.approx(at(tick), abs=1e-9)
    assert from_ticks == pytest.approx(at(tick), abs=1e-9)


@pytest.mark.parametrize("tick", [1425, 2000, 2913])
def test_a_0_100_gripper_to_closed_ratio(tick):
    norm = _lerobot_normalize({"grip": tick}, {"grip": "range_0_100"}, RANGES)["grip"]
    ratio = apply_conversion({"kind": "closed_ratio", "open": 100.0, "closed": 0.0}, np.array([[norm]]))[0, 0]
    assert ratio == pytest.approx((2913 - tick) / (2913 - 1425), abs=1e-9)


@pytest.mark.parametrize(("unit", "open_", "closed", "x", "want"), [
    ("rad", 0.0, 0.8, 0.2, 0.25), ("deg", 45.0, -5.0, 20.0, 0.5), ("ticks", 2913, 1425, 2169, 0.5),
    ("norm_m100_100", -100, 100, 50, 0.75), ("rad", 1.2, 0.0, 1.2, 0.0),
])
def test_grippers_recorded_as_angles_ticks_or_normalized(unit, open_, closed, x, want):
    spec = {"kind": "closed_ratio", "open": open_, "closed": closed}
    problems, produced = check_conversion(spec, unit, 1)
    assert problems == [] and produced == "closed_ratio"
    assert apply_conversion(spec, np.array([[x]]))[0, 0] == pytest.approx(want)


def test_per_column_parameters_apply_per_column():
    spec = {"kind": "range_to_rad", "raw_min": 0, "raw_max": 250, "at_min": [1.6, 1.4, 0.0], "at_max": [0.0, 0.0, -0.3]}
    assert check_conversion(spec, "ticks", 3) == ([], "rad")
    out = apply_conversion(spec, np.array([[0, 125, 250], [250, 0, 125]]))
    np.testing.assert_allclose(out, [[1.6, 0.7, -0.3], [0.0, 1.4, -0.15]])


@pytest.mark.parametrize(("spec", "unit", "width", "why"), [
    ({"kind": "range_to_rad", "at_min": 0, "at_max": 1}, "ticks", 1, "raw unit 'ticks' has no fixed range"),
    ({"kind": "range_to_rad", "at_min": [0, 1], "at_max": 1}, "norm_m100_100", 3, "one number per column (3), got 2"),
    ({"kind": "range_to_rad", "at_min": 0, "at_max": 1}, "rad", 1, "does not accept raw unit 'rad'"),
    ({"kind": "ticks_to_rad", "resolution": 4096}, "ticks", 1, "conversion.zero: missing"),
    ({"kind": "ticks_to_rad", "resolution": 4096, "zero": 2048, "sign": 2}, "ticks", 1, "sign +1 or -1"),
    ({"kind": "ticks_to_rad", "resolution": 4096, "zero": 2048, "offset": 1}, "ticks", 1, "conversion.offset: not a parameter"),
    ({"kind": "closed_ratio", "open": [1, 2], "closed": [1, 3]}, "deg", 2, "open and closed must differ"),
    ({"kind": "range_to_rad", "at_min": 0, "at_max": 1, "raw_min": 5, "raw_max": 5}, "ticks", 1, "raw_min and raw_max must differ"),
])
def test_bad_parameters_are_named(spec, unit, width, why):
    problems, _ = check_conversion(spec, unit, width)
    assert any(why in p for p in problems), problems


def test_range_ends_default_from_the_unit():
    assert complete_conversion({"kind": "range_to_rad", "at_min": 0, "at_max": 1}, ["norm_0_100"])["raw_min"] == 0.0
    mixed = complete_conversion({"kind": "range_to_rad", "at_min": 0, "at_max": 1}, ["norm_0_100", "norm_m100_100"])
    assert mixed["raw_min"] == [0.0, -100.0] and mixed["raw_max"] == 100.0


HAND = """
robot: hand10
instance_id: 990
converter: lerobot
slot_schema_version: 1
fps: 30
state:
  - name: left_hand
    sources: [{field: observation.state, names: [thumb_rot, thumb_bend, index, middle, ring, little]}]
    slots: [hand0_thumb_opp, hand0_thumb_mcp, hand0_index_mcp, hand0_middle_mcp, hand0_ring_mcp, hand0_little_mcp]
    unit: ticks
    conversion: {kind: range_to_rad, raw_min: 0, raw_max: 250, at_min: [1.2, 1.0, 1.5, 1.5, 1.5, 1.5], at_max: 0.0}
action: []
views: []
"""


def test_a_hand_entry_with_per_joint_limits_parses():
    m = parse_robot_mapping(yaml.safe_load(HAND), "hand10.yaml")
    e = m.state[0]
    assert e.conversion["raw_min"] == 0 and e.conversion["at_min"] == [1.2, 1.0, 1.5, 1.5, 1.5, 1.5]
    bad = HAND.replace("at_min: [1.2, 1.0, 1.5, 1.5, 1.5, 1.5]", "at_min: [1.2, 1.0]")
    with pytest.raises(SchemaError, match=r"state\[left_hand\]\.conversion\.at_min: a list needs one number per column \(6\), got 2"):
        parse_robot_mapping(yaml.safe_load(bad), "hand10.yaml")
