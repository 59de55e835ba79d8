"""Scratch directories that do not outlive their process, not even a killed one.

    with scratch_dir("agibot-demo") as tmp:        # removed on exit, error or Ctrl-C included
        ...
    path = make_scratch("0_1")                     # an archive extraction, owned by an object ...
    remove_scratch(path)                           # ... that removes it when closed

Each directory is `rhinovla-<label>-XXXXXXXX` in the system temp dir, beside an owner file
`rhinovla-<label>-XXXXXXXX.owner` that the creating process holds an `fcntl.flock` on for the
directory's lifetime. A process killed with SIGKILL cannot remove anything, but the kernel drops
its lock: the next `make_scratch` of any rhinovla process finds the free lock and removes that
directory. A live owner's directories are never touched (its lock is held; an owner file younger
than `GRACE_S` is skipped too, as its creator may not have locked it yet). Whatever this process
still holds at interpreter exit (an error path that never closed its owner) is removed then.
"""

from __future__ import annotations

import atexit
import contextlib
import fcntl
import logging
import os
import re
import shutil
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

log = logging.getLogger(__name__)

PREFIX = "rhinovla-"
OWNER = ".owner"
GRACE_S = 60.0
_held: dict[str, tuple[int, int]] = {}  # directory -> (creating pid, fd of its locked owner file)


def _root(root: str | Path | None) -> Path:
    return Path(root) if root is not None else Path(tempfile.gettempdir())


def make_scratch(label: str, root: str | Path | None = None) -> Path:
    """A new empty directory owned by this process (first removes those of dead processes)."""
    sweep_stale(root)
    safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", label)[:40] or "tmp"
    fd, owner = tempfile.mkstemp(prefix=f"{PREFIX}{safe}-", suffix=OWNER, dir=_root(root))
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        path = Path(owner[: -len(OWNER)])
        path.mkdir(mode=0o700)
    except BaseException:
        os.close(fd)
        Path(owner).unlink(missing_ok=True)
        raise
    _held[str(path)] = (os.getpid(), fd)
    return path


def remove_scratch(path: str | Path) -> None:
    """Remove a scratch directory and release its owner file."""
    shutil.rmtree(path, ignore_errors=True)
    held = _held.pop(str(path), None)
    if held is not None:
        with contextlib.suppress(OSError):
            os.unlink(f"{path}{OWNER}")
        os.close(held[1])


@atexit.register
def _remove_left_open() -> None:
    for path, (pid, _fd) in list(_held.items()):
        if pid == os.getpid():  # not a forked child's copy of its parent's table
            remove_scratch(path)


@contextlib.contextmanager
def scratch_dir(label: str, root: str | Path | None = None) -> Iterator[Path]:
    path = make_scratch(label, root)
    try:
        yield path
    finally:
        remove_scratch(path)


def sweep_stale(root: str | Path | None = None) -> list[Path]:
    """Remove the scratch directories whose owner process is gone; returns them."""
    removed = []
    for owner in _root(root).glob(f"{PREFIX}*{OWNER}"):
        path = Path(str(owner)[: -len(OWNER)])
        if str(path) in _held:
            continue
        try:
            fd = os.open(owner, os.O_RDWR)
        except OSError:  # gone meanwhile, or another user's
            continue
        try:
            if time.time() - os.fstat(fd).st_mtime < GRACE_S:
                continue
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:  # held: its process is alive
                continue
            shutil.rmtree(path, ignore_errors=True)
            with contextlib.suppress(OSError):
                owner.unlink()
            removed.append(path)
        finally:
            os.close(fd)
    if removed:
        log.info("removed %d scratch director%s left by killed runs: %s", len(removed), "y" if len(removed) == 1 else "ies", ", ".join(map(str, removed)))
    return removed
