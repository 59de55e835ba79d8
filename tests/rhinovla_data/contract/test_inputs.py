"""User-given paths that are not one regular UTF-8 / JSON file are refused by name (issue 29 sections 2 and 4).

The class: every reader that opens a path the user gave (robot YAML, mixture YAML, HDF5, task_info
and the other JSON metadata, mp4, image, parquet, archive) meets a FIFO, a directory, a device, a
socket, a dangling symlink or a symlink loop; and every JSON source meets bytes that are not UTF-8
or text that is not JSON. Each member must end in a named error, never a hang or a traceback.
Raw inputs: converters/fixtures/agibot.py (AgiBot World Beta layout) and fixtures/lerobot.py.
"""

from __future__ import annotations

import json
import os
import re
import socket
import threading
from collections.abc import Callable
from pathlib import Path

import pytest

from rhinovla_data.contract.errors import RhinoVLAError, SchemaError
from rhinovla_data.contract.inputs import InputError, read_json, read_jsonl, read_text, require_regular
from rhinovla_data.contract.schema import load_yaml

KINDS = ("fifo", "directory", "char device", "socket", "dangling symlink", "symlink loop")
EXPECT = {
    "fifo": "is a FIFO (named pipe)",
    "directory": "is a directory",
    "char device": "is a character device",
    "socket": "is a socket",
    "dangling symlink": "is a dangling symbolic link",
    "symlink loop": "unreadable (Too many levels of symbolic links)",
}


@pytest.fixture(autouse=True)
def _no_reader_blocked_on_a_fifo():
    """Every test here: no code opened a FIFO it was given (it would have hung without _unblock_later)."""
    before = len(UNBLOCKED)
    yield
    assert UNBLOCKED[before:] == [], f"a reader blocked opening {UNBLOCKED[before:]}: check the path is a regular file first"


def make(kind: str, path: Path) -> Path:
    """Put a non-regular `kind` at `path` (removing what is there)."""
    if path.is_symlink() or path.is_file():
        path.unlink()
    path.parent.mkdir(parents=True, exist_ok=True)
    if kind == "fifo":
        os.mkfifo(path)
        _unblock_later(path)
    elif kind == "directory":
        path.mkdir()
    elif kind == "char device":
        path.symlink_to("/dev/null")  # a device node needs root's mknod; the link resolves to one
    elif kind == "socket":
        s = socket.socket(socket.AF_UNIX)
        s.bind(str(path))
        s.close()
    elif kind == "dangling symlink":
        path.symlink_to(path.parent / "nothing-here")
    elif kind == "symlink loop":
        path.symlink_to(path)
    return path


UNBLOCKED: list[Path] = []  # FIFOs some reader had opened and blocked on (a regression: tests assert none)


def _unblock_later(fifo: Path, after_s: float = 30.0) -> None:
    """A reader that opens the FIFO blocks until a writer comes: be that writer after a while, so a
    regression fails this test (UNBLOCKED names the FIFO) instead of hanging the suite. The
    non-blocking open of the write end succeeds only when a reader holds the FIFO open."""

    def write() -> None:
        if threading.Event().wait(after_s) or not fifo.exists():
            return
        try:
            fd = os.open(fifo, os.O_WRONLY | os.O_NONBLOCK)
        except OSError:
            return
        UNBLOCKED.append(fifo)
        os.close(fd)

    threading.Thread(target=write, daemon=True).start()


@pytest.mark.parametrize("kind", KINDS)
def test_require_regular_names_every_kind_of_non_regular_path(tmp_path, kind):
    p = make(kind, tmp_path / "input.json")
    with pytest.raises(InputError, match=re.escape(EXPECT[kind])):
        require_regular(p, "task_info")
    for read in (read_text, read_json, read_jsonl):
        with pytest.raises(InputError, match=re.escape(EXPECT[kind])):
            read(p)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("what", ["robot YAML", "mixture YAML"])
def test_yaml_inputs_refuse_non_regular_files(tmp_path, kind, what):
    from rhinovla_data.contract.mapping import get_robot_mapping
    from rhinovla_data.train.mixture import load_mixture

    p = make(kind, tmp_path / "x.yaml")
    load = get_robot_mapping if what == "robot YAML" else load_mixture
    with pytest.raises(SchemaError) as err:
        load(str(p))
    expected = "is a directory, not a YAML file" if kind == "directory" else EXPECT[kind]
    assert expected in str(err.value)


BAD_BYTES = {
    "latin-1 text": "[{\"episode_id\": 1, \"task_name\": \"caf\u00e9\"}]".encode("latin-1"),
    "a stray 0xff": b'[{"episode_id": 1, "task_name": "x\xff"}]',
    "UTF-16": json.dumps([{"episode_id": 1}]).encode("utf-16"),
}
BAD_JSON = {
    "truncated": b'[{"episode_id": 1, "task_na',
    "not JSON at all": b"episode_id = 1\n",
    "empty": b"",
    "trailing garbage": b'[{"episode_id": 1}] ]',
}


@pytest.mark.parametrize("name", list(BAD_BYTES) + list(BAD_JSON))
def test_json_sources_name_bytes_that_are_not_utf8_or_text_that_is_not_json(tmp_path, name):
    p = tmp_path / "meta.json"
    p.write_bytes({**BAD_BYTES, **BAD_JSON}[name])
    with pytest.raises(InputError) as err:
        read_json(p, "task_info")
    msg = str(err.value)
    assert msg.startswith(f"{p}: task_info is not ")
    assert ("not UTF-8 text (byte " in msg) if name in BAD_BYTES else ("not valid JSON (line 1 column" in msg)


