"""The validator's statistics comparison tolerates float32 rounding and still catches real edits
(issue 28 item 7): the sidecar's norm stats and lerobot's meta/stats.json written through float32
arrays (what a torch pipeline holds, written back by lerobot's own `write_stats`) stay valid, as
do values 1e-6 relative off; edits of 1e-4 of the data's scale are violations."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from converters.fixtures.tamper import reseal
from rhinovla_data.check.validate import validate_dataset

STATS_RULES = {"norm stats match the data", "stats.json mask-aware", "norm stats over active slots", "image stats.json matches meta/episodes"}


@pytest.fixture
def ds(converted, tmp_path):
    dst = tmp_path / "ds"
    shutil.copytree(converted, dst)
    return dst


def stats_rules(root) -> set[str]:
    return set(validate_dataset(root, decode_frames=False).failed_rules) & STATS_RULES


def _map_floats(x, fn):
    if isinstance(x, list):
        return [_map_floats(v, fn) for v in x]
    if isinstance(x, dict):
        return {k: v if k == "count" else _map_floats(v, fn) for k, v in x.items()}
    return fn(x) if isinstance(x, float) else x


def test_statistics_passed_through_float32_by_lerobot_stay_valid(ds):
    import torch
    from lerobot.datasets.io_utils import load_stats, write_stats

    stats = load_stats(ds)  # lerobot's own reader ...
    as32 = {k: {s: torch.as_tensor(v, dtype=torch.float32) for s, v in block.items()} for k, block in stats.items()}
    write_stats(as32, ds)  # ... and writer, from float32 tensors
    side = ds / "meta" / "rhinovla.json"
    doc = json.loads(side.read_text())
    doc["norm_stats"] = _map_floats(doc["norm_stats"], lambda v: float(np.float32(v)))
    side.write_text(json.dumps(doc))
    written = json.loads((ds / "meta" / "stats.json").read_text())["observation.state"]["mean"]
    assert any(float(np.float32(v)) == v and v != float(round(v, 6)) for v in written)  # float32 values, not the float64 ones
    reseal(ds)
    assert stats_rules(ds) == set()


@pytest.mark.parametrize("rel", [1e-6, -1e-6, 1.5e-6])
def test_values_a_float32_rounding_off_stay_valid(ds, rel):
    for name in ("rhinovla.json", "stats.json"):
        path = ds / "meta" / name
        doc = json.loads(path.read_text())
        block = doc["norm_stats"] if name == "rhinovla.json" else doc
        block = _map_floats(block, lambda v: v * (1 + rel))
        if name == "rhinovla.json":
            doc["norm_stats"] = block
        else:
            doc = block
        path.write_text(json.dumps(doc))
    reseal(ds)
    assert stats_rules(ds) == set()


@pytest.mark.parametrize("where,kind,stat,slot_from", [
    ("rhinovla.json", "state", "mean", 0), ("rhinovla.json", "action", "std", 1), ("rhinovla.json", "state", "q99", 2),
    ("stats.json", "observation.state", "mean", 0), ("stats.json", "action", "q01", 1), ("stats.json", "action", "max", 2),
])
def test_real_edits_are_still_violations(ds, where, kind, stat, slot_from):
    path = ds / "meta" / where
    doc = json.loads(path.read_text())
    block = doc["norm_stats"]["0"][kind] if where == "rhinovla.json" else doc[kind]
    values = block[stat]
    mins, maxs = block["min"], block["max"]
    active = [d for d, v in enumerate(values) if v is not None and mins[d] is not None and max(abs(mins[d]), abs(maxs[d])) > 0]
    d = active[slot_from * 3 % len(active)]
    values[d] += 1e-4 * max(abs(mins[d]), abs(maxs[d]))  # 50x the float32 tolerance of the slot's scale
    path.write_text(json.dumps(doc))
    reseal(ds)
    found = stats_rules(ds)
    assert found & {"norm stats match the data", "stats.json mask-aware"}, found


def test_a_float32_summation_error_at_the_datas_scale_stays_valid(ds):
    """A mean summed in float32 is off by ~1e-7 of the values' magnitude, whatever the mean: for
    a slot whose mean is nearer 0 than its values that is more than 1e-6 relative (what the old
    comparison allowed)."""
    path = ds / "meta" / "rhinovla.json"
    doc = json.loads(path.read_text())
    block = doc["norm_stats"]["0"]["state"]
    scale = [max(abs(a), abs(b)) if a is not None else 0 for a, b in zip(block["min"], block["max"], strict=True)]
    inside = [d for d, s in enumerate(scale) if s > 0 and abs(block["mean"][d]) < 0.5 * s]
    assert inside  # slots whose mean is well inside their range: the offset below is > 2e-6 relative there
    for d, s in enumerate(scale):
        if s:
            block["mean"][d] += 1e-6 * s
    path.write_text(json.dumps(doc))
    reseal(ds)
    assert stats_rules(ds) == set()
