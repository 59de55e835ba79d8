"""A finished dataset tampered with after conversion is named by rule (issue 29 section 1).

Every kind of converters/fixtures/tamper.py (data rows, column types, language rows, pictures,
another camera's mp4, resolution, frame order, image statistics, info.json's video declaration,
the sidecar's view map, mapping document and schema sha256, task and sub-task text, duplicate
sources, file indices) is generated in several members (another file, field, view or episode):

- the integrity manifest names the edited file (sizes and meta/ bytes by default, every byte
  with --full), and the validator reports it under "files match the integrity manifest";
- with the manifest rewritten over the edit (or absent, as after a lerobot edit), the
  consistency rule of the kind still names it.

The first member of each kind runs by default; every member with -m slow.
"""

from __future__ import annotations

import shutil

import pytest

from converters.fixtures.tamper import KINDS, MEMBERS, reseal
from rhinovla_data.check.validate import validate_dataset
from rhinovla_data.contract.manifest import MANIFEST, check_manifest

INTEGRITY = "files match the integrity manifest"
CASES = [pytest.param(kind, m, marks=[pytest.mark.slow] if m != i % MEMBERS else [], id=f"{kind}-{m}")
         for i, kind in enumerate(KINDS) for m in range(MEMBERS)]


@pytest.fixture
def ds(converted, tmp_path):
    dst = tmp_path / "ds"
    shutil.copytree(converted, dst)
    return dst


def test_the_untampered_dataset_is_valid_in_every_mode(converted):
    for kw in ({"decode_frames": False}, {}, {"full": True}):
        report = validate_dataset(converted, **kw)
        assert report.ok, report.format()
        assert not any(MANIFEST in n for n in report.notes)
    assert check_manifest(converted, full=True) == []


@pytest.mark.parametrize("kind,member", CASES)
def test_each_tampering_is_named_by_the_manifest_and_by_its_consistency_rule(ds, kind, member):
    t = KINDS[kind](ds, member)
    named_full = {m.where for m in check_manifest(ds, full=True)}
    assert t.file in named_full, (t, named_full)
    named = {m.where for m in check_manifest(ds)}
    if t.size_changes or t.file.startswith("meta/"):
        assert t.file in named, (t, named)
    reseal(ds)  # the manifest no longer sees it: the data's own consistency must
    report = validate_dataset(ds, full=t.full, decode_frames=False)
    assert t.rules <= set(report.failed_rules), (t, report.format())
    assert INTEGRITY not in report.failed_rules


@pytest.mark.parametrize("kind,member", [("swap_rows", 1), ("invert_colours", 0), ("view_map", 2)])
def test_the_validator_reports_the_manifest_rule(ds, kind, member):
    t = KINDS[kind](ds, member)
    report = validate_dataset(ds, full=True)
    assert INTEGRITY in report.failed_rules and t.rules <= set(report.failed_rules)
    assert any(v.rule == INTEGRITY and v.where == t.file for v in report.violations), report.format()


@pytest.mark.parametrize("member", [0, 2])
def test_two_swapped_frames_are_named_by_the_manifest(ds, member):
    """Two frames swapped (across episodes or inside one) keep the pixel statistics within an
    encoder's loss: the manifest names the file (its size moved with the re-encode; --full: its hash)."""
    t = KINDS["swap_frames"](ds, member)
    assert t.rules == frozenset()
    report = validate_dataset(ds, full=True)
    assert any(v.rule == INTEGRITY and v.where == t.file for v in report.violations), report.format()
