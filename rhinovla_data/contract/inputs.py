"""User-given input files, opened only when they are what a reader expects: one regular file.

    require_regular(path, "HDF5 file")          # before h5py / PyAV / OpenCV / pyarrow open it
    doc = read_json(path, "task_info")          # regular file, UTF-8, JSON: InputError otherwise
    rows = read_jsonl(path, "episodes.jsonl")   # one JSON value per non-empty line

A FIFO (named pipe) blocks `open()` until someone writes to it, a character device such as
/dev/zero never ends, a directory or socket cannot be parsed: every reader that opens a path the
user gave (robot and mixture YAML, HDF5, JSON metadata, mp4 and image files, archives) checks it
here first, so such a path is refused by name instead of hanging or crashing the command.
Text is UTF-8 and JSON is JSON; each failure names the file, what was expected and where it broke
(`byte 17: invalid start byte`, `line 3 column 5: Expecting value`).
"""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path
from typing import Any

from rhinovla_data.contract.errors import RhinoVLAError

RULE = "rule: inputs are regular files; a pipe or device can block or never end"
_KINDS = (
    (stat.S_ISDIR, "a directory"),
    (stat.S_ISFIFO, "a FIFO (named pipe)"),
    (stat.S_ISSOCK, "a socket"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
)


class InputError(RhinoVLAError):
    """An input file is not a regular file, not UTF-8 or not JSON; `problem` is the message without the path."""

    def __init__(self, path: str | Path, problem: str):
        self.path, self.problem = str(path), problem
        super().__init__(f"{self.path}: {problem}")


def file_kind(path: str | Path) -> str | None:
    """None for a regular file (a symlink to one included); else what the path is ("a FIFO (named pipe)", ...)."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        return "missing" if not os.path.islink(path) else f"a dangling symbolic link (to {os.readlink(path)})"
    except OSError as err:  # ELOOP (a symlink loop), EACCES, ENAMETOOLONG, ...
        return f"unreadable ({err.strerror})"
    if stat.S_ISREG(mode):
        return None
    return next((name for test, name in _KINDS if test(mode)), "not a regular file")


def require_regular(path: str | Path, what: str = "file") -> Path:
    """`path` as a Path when it is a regular file; InputError naming what it is otherwise."""
    kind = file_kind(path)
    if kind is None:
        return Path(path)
    if kind == "missing":
        raise InputError(path, f"{what} not found")
    if kind.startswith("unreadable"):
        raise InputError(path, f"{what} {kind}")
    article = "an" if what[:1].lower() in "aeiou" or what.startswith(("HDF", "MP4", "mp4")) else "a"
    raise InputError(path, f"is {kind}, not {article} {what} ({RULE})")


def read_text(path: str | Path, what: str = "file") -> str:
    """The UTF-8 text of a regular file; InputError names a non-regular file, an OS error or the first bad byte."""
    p = require_regular(path, what)
    try:
        data = p.read_bytes()
    except OSError as err:
        raise InputError(p, f"{what} unreadable ({err.strerror})") from err
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise InputError(p, f"{what} is not UTF-8 text (byte {err.start}: {err.reason})") from err


def parse_json(text: str, path: str | Path, what: str = "file", line: int | None = None) -> Any:
    """json.loads(text), or InputError naming the file (and `line` of a JSON-lines file) and the parse error."""
    try:
        return json.loads(text)
    except json.JSONDecodeError as err:
        where = f"line {line}: " if line is not None else f"line {err.lineno} column {err.colno}: "
        raise InputError(path, f"{what} is not valid JSON ({where}{err.msg})") from err
    except RecursionError as err:  # nesting thousands deep
        raise InputError(path, f"{what} is not usable JSON (nested too deep)") from err


def read_json(path: str | Path, what: str = "JSON file") -> Any:
    """The parsed JSON document of a regular UTF-8 file (InputError otherwise)."""
    return parse_json(read_text(path, what), path, what)


def read_jsonl(path: str | Path, what: str = "JSON-lines file") -> list[Any]:
    """One parsed JSON value per non-empty line of a regular UTF-8 file (InputError names the line)."""
    return [parse_json(line, path, what, i) for i, line in enumerate(read_text(path, what).splitlines(), 1) if line.strip()]
