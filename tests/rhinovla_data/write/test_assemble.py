"""Semantic placement and masks, on raw arrays given directly (no files)."""

from __future__ import annotations

import numpy as np
import pytest

from rhinovla_data.contract.mapping import get_robot_mapping
from rhinovla_data.contract.schema import slot_space
from rhinovla_data.write.assemble import assemble

S = slot_space()
N = 10


def raw(**overrides):
    t = np.linspace(0, 1, N)
    fields = {
        "state/joint/position": np.tile(np.linspace(-1, 1, 14), (N, 1)),
        "state/effector/position": np.stack([120 * t, 120 * t[::-1]], axis=1),
        "action/joint/position": np.tile(np.linspace(-1, 1, 14), (N, 1)),
        "action/effector/position": np.stack([t, t[::-1]], axis=1),
    }
    fields.update(overrides)
    return lambda key: fields.get(key)


def test_missing_optional_parts_stay_masked_and_nothing_shifts():
    arrays, problems = assemble(get_robot_mapping("agibot_g1"), raw(), N)
    assert problems == []
    active = np.flatnonzero(arrays.state_mask.all(axis=0)).tolist()
    assert active == list(range(16))  # arms + grippers only: no head/waist fields given
    # right arm column 7 lands on arm1_joint0 (D7), never on a free lower slot
    assert arrays.state[0, S.index("arm1_joint0")] == np.float32(np.linspace(-1, 1, 14)[7])
    assert (arrays.state[:, 16:] == 0).all() and not arrays.action_mask[:, 16:].any()


def test_a_missing_right_arm_column_does_not_shift_later_slots():
    # A 6-column right arm in the raw file: the mapping reads column 13, so the entry fails loudly
    arrays, problems = assemble(get_robot_mapping("agibot_g1"), raw(**{"state/joint/position": np.zeros((N, 13))}), N)
    assert any("shape (10, 13) has 13 columns, mapping reads column 13" in p for p in problems)


def test_non_finite_raw_values_are_masked_per_frame():
    j = np.zeros((N, 14))
    j[3, 2] = np.nan
    arrays, problems = assemble(get_robot_mapping("agibot_g1"), raw(**{"state/joint/position": j}), N)
    assert problems == []
    assert not arrays.state_mask[3, 2] and arrays.state_mask[4, 2] and arrays.state[3, 2] == 0
    assert any("1 non-finite value(s) masked" in w for w in arrays.warnings)


def test_values_outside_slot_limits_are_rejected_naming_the_frame():
    j = np.zeros((N, 14))
    j[4, 1] = 90.0  # degrees in a radian field
    _, problems = assemble(get_robot_mapping("agibot_g1"), raw(**{"state/joint/position": j}), N)
    assert any("field state/joint/position column 1 frame 4: value 90 rad outside the limits" in p and "D1 arm0_joint1 rad" in p for p in problems)


def test_a_gripper_far_outside_its_declared_stroke_is_rejected():
    e = np.full((N, 2), 60.0)
    e[2, 0] = 200.0
    _, problems = assemble(get_robot_mapping("agibot_g1"), raw(**{"state/effector/position": e}), N)
    assert any("column 0 frame 2: raw 200.0 gives closed ratio 1.667 outside [0, 1]" in p for p in problems)


def test_near_constant_grippers_use_the_level_to_check_polarity():
    closed = np.full((N, 2), 0.9)
    ok, _ = assemble(get_robot_mapping("agibot_g1"), raw(**{"state/effector/position": 120 * closed, "action/effector/position": closed}), N)
    assert ok.state_mask[:, 14].all() and not ok.warnings
    flipped, _ = assemble(get_robot_mapping("agibot_g1"), raw(**{"state/effector/position": 120 * (1 - closed), "action/effector/position": closed}), N)
    assert not flipped.state_mask[:, 14].any()
    assert any("near-constant signal" in w for w in flipped.warnings)


def test_sparse_index_must_be_increasing_and_inside_the_episode():
    mapping = get_robot_mapping("agibot_g1")
    vals = np.zeros((3, 14))
    _, problems = assemble(mapping, raw(**{"action/joint/position": vals, "action/joint/index": np.array([2, 1, 5])}), N)
    assert any("action/joint/index: frame indices must be strictly increasing: entry 1 is 1 after 2" in p for p in problems)
    _, problems = assemble(mapping, raw(**{"action/joint/position": vals, "action/joint/index": np.array([2, 5, 10])}), N)
    assert any("action/joint/index: frame indices 2..10 are outside the episode's frames [0, 10)" in p for p in problems)
    _, problems = assemble(mapping, raw(**{"action/joint/position": vals}), N)
    assert any("3 rows < 10 frames and action/joint/index is missing" in p for p in problems)


