"""Where a conversion may write: checked before anything is read or written.

    check_output(out, sources=[raw_root], overwrite=args.overwrite)

- OUT_DIR inside an input (or equal to it) is refused: the run's work directory and output would
  sit in the tree being discovered, and the next run would read them as episodes.
- An input inside OUT_DIR is refused with --overwrite: replacing OUT_DIR would delete the input.
- --overwrite replaces only a LeRobot dataset (meta/info.json) or an empty directory; anything
  else at OUT_DIR (a file, a folder of other things) is left alone and named.
"""

from __future__ import annotations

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


def check_output(out: str | Path, sources: object = None, *, overwrite: bool = False) -> None:
    """Refuse an OUT_DIR that overlaps the input or that --overwrite must not replace (RhinoVLAError, exit 2)."""
    target = Path(out).absolute().resolve()
    for src in _sources(sources):
        s = src.absolute().resolve()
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
