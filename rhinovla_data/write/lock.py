"""One writer per output: an exclusive lock beside OUT_DIR, held for a whole conversion.

    with output_lock(out_dir):      # RhinoVLAError (exit 2) naming the holder's pid when taken
        ...                         # plan, shards, merge, swap into place

The lock is `fcntl.flock` on `.<OUT_DIR name>.lock` next to OUT_DIR (the kernel releases it when
the holder dies, even on SIGKILL, so a killed run never leaves a stale lock). `--resume` takes
it too: a run cannot resume, and so delete the partial shard of, a conversion that is still
running. The file holds the holder's pid for the message; it is removed on release.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
from collections.abc import Iterator
from pathlib import Path

from rhinovla_data.contract.errors import RhinoVLAError


def lock_path(out_dir: str | Path) -> Path:
    out = Path(out_dir).absolute()
    return out.parent / f".{out.name}.lock"


@contextlib.contextmanager
def output_lock(out_dir: str | Path) -> Iterator[Path]:
    path = lock_path(out_dir)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        blocker = next((p for p in (path.parent, *path.parent.parents) if p.exists() or p.is_symlink()), None)
        if blocker is not None and not blocker.is_dir():
            what = "a symbolic link to nothing (dangling or a loop)" if not blocker.exists() else "a file"
            raise RhinoVLAError(f"{blocker}: is {what}, not a directory; --out {Path(out_dir)} cannot be made under it") from err
        raise RhinoVLAError(f"{path.parent}: cannot write output here ({err.strerror})") from err
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
        except OSError as err:  # EACCES / EPERM / EROFS: a parent this user may not write; ELOOP: the lock name is a symlink
            raise RhinoVLAError(
                f"{path}: cannot create the output's lock file ({err.strerror}); {path.parent} must be writable to write "
                f"{Path(out_dir).name} there (choose another --out, or fix the permissions)"
            ) from err
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            os.close(fd)
            if err.errno not in (errno.EWOULDBLOCK, errno.EAGAIN):
                raise RhinoVLAError(f"{path}: cannot lock the output ({err.strerror})") from err
            try:
                holder = path.read_text().strip() or "unknown"
            except OSError:
                holder = "unknown"
            raise RhinoVLAError(
                f"{Path(out_dir).absolute()}: another conversion is writing this output (pid {holder}, lock {path}); "
                "wait for it to finish or stop it (then re-run, with --resume to finish an interrupted run)"
            ) from None
        try:  # the file may have been removed by a holder releasing it between our open and flock
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        try:
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n".encode())
        except OSError as err:  # a full disk already: nothing of the run was written yet
            raise RhinoVLAError(f"{path}: cannot write the output's lock file ({err.strerror}); nothing was written") from err
        yield path
    finally:
        with contextlib.suppress(OSError):
            path.unlink()
        os.close(fd)