def test_jsonl_names_the_line(tmp_path):
    p = tmp_path / "episodes.jsonl"
    p.write_text('{"episode_index": 0}\n\n{"episode_index": 1\n')
    with pytest.raises(InputError, match=r"episodes.jsonl is not valid JSON \(line 3: "):
        read_jsonl(p, "episodes.jsonl")


# -- the readers of the converters, each with each kind -----------------------------------------


def _agibot_tree(tmp_path: Path) -> Path:
    from converters.fixtures.agibot import small_episode, write_raw_tree

    return write_raw_tree(tmp_path / "raw", [small_episode(9301), small_episode(9302)])


def _convert_agibot(raw: Path, out: Path):
    from converters.agibot import convert
    from rhinovla_data.write.shards import RunOptions

    return convert(raw, out, options=RunOptions(progress=False))


AGIBOT_FILES: dict[str, Callable[[Path], Path]] = {
    "HDF5": lambda raw: raw / "proprio_stats/327/9302/proprio_stats.h5",
    "task_info": lambda raw: raw / "task_info/task_327.json",
    "mp4": lambda raw: raw / "observations/327/9302/videos/head_color.mp4",
    "depth png": lambda raw: raw / "observations/327/9302/depth/head_depth_000003.png",
}


@pytest.mark.parametrize("kind", ["fifo", "directory", "dangling symlink"])
@pytest.mark.parametrize("which", list(AGIBOT_FILES))
def test_agibot_inputs_that_are_not_regular_files_quarantine_by_name(tmp_path, kind, which):
    raw = _agibot_tree(tmp_path)
    target = AGIBOT_FILES[which](raw)
    make(kind, target)
    summary = _convert_agibot(raw, tmp_path / "out")
    reasons = " ".join(r for q in summary.quarantined for r in q.reasons)
    expected = EXPECT[kind] if not (kind == "directory" and which == "HDF5") else "is a directory"
    assert expected in reasons and str(target) in reasons, reasons
    lost = 2 if which == "task_info" else 1  # a task_info file holds every episode of its task
    assert len(summary.quarantined) == lost and summary.episodes == 2 - lost


@pytest.mark.parametrize("name", ["latin-1 text", "a stray 0xff", "truncated", "not JSON at all"])
@pytest.mark.parametrize("which", ["task_info", "data_info.json"])
def test_agibot_json_metadata_that_is_not_utf8_or_json_quarantines_by_name(tmp_path, name, which):
    from converters.fixtures.agibot import A2DEpisode, write_a2d_episode

    if which == "task_info":
        raw = _agibot_tree(tmp_path)
        bad = raw / "task_info/task_327.json"
    else:
        raw = tmp_path / "a2d"
        for eid in (12052353, 12052354):
            write_a2d_episode(raw, A2DEpisode(eid))
        bad = next(raw.rglob("data_info.json"))
    bad.write_bytes({**BAD_BYTES, **BAD_JSON}[name])
    summary = _convert_agibot(raw, tmp_path / "out")
    reasons = " ".join(r for q in summary.quarantined for r in q.reasons)
    assert f"{bad}: {which} is not " in reasons, reasons
    assert ("UTF-8" in reasons) == (name in BAD_BYTES)


@pytest.mark.parametrize("which", ["meta/info.json", "meta/episodes.jsonl", "meta/tasks.jsonl"])
@pytest.mark.parametrize("damage", ["latin-1 text", "truncated", "fifo"])
def test_lerobot_metadata_that_is_not_utf8_json_or_a_file_is_named(tmp_path, which, damage):
    from converters.fixtures import lerobot as fx
    from rhinovla_data.sources.lerobot import LeRobotSource, LeRobotSourceError

    root = fx.write_unitree_dataset(tmp_path / "src", [fx.unitree_episode(0), fx.unitree_episode(1)])
    p = root / which
    if damage == "fifo":
        make("fifo", p)
    else:
        p.write_bytes({**BAD_BYTES, **BAD_JSON}[damage])
    with pytest.raises(LeRobotSourceError) as err:
        LeRobotSource(root)
    msg = str(err.value)
    assert msg.startswith(str(p)), msg
    assert {"fifo": "FIFO", "latin-1 text": "not UTF-8", "truncated": "not valid JSON"}[damage] in msg


@pytest.mark.parametrize("kind", ["fifo", "char device", "directory"])
def test_an_archive_that_is_not_a_regular_file_is_named(tmp_path, kind):
    from rhinovla_data.sources.lerobot import LeRobotSourceError, safe_extract

    p = make(kind, tmp_path / "ds.tar.gz")
    (tmp_path / "x").mkdir()
    with pytest.raises(LeRobotSourceError, match=re.escape(EXPECT[kind])):
        safe_extract(p, tmp_path / "x")


def test_an_error_of_this_module_is_a_toolkit_error(tmp_path):
    """Command lines catch RhinoVLAError: an InputError reaching them is exit 2, not a traceback."""
    assert issubclass(InputError, RhinoVLAError)
    with pytest.raises(RhinoVLAError):
        read_json(tmp_path / "absent.json")
