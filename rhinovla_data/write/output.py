"""Where a conversion may write: checked before anything is read or written.

    check_output(out, sources=[raw_root], overwrite=args.overwrite)

- OUT_DIR inside an input (or equal to it) is refused: the run's work directory and output would
  sit in the tree being discovered, and the next run would read them as episodes.
- An input inside OUT_DIR is refused with --overwrite: replacing OUT_DIR would delete the input.
- OUT_DIR that is a symbolic link (dangling, a loop, or to a directory) is refused: the finished
  output is renamed onto the name, so the link would be replaced instead of its target written.
- --overwrite replaces only a LeRobot dataset (meta/info.json) or an empty directory; anything
  else at OUT_DIR (a file, a folder of other things) is left alone and named.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

from rhinovla_data.contract.errors import RhinoVLAError

INFO = Path("meta") / "info.json"


def _sources(sources: object) -> list[Path]:
    if sources is None:
        return []
    if isinstance(sources, (str, Path)):
        return [Path(sources)]
    return [Path(s) for s in sources if isinstance(s, (str, Path))] if isinstance(sources, Iterable) else []


def _real(path: str | Path, what: str) -> Path:
    try:
        return Path(path).absolute().resolve()
    except (OSError, RuntimeError) as err:  # RuntimeError: a symlink loop on the way
        raise RhinoVLAError(f"{what} {path}: cannot be resolved ({err})") from err


def check_output(out: str | Path, sources: object = None, *, overwrite: bool = False) -> None:
    """Refuse an OUT_DIR that overlaps the input or that --overwrite must not replace (RhinoVLAError, exit 2)."""
    if Path(out).is_symlink():  # dangling, a loop, or to a directory: the finished output is renamed onto the link itself
        try:
            to = f" to {os.readlink(out)}"
        except OSError:
            to = ""
        raise RhinoVLAError(
            f"--out {out}: is a symbolic link{to}; the output is built beside OUT_DIR and renamed onto it, which would "
            "replace the link, not write where it points (give the real directory, or another --out)"
        )
    target = _real(out, "--out")
    for src in _sources(sources):
        s = _real(src, "input")
        if target == s or target.is_relative_to(s):
            raise RhinoVLAError(
                f"--out {out}: inside the input {src} (rule: write outside the input; its work directory and output "
                "would be discovered as input by this run or the next)"
            )
        if overwrite and s.is_relative_to(target):
            raise RhinoVLAError(f"--out {out} --overwrite: the input {src} is inside it and would be deleted; choose another --out")
    if not overwrite or not target.exists() and not target.is_symlink():
        return
    if not target.is_dir():
        raise RhinoVLAError(f"--out {out}: exists and is not a directory; --overwrite replaces only a dataset (remove it yourself)")
    if not (target / INFO).is_file() and any(target.iterdir()):
        raise RhinoVLAError(
            f"--out {out}: not a LeRobot dataset (no {INFO}) and not empty; --overwrite replaces only a dataset, "
            "so nothing was deleted (remove it yourself or choose another --out)"
        )