# action parts of agibot_g1 with an index field: (position field, index field, width, slots of column 0)
INDEXED_PARTS = [
    ("action/joint/position", "action/joint/index", 14, "arm0_joint0"),
    ("action/effector/position", "action/effector/index", 2, "gripper_0"),
    ("action/head/position", "action/head/index", 2, "head_yaw"),
    ("action/waist/position", "action/waist/index", 2, "torso_pitch"),
]


def _part_values(width: int, rows: int, rng) -> np.ndarray:
    return rng.uniform(0.1, 0.9, (rows, width))  # inside every slot's limits (rad, closed ratio, m)


@pytest.mark.parametrize("seed", range(8))
def test_index_faults_are_named_for_what_they_are(seed):
    """Issue 26 §4, as a class: for several parts and sizes, a sparse index that is not increasing
    and one that is increasing but out of range give different, correct reasons."""
    rng = np.random.default_rng(seed)
    field, index_field, width, _ = INDEXED_PARTS[seed % len(INDEXED_PARTS)]
    n = int(rng.integers(8, 60))
    m = int(rng.integers(3, n))
    index = np.sort(rng.choice(n, m, replace=False))
    mapping = get_robot_mapping("agibot_g1")
    base = {field: _part_values(width, m, rng)}
    k = int(rng.integers(1, m))
    swapped = index.copy()
    swapped[k], swapped[k - 1] = swapped[k - 1], swapped[k]
    past = index + (n - index[-1]) + int(rng.integers(0, 5))  # increasing, the last entry >= n
    below = index - index[0] - 1 - int(rng.integers(0, 3))  # increasing, the first entry < 0
    for bad, reason in (
        (swapped, f"{index_field}: frame indices must be strictly increasing: entry {k} is {swapped[k]} after {swapped[k - 1]}"),
        (past, f"{index_field}: frame indices {past[0]}..{past[-1]} are outside the episode's frames [0, {n})"),
        (below, f"{index_field}: frame indices {below[0]}..{below[-1]} are outside the episode's frames [0, {n})"),
    ):
        arrays, problems = assemble(mapping, lambda key, d={**base, index_field: bad}: _with_state(d, n).get(key), n)
        text = " ".join(problems + arrays.warnings)
        assert reason in text, text
        assert "within [0," not in text


def _with_state(fields: dict, n: int) -> dict:
    t = np.linspace(0, 1, n)
    return {"state/joint/position": np.tile(np.linspace(-1, 1, 14), (n, 1)), "state/effector/position": np.stack([120 * t, 120 * t[::-1]], axis=1),
            "action/joint/position": np.tile(np.linspace(-0.5, 0.5, 14), (n, 1)), "action/effector/position": np.stack([t, t[::-1]], axis=1),
            **fields}


