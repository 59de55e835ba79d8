"""Scratch directories (issue 17 item 9): gone after the run, after an error, and after SIGKILL
(removed by the next run), never while their owner lives."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap

import pytest

import rhinovla_data.contract.scratch as scratch


def names(root):
    return sorted(p.name for p in root.iterdir())


def test_removed_on_exit_and_on_error(tmp_path):
    with scratch.scratch_dir("a", tmp_path) as d:
        (d / "f").write_text("x")
        assert sorted(names(tmp_path)) == sorted([d.name, d.name + ".owner"])
    assert names(tmp_path) == []
    with pytest.raises(ValueError), scratch.scratch_dir("b", tmp_path) as d:
        (d / "f").write_text("x")
        raise ValueError
    assert names(tmp_path) == []


def owner(tmp_path, body: str) -> subprocess.Popen:
    code = f"import sys, time\nimport rhinovla_data.contract.scratch as s\np = s.make_scratch('x y/z', {str(tmp_path)!r})\n"
    code += "(p / 'big').write_bytes(b'0' * 4096)\nprint(p, flush=True)\n" + textwrap.dedent(body)
    return subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)


def test_a_killed_owners_directory_goes_with_the_next_one_a_live_owners_stays(tmp_path, monkeypatch):
    monkeypatch.setattr(scratch, "GRACE_S", 0.0)
    live, killed = owner(tmp_path, "time.sleep(60)"), owner(tmp_path, "time.sleep(60)")
    try:
        live_dir, killed_dir = live.stdout.readline().strip(), killed.stdout.readline().strip()
        assert os.path.basename(killed_dir).startswith("rhinovla-x_y_z-")
        killed.send_signal(signal.SIGKILL)
        killed.wait()
        assert os.path.isdir(killed_dir)  # nothing in-process can remove it
        with scratch.scratch_dir("next", tmp_path) as d:
            assert not os.path.exists(killed_dir) and not os.path.exists(killed_dir + ".owner")
            assert os.path.isdir(live_dir)
            assert sorted(names(tmp_path)) == sorted([os.path.basename(live_dir), os.path.basename(live_dir) + ".owner", d.name, d.name + ".owner"])
    finally:
        live.kill()
        live.wait()


def test_an_owner_that_exits_without_removing_its_directory_removes_it_at_exit(tmp_path):
    p = owner(tmp_path, "sys.exit(3)")  # e.g. an error path that never closed the object owning it
    assert p.stdout.readline().strip() and p.wait() == 3
    assert names(tmp_path) == []


def test_a_fresh_unlocked_owner_file_is_left_alone(tmp_path):
    (tmp_path / "rhinovla-new-12345678").mkdir()
    (tmp_path / "rhinovla-new-12345678.owner").write_text("")  # its creator is between mkstemp and flock
    assert scratch.sweep_stale(tmp_path) == []
    assert names(tmp_path) == ["rhinovla-new-12345678", "rhinovla-new-12345678.owner"]
