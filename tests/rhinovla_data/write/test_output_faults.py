"""Where a conversion writes, and what stops it there, is named (issue 29 section 2).

Classes, each with several members: an --out that cannot be the output (a dangling symlink, a
symlink loop, a symlink to a directory, a file, a path under a file); a lock file that cannot be
created (EACCES, EPERM, EROFS); a plan.json of an interrupted run that cannot be read (truncated,
not JSON, not UTF-8, not a plan); a write that fails for lack of space or a size limit (ENOSPC,
EDQUOT, EFBIG injected while writing shards, while merging and while writing the plan, with and
without --overwrite; and one real EFBIG from RLIMIT_FSIZE in a subprocess). Raw inputs:
converters/fixtures/agibot.py (AgiBot World Beta layout).
"""

from __future__ import annotations

import contextlib
import errno
import os
import subprocess
import sys
from pathlib import Path

import pytest

import rhinovla_data.write.shards as shards
from converters.agibot import convert
from converters.fixtures.agibot import small_episode, write_raw_tree
from rhinovla_cli.convert import main as convert_main
from rhinovla_data.check.validate import validate_dataset
from rhinovla_data.contract.errors import RhinoVLAError
from rhinovla_data.write.shards import RunOptions

REPO = Path(__file__).resolve().parents[3]
EPISODES = [small_episode(7400 + i, n_frames=6) for i in range(4)]


@pytest.fixture(scope="module")
def raw(tmp_path_factory):
    return write_raw_tree(tmp_path_factory.mktemp("of") / "raw", EPISODES)


@pytest.fixture(scope="module")
def old_dataset(raw, tmp_path_factory):
    """A valid dataset of the first episode (what --overwrite would replace), copied per test."""
    out = tmp_path_factory.mktemp("old") / "old"
    convert(raw, out, options=RunOptions(progress=False), episodes=[str(EPISODES[0].episode_id)])
    return out


def _copy(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst)
    return dst


OUT_KINDS = {
    "dangling symlink": lambda p: p.symlink_to(p.parent / "nowhere"),
    "symlink loop": lambda p: p.symlink_to(p),
    "symlink to a directory": lambda p: (p.parent / "real").mkdir() or p.symlink_to(p.parent / "real"),
}


@pytest.mark.parametrize("kind", list(OUT_KINDS))
@pytest.mark.parametrize("overwrite", [False, True])
def test_an_out_that_is_a_symlink_is_refused_before_writing(raw, tmp_path, capsys, kind, overwrite):
    out = tmp_path / "out"
    OUT_KINDS[kind](out)
    argv = ["agibot", str(raw), "--out", str(out), "--quiet", *(["--overwrite"] if overwrite else [])]
    assert convert_main(argv) == 2
    err = capsys.readouterr().err
    assert f"--out {out}: is a symbolic link" in err and "Traceback" not in err
    assert out.is_symlink() and sorted(p.name for p in tmp_path.iterdir()) == sorted(["out", *(["real"] if "directory" in kind else [])])