@pytest.mark.parametrize("seed", range(8))
def test_frame_aligned_rows_with_an_index_past_the_frames_are_used_row_by_row(seed):
    """Issue 26 §4: one row per frame and an index of as many strictly increasing entries whose
    values run past the frames (real A2D: 554 rows, 0..570 with gaps): rows used as they are, a
    warning says the index was not used; the same index beside fewer rows stays an error."""
    rng = np.random.default_rng(100 + seed)
    field, index_field, width, slot = INDEXED_PARTS[seed % len(INDEXED_PARTS)]
    n = int(rng.integers(10, 80))
    extra = int(rng.integers(1, 20))
    index = np.sort(rng.choice(n + extra, n, replace=False))
    index[-1] = max(index[-1], n)  # runs past the frames
    values = _part_values(width, n, rng)
    arrays, problems = assemble(get_robot_mapping("agibot_g1"), lambda key: _with_state({field: values, index_field: index}, n).get(key), n)
    assert problems == []
    assert any(f"{index_field}: {n} frame indices {index[0]}..{index[-1]} run past the episode's {n} frames" in w
               and "rows are used row by row and the index is not used" in w for w in arrays.warnings), arrays.warnings
    col = S.index(slot)
    assert arrays.action_mask[:, col].all()  # every frame supervised: the index did not mask a prefix
    want = values[:, 0]  # each part's listed slot reads column 0 (head: [pitch, yaw] from columns [1, 0])
    np.testing.assert_allclose(arrays.action[:, col], want, atol=1e-6)
    _, problems = assemble(get_robot_mapping("agibot_g1"), lambda key: _with_state({field: values[: n // 2], index_field: index[: n // 2] + n}, n).get(key), n)
    if slot in ("head_yaw", "torso_pitch"):  # optional entries: masked with the reason
        assert not problems
    else:
        assert any("are outside the episode's frames" in p for p in problems), problems


@pytest.mark.parametrize("state_entries", [["arm"], ["arm", "finger"]])
def test_an_empty_action_list_is_derived_from_the_next_state(state_entries):
    """Issue 26 §2.4: `action: []` + action_from: next_state + derive_missing_actions: true derives
    action[t] = state[t+1] for every state entry (it wrote no action at all)."""
    from rhinovla_data.contract.mapping import parse_robot_mapping

    state = [
        {"name": "arm", "sources": [{"field": "joints", "index": [0, 1]}], "slots": ["arm0_joint0", "arm0_joint1"], "unit": "rad"},
        {"name": "finger", "sources": [{"field": "grip", "index": [0]}], "slots": ["gripper_0"], "unit": "closed_ratio"},
    ]
    doc = {"robot": "derived", "instance_id": 91, "converter": "test", "slot_schema_version": 1, "fps": 10,
           "action_from": "next_state", "derive_missing_actions": True,
           "state": [e for e in state if e["name"] in state_entries], "action": [], "views": []}
    mapping = parse_robot_mapping(doc, "derived.yaml")
    n = 12
    rng = np.random.default_rng(len(state_entries))
    fields = {"joints": rng.uniform(-1, 1, (n, 2)), "grip": rng.uniform(0, 1, (n, 1))}
    arrays, problems = assemble(mapping, fields.get, n)
    assert problems == []
    for name, cols, field in (("arm", [S.index("arm0_joint0"), S.index("arm0_joint1")], "joints"), ("finger", [S.index("gripper_0")], "grip")):
        if name not in state_entries:
            assert not arrays.action_mask[:, cols].any()
            continue
        np.testing.assert_allclose(arrays.action[:-1, cols], fields[field][1:], atol=1e-6)
        assert arrays.action_mask[:-1, cols].all() and not arrays.action_mask[-1, cols].any()
        assert any(f"action[{name}]: the mapping lists no action (action: [])" in w for w in arrays.warnings)
    assert [d["entry"] for d in arrays.checks["derived_actions"]] == state_entries


def _named_mapping():
    from rhinovla_data.contract.mapping import parse_robot_mapping

    doc = {
        "robot": "named", "instance_id": 90, "converter": "test", "slot_schema_version": 1, "fps": 30,
        "state": [
            {"name": "arm", "sources": [{"field": "observation.state", "subfield": "left_arm", "index": [0, 1]}],
             "slots": ["arm0_joint0", "arm0_joint1"], "unit": "rad"},
            {"name": "finger", "sources": [{"field": "/joint_states/position", "names": ["finger_joint"]}],
             "slots": ["gripper_0"], "unit": "m", "conversion": {"kind": "closed_ratio", "open": 0.04, "closed": 0.0}},
        ],
        "action": [],
        "views": [{"camera": "cam", "source": "cam", "role": "head", "modality": "rgb"}],
    }
    return parse_robot_mapping(doc, "named.yaml")


def test_sources_select_columns_by_subfield_and_by_name_wherever_they_sit():
    state = np.arange(N * 5, dtype=float).reshape(N, 5) / 100  # left_arm lives in columns 3-4 of this archive
    joints = np.stack([np.full(N, 0.3), np.full(N, 0.01)], axis=1)  # JointState order: other, finger_joint
    fields = {"observation.state": state, "/joint_states/position": joints}
    arrays, problems = assemble(
        _named_mapping(),
        fields.get,
        N,
        subfields=lambda f, sub: {"left_arm": [3, 4]}.get(sub) if f == "observation.state" else None,
        names=lambda f, sub: ["other", "finger_joint"] if f == "/joint_states/position" else None,
    )
    assert problems == []
    np.testing.assert_allclose(arrays.state[:, [0, 1]], state[:, [3, 4]], atol=1e-6)
    np.testing.assert_allclose(arrays.state[:, 14], 0.75, atol=1e-6)  # 0.01 m of a 0.04 m stroke open -> 0.75 closed


def test_a_missing_subfield_or_column_name_is_a_problem_naming_what_exists():
    fields = {"observation.state": np.zeros((N, 5)), "/joint_states/position": np.zeros((N, 1))}
    _, problems = assemble(
        _named_mapping(), fields.get, N, subfields=lambda f, sub: None, names=lambda f, sub: ["wrist"]
    )
    assert "field observation.state: no sub-field 'left_arm' in the source's field descriptions" in problems
    assert "field /joint_states/position: no column named 'finger_joint' (has: wrist)" in problems


def test_each_field_is_read_once_per_episode_with_the_same_slots(monkeypatch):
    """Entries that read parts of one field (the AgiBot arms: both halves of state/joint/position)
    get it from one read; the slots are those of a getter read every time."""
    import rhinovla_data.write.assemble as assemble_module

    fields = raw()
    calls: list[str] = []

    def counted(key):
        calls.append(key)
        return fields(key)

    once, _ = assemble(get_robot_mapping("agibot_g1"), counted, N)
    monkeypatch.setattr(assemble_module.functools, "cache", lambda get: get)  # every read reaches the getter
    again, _ = assemble(get_robot_mapping("agibot_g1"), fields, N)
    assert sorted(calls) == sorted(set(calls)) and "state/joint/position" in calls
    for name in ("state", "action", "state_mask", "action_mask"):
        assert np.array_equal(getattr(once, name), getattr(again, name))
