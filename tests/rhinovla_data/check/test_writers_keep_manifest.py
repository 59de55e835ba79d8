"""Every writer of a finished dataset leaves its integrity manifest current, so the validator never
flags a tool's own output: rhinovla-stats (recompute, --migrate, --rebuild; --export-reference and
--export-reference --mix write a copy under --out and leave the dataset's data as it was); lerobot's own edit tools (delete_episodes, split) drop it, their
outputs validate without it (with a note) once --rebuild has restored the sidecar, and --rebuild
writes a new one."""

from __future__ import annotations

import json
import shutil

import pytest
import yaml

from rhinovla_cli.stats import main as stats_main
from rhinovla_data.check.validate import validate_dataset
from rhinovla_data.contract.columns import LEGACY_MASKS
from rhinovla_data.contract.manifest import MANIFEST, check_manifest, write_manifest
from rhinovla_data.tools.migrate import rename_features


@pytest.fixture
def ds(converted, tmp_path):
    dst = tmp_path / "ds"
    shutil.copytree(converted, dst)
    return dst


def _current(root) -> None:
    assert check_manifest(root, full=True) == [], check_manifest(root, full=True)
    report = validate_dataset(root, decode_frames=False)
    assert report.ok, report.format()


@pytest.mark.parametrize("args", [[], ["--export-reference"], ["--rebuild"], ["--export-reference", "--rebuild"]])
def test_rhinovla_stats_outputs_validate_with_a_current_manifest(ds, tmp_path, args):
    before = json.loads((ds / MANIFEST).read_text())["files"]
    export = ["--horizon", "4", "--out", str(tmp_path / "ref")] if "--export-reference" in args else []
    assert stats_main([str(ds), *args, *export]) == 0
    _current(ds)
    after = json.loads((ds / MANIFEST).read_text())["files"]
    data = sorted(k for k in after if k.startswith(("data/", "videos/")))
    assert data == sorted(k for k in before if k.startswith(("data/", "videos/")))
    assert all(after[k] == before[k] for k in data)  # the export is a copy: the dataset's data files are as they were
    if export:
        assert (tmp_path / "ref" / ds.name / "meta" / "norm.json").is_file()


def test_rhinovla_stats_keeps_an_earlier_edit_elsewhere_visible(ds):
    mp4 = next((ds / "videos" / "observation.images.head_rgb").glob("chunk-*/file-*.mp4"))
    mp4.write_bytes(mp4.read_bytes()[:-10])
    assert stats_main([str(ds)]) == 0  # rewrites the sidecar and stats.json only
    report = validate_dataset(ds, decode_frames=False)
    assert [v.where for v in report.violations if v.rule == "files match the integrity manifest"] == [str(mp4.relative_to(ds))]


def test_migrate_rewrites_every_file_and_refreshes_the_manifest(ds):
    rename_features(ds, {new: old for old, new in LEGACY_MASKS.items()})  # a dataset written before the mask rename ...
    write_manifest(ds)  # ... with its manifest
    assert not validate_dataset(ds, decode_frames=False).ok
    assert stats_main([str(ds), "--migrate"]) == 0
    _current(ds)


def test_mixture_export_leaves_each_datasets_manifest_current(ds, tmp_path):
    other = tmp_path / "other"
    shutil.copytree(ds, other)
    mix = tmp_path / "mix.yaml"
    mix.write_text(yaml.safe_dump({"horizon": 4, "views": ["head_rgb"], "datasets": [
        {"name": "a", "path": str(ds)}, {"name": "b", "path": str(other)}]}))
    assert stats_main(["--export-reference", "--mix", str(mix), "--out", str(tmp_path / "ref")]) == 0
    for root in (ds, other):
        assert "valid_chunk_start" not in json.loads((root / "meta" / "info.json").read_text())["features"]  # only in the copies
        _current(root)


@pytest.mark.parametrize("edit", ["delete_episodes", "split"])
def test_lerobot_edits_validate_without_a_manifest_and_rebuild_writes_one(ds, tmp_path, edit):
    from lerobot.datasets import dataset_tools
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    src = LeRobotDataset("rhinovla/ds", root=ds, video_backend="pyav")
    if edit == "delete_episodes":
        outs = [dataset_tools.delete_episodes(src, [1], output_dir=tmp_path / "cut", repo_id="rhinovla/cut").root]
    else:
        outs = [d.root for d in dataset_tools.split_dataset(src, {"train": [0, 2], "val": [1]}, output_dir=tmp_path / "split").values()]
    for out in outs:
        assert not (out / MANIFEST).exists()  # lerobot writes a new dataset: our files are gone ...
        report = validate_dataset(out, decode_frames=False)
        assert any(MANIFEST in n for n in report.notes)  # ... a missing manifest is a note, not a violation
        assert "files match the integrity manifest" not in report.failed_rules
        assert stats_main([str(out), "--rebuild"]) == 0
        report = validate_dataset(out, full=True)
        assert report.ok, report.format()
        assert check_manifest(out, full=True) == []
