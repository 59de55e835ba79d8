"""Faults during the merge (issue 17 item 9): a named error, nothing half-built left beside OUT,
the converted shards kept, and `--resume` finishing the run."""

from __future__ import annotations

import errno
import os

import pytest

import rhinovla_data.write.shards as shards
from converters.agibot import convert
from converters.fixtures.agibot import small_episode, write_raw_tree
from rhinovla_data.contract.errors import RhinoVLAError
from rhinovla_data.check.validate import validate_dataset
from rhinovla_data.write.shards import RunOptions

EPISODES = [small_episode(7100 + i, n_frames=8) for i in range(4)]


@pytest.fixture(scope="module")
def raw(tmp_path_factory):
    return write_raw_tree(tmp_path_factory.mktemp("mf") / "raw", EPISODES)


def leftovers(parent, name="out"):
    return sorted(p.name for p in parent.glob(f".{name}.*") if not p.name.endswith((".work", ".lock")))


def test_a_full_disk_during_the_merge_is_named_and_resume_finishes(raw, tmp_path, monkeypatch):
    out = tmp_path / "out"
    real = shards.write_sidecar

    def full(root, *a, **k):
        (root / "meta" / "filler.bin").write_bytes(b"x" * 1024)  # what a real full disk leaves: a half-built OUT
        raise OSError(errno.ENOSPC, "No space left on device", str(root / "meta" / "rhinovla.json"))

    monkeypatch.setattr(shards, "write_sidecar", full)
    opts = RunOptions(shard_size=2, progress=False)
    with pytest.raises(RhinoVLAError) as err:
        convert(raw, out, options=opts)
    msg = str(err.value)
    assert "rhinovla.json: no space left on the device while merging the finished shards into out" in msg
    assert f"df -h {tmp_path}" in msg and "--resume" in msg and str(tmp_path / ".out.work") in msg
    assert not out.exists() and leftovers(tmp_path) == []  # the half-built OUT does not hold the space
    assert sorted(p.name for p in (tmp_path / ".out.work" / "shards").iterdir()) == ["shard-00000", "shard-00001"]

    monkeypatch.setattr(shards, "write_sidecar", real)  # space freed
    summary = convert(raw, out, options=RunOptions(shard_size=2, progress=False, resume=True))
    assert summary.resumed_shards == 2 and summary.episodes == len(EPISODES)
    assert validate_dataset(out).ok
    assert leftovers(tmp_path) == [] and not (tmp_path / ".out.work").exists()


def test_a_refused_replace_keeps_the_old_dataset_and_names_the_path(raw, tmp_path, monkeypatch):
    out = tmp_path / "out"
    convert(raw, out, options=RunOptions(progress=False), episodes=[str(EPISODES[0].episode_id)])
    before = sorted(str(p.relative_to(out)) for p in out.rglob("*"))
    real_rename = os.rename

    def no_perm(src, dst, *a, **k):
        if os.fspath(src) == str(out):  # moving the old OUT aside: the parent is not ours to change
            raise PermissionError(errno.EPERM, "Operation not permitted", str(src))
        return real_rename(src, dst, *a, **k)

    monkeypatch.setattr(os, "rename", no_perm)
    opts = RunOptions(shard_size=2, progress=False, overwrite=True)
    with pytest.raises(RhinoVLAError, match=rf"{out}: operation not permitted while merging the finished shards into out\. "
                       rf"Fix: make {out} writable"):
        convert(raw, out, options=opts)
    assert sorted(str(p.relative_to(out)) for p in out.rglob("*")) == before and validate_dataset(out).ok
    assert leftovers(tmp_path) == []

    monkeypatch.setattr(os, "rename", real_rename)
    summary = convert(raw, out, options=RunOptions(shard_size=2, progress=False, overwrite=True, resume=True))
    assert summary.resumed_shards == 2 and summary.episodes == len(EPISODES) and validate_dataset(out).ok


def test_an_interrupted_merge_is_cleaned_up_and_resume_completes(raw, tmp_path, monkeypatch):
    """Ctrl-C in the merge removes the half-built OUT; one left by SIGKILL goes on the next run."""
    out = tmp_path / "out"

    def interrupt(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(shards, "write_sidecar", interrupt)
    with pytest.raises(KeyboardInterrupt):
        convert(raw, out, options=RunOptions(shard_size=2, progress=False))
    assert leftovers(tmp_path) == []
    monkeypatch.undo()
    killed = tmp_path / ".out.partial-0badf00d"  # what SIGKILL in the merge leaves (nothing in-process can remove it)
    (killed / "data").mkdir(parents=True)
    (killed / "data" / "file-000.parquet").write_bytes(b"half")
    summary = convert(raw, out, options=RunOptions(shard_size=2, progress=False, resume=True))
    assert summary.resumed_shards == 2 and validate_dataset(out).ok
    assert leftovers(tmp_path) == []
