"""rhinovla-validate finds every contract violation in a dataset, and passes a clean one."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from converters.agibot import convert as convert_tree
from converters.fixtures.agibot import small_episode as small
from converters.fixtures.agibot import write_raw_tree
from rhinovla_cli.validate import main as validate_main
from rhinovla_data.tools.validate import validate_dataset


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("validate")
    raw = write_raw_tree(tmp / "raw", [small(5001), small(5002)])
    convert_tree(raw, tmp / "clean")
    return tmp / "clean"


@pytest.fixture
def copy(clean, tmp_path):
    dst = tmp_path / "ds"
    shutil.copytree(clean, dst)
    return dst


def rewrite_column(root, column, fn):
    f = next((root / "data").glob("chunk-*/file-*.parquet"))
    table = pq.read_table(f)
    arr = np.array(table.column(column).to_pylist())
    arr = fn(arr)
    field = table.schema.field(column)
    table = table.set_column(table.schema.get_field_index(column), field, pa.array(arr.tolist(), type=field.type))
    pq.write_table(table, f)


def rules(report):
    return {v.rule for v in report.violations}


def test_a_clean_conversion_is_valid(clean, capsys):
    report = validate_dataset(clean)
    assert report.ok, report.format()
    assert validate_main([str(clean)]) == 0
    assert "VALID" in capsys.readouterr().out


def test_masked_slot_with_a_value_is_a_leak(copy, capsys):
    def leak(a):
        a[3, 20] = 0.5  # hand slot, masked for a gripper robot
        return a

    rewrite_column(copy, "action", leak)
    report = validate_dataset(copy)
    assert rules(report) == {"masked slots hold zero"}
    v = report.violations[0]
    assert v.where == "episode 0 frame 3 action[D20 hand0_index_abd rad]" and "carries 0.5" in v.detail
    assert validate_main([str(copy)]) == 1
    assert "INVALID" in capsys.readouterr().out


def test_reserved_active_gripper_out_of_range_nan_and_limits(copy):
    def mask(a):
        a[0, 65] = True
        return a

    def values(a):
        a[1, 14] = 1.5  # gripper closed ratio > 1
        a[2, 3] = np.nan
        a[4, 50] = 7.0  # head yaw beyond pi
        return a

    rewrite_column(copy, "mask.state", mask)
    rewrite_column(copy, "observation.state", values)
    report = validate_dataset(copy, decode_frames=False)
    assert {"reserved slots masked", "grippers in [0, 1]", "active slots finite", "values inside slot limits"} <= rules(report)
    text = report.format()
    assert "episode 0 frame 1 state[D14 gripper_0 closed_ratio]: closed ratio 1.5" in text
    assert "episode 0 frame 0 state[D65 reserved_65 none]: reserved slot is marked active" in text
    assert "norm stats over active slots" in rules(report)  # counts no longer match the sidecar


def test_missing_sidecar_and_view_map_mismatch(copy):
    side = copy / "meta" / "rhinovla.json"
    doc = json.loads(side.read_text())
    doc["view_map"]["observation.images.front_rgb"] = doc["view_map"].pop("observation.images.head_rgb")
    side.write_text(json.dumps(doc))
    report = validate_dataset(copy, decode_frames=False)
    text = report.format()
    assert "view map matches video features" in rules(report)
    assert "observation.images.front_rgb: no such video feature" in text
    assert "features.observation.images.head_rgb: video feature missing from the sidecar view map" in text
    side.unlink()
    report = validate_dataset(copy, decode_frames=False)
    assert "sidecar present and matching" in rules(report)


def test_a_real_lerobot_dataset_that_is_not_in_the_slot_contract(real_data):
    report = validate_dataset(real_data / "lerobot_v30_so101")
    text = report.format()
    assert "loadable by LeRobotDataset" not in rules(report)  # lerobot reads it fine
    assert "meta/info.json features.mask.state: missing" in text
    assert "features.observation.state: dtype float32 shape [6], expected float32 [72]" in text
    assert "features.observation.images.wrist: 'observation.images.wrist' is not observation.images.{role}_{modality}" in text
    assert "sidecar present and matching" in rules(report)


def test_counts_are_exact_when_more_violations_exist_than_are_listed(copy):
    def leak(a):
        a[:, 20] = 0.25  # every frame of a masked hand slot
        return a

    rewrite_column(copy, "action", leak)
    report = validate_dataset(copy, decode_frames=False)
    n = report.frames
    assert report.counts["masked slots hold zero"] == n
    assert sum(v.rule == "masked slots hold zero" for v in report.violations) == 5
    assert f"({n} violation(s))" in report.format() and f"... and {n - 5} more" in report.format()