@pytest.mark.parametrize("where", ["a file", "under a file", "under a symlink loop"])
def test_an_out_that_cannot_be_a_directory_is_named(raw, tmp_path, capsys, where):
    (tmp_path / "f").write_text("x")
    (tmp_path / "loop").symlink_to(tmp_path / "loop")
    out = {"a file": tmp_path / "f", "under a file": tmp_path / "f" / "out", "under a symlink loop": tmp_path / "loop" / "out"}[where]
    assert convert_main(["agibot", str(raw), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "Traceback" not in err and str(out.parent if where != "a file" else out) in err
    assert (tmp_path / "f").read_text() == "x"


@pytest.mark.parametrize("code", [errno.EACCES, errno.EPERM, errno.EROFS])
def test_a_lock_file_that_cannot_be_created_is_named(raw, tmp_path, monkeypatch, capsys, code):
    """(Injected: the suite may run as root, for whom a read-only directory is writable.)"""
    from rhinovla_data.write import lock

    real_open = os.open

    def refuse(path, flags, *a, **k):
        if str(path).endswith(".out.lock"):
            raise OSError(code, os.strerror(code), str(path))
        return real_open(path, flags, *a, **k)

    monkeypatch.setattr(lock.os, "open", refuse)
    assert convert_main(["agibot", str(raw), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert f"{tmp_path / '.out.lock'}: cannot create the output's lock file ({os.strerror(code)}); {tmp_path} must be writable" in err
    assert not (tmp_path / "out").exists() and not (tmp_path / ".out.work").exists()


def test_a_read_only_parent_is_named_for_a_user_without_root(raw, tmp_path, capsys):
    if os.geteuid() == 0:
        pytest.skip("root writes into read-only directories; the injected test above covers the code")
    parent = tmp_path / "ro"
    parent.mkdir()
    parent.chmod(0o555)
    try:
        assert convert_main(["agibot", str(raw), "--out", str(parent / "out"), "--quiet"]) == 2
        assert "cannot create the output's lock file (Permission denied)" in capsys.readouterr().err
    finally:
        parent.chmod(0o755)


PLANS = {
    "truncated": b'{"format": "rhinovla-plan/1", "robot": "agi',
    "not JSON": b"shard_size = 2\n",
    "not UTF-8": b'{"format": "rhinovla-plan/1", "robot": "\xff"}',
    "not a plan": b'["rhinovla-plan/1"]',
    "empty": b"",
}


@pytest.mark.parametrize("damage", list(PLANS))
def test_resume_over_a_plan_that_cannot_be_read_is_named(raw, tmp_path, monkeypatch, damage):
    out = tmp_path / "out"
    calls = []
    real = shards._merge

    def stop(*a, **k):  # an interrupted run: the shards are finished, the merge never ran
        calls.append(1)
        raise KeyboardInterrupt

    monkeypatch.setattr(shards, "_merge", stop)
    with pytest.raises(KeyboardInterrupt):
        convert(raw, out, options=RunOptions(shard_size=2, progress=False))
    monkeypatch.setattr(shards, "_merge", real)
    plan = tmp_path / ".out.work" / "plan.json"
    plan.write_bytes(PLANS[damage])
    with pytest.raises(RhinoVLAError) as err:
        convert(raw, out, options=RunOptions(shard_size=2, progress=False, resume=True))
    msg = str(err.value)
    assert msg.startswith(f"{plan}: ") and "--resume cannot reuse them safely" in msg and f"Delete {tmp_path / '.out.work'}" in msg
    assert (tmp_path / ".out.work" / "shards" / "shard-00000").is_dir()  # nothing was deleted for the user


DISK = {errno.ENOSPC: "no space left on the device", errno.EDQUOT: "disk quota exceeded", errno.EFBIG: "file too large"}


def _fail_with(code: int, where: str, monkeypatch) -> None:
    """Make the first write of phase `where` fail with `code` (as the OS would raise it)."""
    error = OSError(code, os.strerror(code), "/the/file")
    if where == "shard":
        import rhinovla_data.write.writer as writer

        real = writer.SlotDatasetWriter.write

        def write(self, ep):
            raise error

        monkeypatch.setattr(writer.SlotDatasetWriter, "write", write)
        assert real is not None
    elif where == "merge":
        def sidecar(root, *a, **k):
            raise error

        monkeypatch.setattr(shards, "write_sidecar", sidecar)
    else:  # the plan, written before any shard
        real_write = shards.write_json_atomic

        def plan(path, doc):
            if Path(path).name == "plan.json":
                raise error
            return real_write(path, doc)

        monkeypatch.setattr(shards, "write_json_atomic", plan)


@pytest.mark.parametrize("code", list(DISK))
@pytest.mark.parametrize("where", ["shard", "merge", "plan"])
@pytest.mark.parametrize("overwrite", [False, True])
def test_a_full_disk_or_a_size_limit_is_named_and_an_old_dataset_survives(raw, old_dataset, tmp_path, monkeypatch, code, where, overwrite):
    out = _copy(old_dataset, tmp_path / "out") if overwrite else tmp_path / "out"
    before = sorted(str(p.relative_to(out)) for p in out.rglob("*")) if overwrite else None
    _fail_with(code, where, monkeypatch)
    with pytest.raises(RhinoVLAError) as err:
        convert(raw, out, options=RunOptions(shard_size=2, progress=False, overwrite=overwrite))
    msg = str(err.value)
    assert f"/the/file: {DISK[code]}" in msg and "Fix: " in msg, msg
    if overwrite:
        assert f"{out}: the dataset already there was not replaced and is as it was before this run" in msg
        assert sorted(str(p.relative_to(out)) for p in out.rglob("*")) == before and validate_dataset(out).ok
    else:
        assert not out.exists()
    assert sorted(p.name for p in tmp_path.glob(".out.*") if not p.name.endswith(".work")) == []  # no half-built OUT left


def test_a_real_file_size_limit_is_named_by_the_command(raw, tmp_path):
    """RLIMIT_FSIZE makes the kernel refuse writes past 20 kB with EFBIG (Python ignores SIGXFSZ)."""
    code = ("import resource, sys; resource.setrlimit(resource.RLIMIT_FSIZE, (20000, resource.RLIM_INFINITY)); "
            "from rhinovla_cli.convert import main; sys.exit(main(sys.argv[1:]))")
    r = subprocess.run([sys.executable, "-c", code, "agibot", str(raw), "--out", str(tmp_path / "out"), "--quiet"],
                       capture_output=True, text=True, cwd=REPO, timeout=600)
    assert r.returncode == 2, r.stderr[-2000:]
    assert "file too large" in r.stderr and "ulimit -f" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "out").exists()


def _open_files_under(root: Path) -> list[str]:
    """Paths under `root` that this process holds open (its /proc/self/fd links)."""
    held = []
    for fd in Path("/proc/self/fd").iterdir():
        with contextlib.suppress(OSError):
            target = os.readlink(fd)
            if target.startswith(str(root)):
                held.append(target)
    return held


@pytest.mark.parametrize("where", ["data", "video"])
def test_a_disk_error_mid_shard_releases_the_files_it_had_open(raw, tmp_path, monkeypatch, where):
    """The file-level writer holds a dataset mp4 open per view while episodes are added: a run
    stopped by a disk error after the first episode closes and removes them with the rest."""
    from rhinovla_data.write import file_writer

    target, name = (file_writer.FileLevelDataset, "_write_data") if where == "data" else (file_writer.Mp4Concat, "append")
    real, calls = getattr(target, name), []

    def failing(self, *args, **kwargs):
        calls.append(name)
        if len(calls) == (2 if where == "data" else 4):  # the second episode's parquet rows / first view
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), "/the/file")
        return real(self, *args, **kwargs)

    monkeypatch.setattr(target, name, failing)
    out = tmp_path / "out"
    with pytest.raises(RhinoVLAError, match="/the/file: no space left on the device"):
        convert(raw, out, options=RunOptions(shard_size=4, progress=False))
    assert _open_files_under(tmp_path) == []
    assert not out.exists() and sorted(p.name for p in tmp_path.glob(".out.*") if not p.name.endswith(".work")) == []
