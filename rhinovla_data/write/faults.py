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
import re
from pathlib import Path

from rhinovla_data.contract.errors import RhinoVLAError

SPACE = {
    errno.ENOSPC: "no space left on the device",
    errno.EDQUOT: "disk quota exceeded",
    errno.EFBIG: "file too large (the file system's or this process's file-size limit, `ulimit -f`)",
}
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


def disk_failure(err: BaseException, doing: str, where: Path, keep: Path | None = None, need: int | None = None) -> RhinoVLAError | None:
    """The named error for `err` raised while `doing` (in directory `where`), or None if it is no
    disk-space or permission failure. `keep`: what is kept for --resume; `need`: bytes to free."""
    code = error_code(err)
    what = SPACE.get(code) or ACCESS.get(code)
    if what is None:
        return None
    path = getattr(err, "filename", None) or where
    if code == errno.EFBIG:
        fix = f"raise the file-size limit (`ulimit -f unlimited`) or write {where} to a file system that takes larger files"
    elif code in SPACE:
        fix = f"free space on the file system of {where} (check with `df -h {where}`)"
        if need:
            fix += f"; this step needs about {need / 1e9:.2f} GB"
    else:
        fix = f"make {path} writable for this user (or write the output somewhere you may write)"
    kept = f"; finished work is kept in {keep}: re-run the same command with --resume to finish" if keep else ""
    return DiskError(f"{path}: {what} while {doing}. Fix: {fix}{kept}")


class DiskError(RhinoVLAError):
    """A conversion stopped on a full disk, a quota, a file-size limit or a permission (see disk_failure)."""


def error_code(err: BaseException) -> int | None:
    """The errno of an OSError; also of pyarrow's and PyAV's, which may carry it only in the message ("[Errno 28] ...")."""
    if isinstance(err, OSError) and err.errno:
        return err.errno
    found = re.search(r"\[Errno (\d+)\]", str(err))
    if found:
        return int(found.group(1))
    text = str(err).lower()
    return next((code for code in SPACE if os.strerror(code).lower() in text), None)
