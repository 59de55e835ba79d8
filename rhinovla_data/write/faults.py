"""Disk and permission failures of a conversion, said as what broke, where, and what to do.

    except OSError as err:
        raise disk_failure(err, "merging the finished shards into OUT", out.parent, keep=work) or err

A full disk, a quota or a permission problem is the user's to fix, not a bug: it becomes a
RhinoVLAError (exit 2) naming the file, the operation, the fix, and what was kept for
`--resume`. Any other OSError is returned as None (the caller re-raises it unchanged).
"""

from __future__ import annotations

import errno
import os
from pathlib import Path

from rhinovla_data.contract.errors import RhinoVLAError

SPACE = {errno.ENOSPC: "no space left on the device", errno.EDQUOT: "disk quota exceeded"}
ACCESS = {errno.EACCES: "permission denied", errno.EPERM: "operation not permitted", errno.EROFS: "read-only file system"}


def tree_size(path: Path) -> int:
    """Bytes of the files under `path` (0 when it is gone)."""
    total = 0
    for root, _dirs, files in os.walk(path):
        for f in files:
            try:
                total += os.lstat(os.path.join(root, f)).st_size
            except OSError:
                pass
    return total


def disk_failure(err: OSError, doing: str, where: Path, keep: Path | None = None, need: int | None = None) -> RhinoVLAError | None:
    """The named error for `err` raised while `doing` (in directory `where`), or None if it is no
    disk-space or permission failure. `keep`: what is kept for --resume; `need`: bytes to free."""
    what = SPACE.get(err.errno) or ACCESS.get(err.errno)
    if what is None:
        return None
    path = err.filename or where
    if err.errno in SPACE:
        fix = f"free space on the file system of {where} (check with `df -h {where}`)"
        if need:
            fix += f"; this step needs about {need / 1e9:.2f} GB"
    else:
        fix = f"make {path} writable for this user (or write the output somewhere you may write)"
    kept = f"; finished work is kept in {keep}: re-run the same command with --resume to finish" if keep else ""
    return RhinoVLAError(f"{path}: {what} while {doing}. Fix: {fix}{kept}")
