"""Git LFS pointer files: a dataset cloned without git-lfs holds them in place of its content.

A pointer is a small text file whose first key is always `version` (git-lfs/git-lfs:docs/spec.md,
"The Pointer"; its v1 pointers are about 130 bytes, and readers of pointers bound them at 1 KiB):

    version https://git-lfs.github.com/spec/v1
    oid sha256:41250ae0c8053aed5c712f9178988acc92cdabb392a0f135931bd3d10b2de792
    size 582

Whatever the file should be (parquet, JSON lines, mp4, HDF5), reading a pointer fails with an
unrelated error ("invalid JSON", "not a parquet file", "moov atom not found"), often after a long
run. `pointer_files` finds them by size and first bytes only (no file is parsed), so a reader can
refuse the dataset before reading anything, with the fix (`lfs_message`).
"""

from __future__ import annotations

import os
import stat
from collections.abc import Callable, Iterable
from pathlib import Path

MAX_POINTER_BYTES = 1024  # real pointers are ~130 bytes; larger files are content, never read here
POINTER_HEAD = b"version https://git-lfs.github.com/spec/"


def is_pointer(path: str | Path) -> bool:
    """Is this file a Git LFS pointer (small, starting with the spec's `version` line)?"""
    try:
        st = os.stat(path)
        if not stat.S_ISREG(st.st_mode) or st.st_size >= MAX_POINTER_BYTES:  # a FIFO would block the open; its reader names it
            return False
        with open(path, "rb") as f:
            head = f.read(64)
    except OSError:
        return False
    return head.startswith(POINTER_HEAD)


def pointer_files(root: str | Path, suffixes: Iterable[str] | None = None) -> list[Path]:
    """Every LFS pointer under `root` (hidden entries skipped), sorted; only files ending in one of
    `suffixes` when given. Costs one stat per file and one 64-byte read per file under 1 KiB."""
    root = Path(root)
    ends = tuple(s.lower() for s in suffixes) if suffixes is not None else None
    found = []
    for d, dirs, files in os.walk(root):
        dirs[:] = sorted(x for x in dirs if not x.startswith("."))
        for name in sorted(files):
            if name.startswith(".") or (ends is not None and not name.lower().endswith(ends)):
                continue
            p = Path(d) / name
            if is_pointer(p):
                found.append(p)
    return found


def lfs_message(root: str | Path, found: list[Path], describe: Callable[[Path], str] = str, *, packed: bool = False) -> str:
    """The refusal for a tree holding pointers: how many, a few of them by name, and the fix
    (`packed`: the tree came out of an archive, which was packed from a clone without the content)."""
    root = Path(root)
    shown = ", ".join(describe(p) for p in found[:4]) + (f", ... ({len(found) - 4} more)" if len(found) > 4 else "")
    if packed:
        fix = ("the archive was packed from a clone without git-lfs content: run `git lfs install && git lfs pull` in that clone, "
               "pack it again, then convert")
    else:
        fix = (f"the dataset was cloned or downloaded without git-lfs. Fetch the content with `git lfs install && git lfs pull` inside "
               f"the clone ({describe(root)}), or clone it again with git-lfs installed, then convert")
    return f"{describe(root)}: {len(found)} file(s) are Git LFS pointer files, not their content ({shown}); {fix}"
