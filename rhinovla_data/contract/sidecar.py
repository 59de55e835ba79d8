"""The files a slot-contract dataset carries beside lerobot's own: names, reading and writing.

    meta/rhinovla.json           the sidecar: schema versions, robot, view map, mapping, active
                                 slots, masked norm stats (SPEC section 3); its size does not grow
                                 with the number of episodes
    meta/rhinovla_episodes.jsonl one line per episode, in episode order: source id, length, task,
                                 sub-tasks, warnings, fields, checks (read with `iter_episodes`)
    meta/quarantine.json         episodes that were not converted, each with its file and reasons

Datasets written before the episodes file (sidecar format rhinovla-sidecar/1) keep the episode
list inside meta/rhinovla.json; `iter_episodes` reads both, `migrate_episodes` moves it out.

Only names and (de)serialisation live here, so readers (training, validation, inspection) need
no writer; the sidecar's CONTENT is computed by `rhinovla_data.write.writer.write_sidecar`.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rhinovla_data.contract.atomic import staging_dir, write_json_atomic
from rhinovla_data.contract.errors import RhinoVLAError

SIDECAR = "meta/rhinovla.json"
QUARANTINE = "meta/quarantine.json"
EPISODES = "meta/rhinovla_episodes.jsonl"
SIDECAR_FORMAT = "rhinovla-sidecar/2"  # episodes in EPISODES
LEGACY_SIDECAR_FORMAT = "rhinovla-sidecar/1"  # episodes inline, under "episodes"


class SidecarError(RhinoVLAError):
    """The sidecar is missing or unreadable."""


def read_sidecar(
    root: str | Path, *, rule: str = "every slot-contract dataset has meta/rhinovla.json; reconvert it", episodes: bool = False
) -> dict[str, Any]:
    """The parsed sidecar of the dataset at `root`; SidecarError names the path and `rule`.

    episodes: also load every per-episode entry under "episodes" (the whole list in memory: for
    small datasets and tests; code that walks the episodes uses `iter_episodes`).
    """
    path = Path(root) / SIDECAR
    if not path.is_file():
        raise SidecarError(f"{path}: sidecar missing (rule: {rule})")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise SidecarError(f"{path}: not valid JSON ({err})") from err
    if episodes and isinstance(doc, dict):
        doc["episodes"] = read_episodes(root, doc)
    return doc


def write_sidecar_doc(root: str | Path, doc: dict[str, Any]) -> None:
    write_json_atomic(Path(root) / SIDECAR, doc)


def iter_episodes(root: str | Path, sidecar: dict[str, Any] | None = None) -> Iterator[dict[str, Any]]:
    """The per-episode entries of the dataset at `root`, one at a time (memory flat in their number).

    From meta/rhinovla_episodes.jsonl; for a sidecar of format rhinovla-sidecar/1, from its inline
    `episodes` list (`sidecar`: the already parsed document, else it is read). SidecarError names
    the file and line of an entry that is not a JSON object.
    """
    path = Path(root) / EPISODES
    if not path.is_file():
        doc = sidecar if sidecar is not None else read_sidecar(root)
        if "episodes" not in doc:
            raise SidecarError(f"{path}: missing (rule: the sidecar's episode list is in {EPISODES}; reconvert or rhinovla-stats DIR --rebuild)")
        yield from doc["episodes"]
        return
    with path.open(encoding="utf-8") as f:
        for n, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                entry = json.loads(line)
            except json.JSONDecodeError as err:
                raise SidecarError(f"{path}: line {n}: not valid JSON ({err}) (rule: one JSON object per episode)") from err
            if not isinstance(entry, dict):
                raise SidecarError(f"{path}: line {n}: a {type(entry).__name__}, not an object (rule: one JSON object per episode)")
            yield entry


def read_episodes(root: str | Path, sidecar: dict[str, Any] | None = None) -> list[dict[str, Any]]:
    """Every per-episode entry as a list (see `iter_episodes`)."""
    return list(iter_episodes(root, sidecar))


def episode_line(entry: dict[str, Any]) -> bytes:
    """One entry of meta/rhinovla_episodes.jsonl, as its line."""
    return (json.dumps(entry, separators=(",", ":")) + "\n").encode("utf-8")


def write_episodes(root: str | Path, episodes: Iterable[dict[str, Any]]) -> int:
    """Write meta/rhinovla_episodes.jsonl atomically, streaming `episodes`; returns how many."""

    def lines(f) -> int:
        n = 0
        for e in episodes:
            f.write(episode_line(e))
            n += 1
        return n

    return _write_episodes_file(root, lines)


def join_episode_parts(root: str | Path, parts: Iterable[str | Path]) -> int:
    """Write meta/rhinovla_episodes.jsonl atomically as the parts' lines, in order (parts of
    `episode_line`s, written elsewhere: a parallel merge's); returns the number of entries."""

    def copy(f) -> int:
        n = 0
        for part in parts:
            with open(part, "rb") as src:
                while block := src.read(1 << 22):
                    f.write(block)
                    n += block.count(b"\n")  # one entry per line, every line ended
        return n

    return _write_episodes_file(root, copy)


def _write_episodes_file(root: str | Path, write) -> int:
    path = Path(root) / EPISODES
    tmp = staging_dir(path, "tmp")
    try:
        with tmp.open("wb") as f:
            n = write(f)
        os.replace(tmp, path)  # atomic, not synced (rhinovla_data.contract.atomic.write_text_atomic)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return n


def migrate_episodes(root: str | Path) -> bool:
    """Move the inline episode list of a rhinovla-sidecar/1 sidecar into the episodes file; False if
    there was none. The file is written first, so a killed migration leaves a readable dataset."""
    doc = read_sidecar(root)
    if "episodes" not in doc:
        return False
    write_episodes(root, doc["episodes"])
    doc = {k: v for k, v in doc.items() if k != "episodes"}
    doc["format"] = SIDECAR_FORMAT
    write_sidecar_doc(root, doc)
    return True


@dataclass
class Quarantined:
    episode: str
    file: str | None
    reasons: list[str]

    def as_dict(self) -> dict[str, Any]:
        return {"episode": self.episode, "file": self.file, "reasons": self.reasons}


def write_quarantine(root: str | Path, quarantined: list[Quarantined]) -> None:
    write_quarantine_file(Path(root) / QUARANTINE, quarantined)


def write_quarantine_file(path: str | Path, quarantined: list[Quarantined]) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(path, {"count": len(quarantined), "episodes": [q.as_dict() for q in quarantined]})
    return path


def quarantine_beside(out_dir: str | Path) -> Path:
    """Where a run that wrote no episode puts its quarantine report: `OUT_DIR.quarantine.json`,
    beside OUT_DIR (OUT_DIR itself is not created, so the next run is not refused)."""
    out = Path(out_dir).absolute()
    return out.parent / f"{out.name}.quarantine.json"


def read_quarantine(root: str | Path) -> list[Quarantined]:
    doc = json.loads((Path(root) / QUARANTINE).read_text(encoding="utf-8"))
    return [Quarantined(e["episode"], e.get("file"), e["reasons"]) for e in doc["episodes"]]
