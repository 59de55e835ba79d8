"""Atomic writes: a reader (or a killed run) never sees half a file or half a dataset.

Files are written to a temp file in the same directory and renamed over the target (not synced:
write_text_atomic says why). Directories
are built under a hidden staging name beside the target (`.NAME.partial-XXXXXXXX`) and swapped
onto it only when complete; an existing target is moved aside first and removed afterwards.
A process killed half-way leaves those names behind; `recover_swap` (called by the next writer of
the same target, under its lock) removes them and puts a moved-aside target back.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import uuid
from pathlib import Path
from typing import Any


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write via a temp file in the same directory + os.replace.

    No fsync: the rename is atomic for every reader and for a killed process (what the writers
    promise: a killed run loses nothing finished); surviving a power cut is the file system's
    business for these files as for the data files beside them, which are not synced either. An
    fsync per small JSON file cost 0.1-0.2 s each on a busy disk (8 per conversion)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_json_atomic(path: str | Path, doc: Any) -> None:
    write_text_atomic(path, json.dumps(doc, indent=1))


def staging_dir(target: str | Path, kind: str = "partial") -> Path:
    """A fresh hidden sibling of `target` to build it in (not created)."""
    target = Path(target)
    return target.parent / f".{target.name}.{kind}-{uuid.uuid4().hex[:8]}"


def swap_into_place(staged: str | Path, target: str | Path) -> None:
    """Rename the finished `staged` directory onto `target`, replacing an existing one last."""
    staged, target = Path(staged), Path(target)
    old = None
    if target.exists():
        old = staging_dir(target, "old")
        os.rename(target, old)
    os.rename(staged, target)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def recover_swap(target: str | Path) -> list[str]:
    """Undo what a killed or failed build of `target` left beside it; returns what was done.

    Only for the one process that may write `target` now (it holds the output's lock):
    `.NAME.partial-*` directories (builds that never finished) are removed; a `.NAME.old-*` is
    the previous `target`, moved aside by `swap_into_place` just before the new one was renamed
    in: it is put back when `target` is missing (the swap was cut between its two renames) and
    removed otherwise.
    """
    target = Path(target)
    done: list[str] = []
    olds = sorted(target.parent.glob(f".{target.name}.old-*"), key=lambda p: p.stat().st_mtime)
    if olds and not target.exists():
        os.rename(olds[-1], target)
        done.append(f"put the previous {target.name} back from {olds[-1].name} (a replace of it was interrupted)")
        olds = olds[:-1]
    for p in olds + sorted(target.parent.glob(f".{target.name}.partial-*")):
        shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)
        done.append(f"removed {p.name}, left by an interrupted run")
    return done
