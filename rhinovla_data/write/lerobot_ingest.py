"""Ingest of LeRobot datasets (v2.1 / v3.0, archives or trees) into the slot contract.

Shared by every converter whose source is a LeRobot dataset (AgiBot G2 archives, Galbot
RoboCOIN releases, OXE hub ports). Per archive, before any episode is read:
- a sub-field (or a named column) used by a REQUIRED entry that the archive does not describe
  quarantines all of that archive's episodes, with a reason naming its info.json and the
  sub-field; so does a malformed field_descriptions, an fps other than the mapping's, or a
  camera of the mapping's views that the archive lacks (a view may list alternative sources);
- an OPTIONAL entry whose sub-field or column name is not there is left out for that archive:
  its slots stay masked and a warning is recorded on every episode.
Task text comes from the dataset's tasks (task_index -> tasks, else the episode's tasks).
"""

from __future__ import annotations

import contextlib
import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rhinovla_data.contract.errors import EpisodeError, RhinoVLAError
from rhinovla_data.contract.mapping import Entry, RobotMapping, Source
from rhinovla_data.sources.lerobot import INFO, LeRobotEpisode, LeRobotSource, LeRobotSourceError, archive_stem, is_archive
from rhinovla_data.write.assemble import assemble
from rhinovla_data.write.episode import SlotEpisode, View


def find_archives(src: str | Path) -> list[Path]:
    """One archive / dataset tree, or every one directly inside a directory (sorted by name)."""
    p = Path(src)
    if not p.exists():
        raise RhinoVLAError(f"{p}: does not exist")
    if p.is_file():
        if not is_archive(p):
            raise RhinoVLAError(f"{p}: not a .tar.gz / .tgz / .tar archive or a LeRobot dataset directory")
        return [p]
    if (p / INFO).is_file():
        return [p]
    found = sorted(
        c
        for c in p.iterdir()
        if not c.name.startswith(".") and ((c.is_file() and is_archive(c)) or (c.is_dir() and (c / INFO).is_file()))
    )
    if not found:
        raise RhinoVLAError(f"{p}: no LeRobot v2.1 archive (.tar.gz) or dataset directory (with {INFO}) found")
    return found


@dataclass
class Archive:
    """One opened archive and what the mapping makes of it."""

    path: Path
    source: LeRobotSource | None = None
    mapping: RobotMapping | None = None  # the robot mapping reduced to what this archive describes
    problems: list[str] = field(default_factory=list)  # archive-level: every episode is quarantined
    warnings: list[str] = field(default_factory=list)  # archive-level: added to every episode

    @property
    def name(self) -> str:
        return archive_stem(self.path)


def _resolve_source(src: LeRobotSource, s: Source) -> str | None:
    """Why this source cannot be read from the archive's metadata, or None when it can."""
    if s.field not in src.features:
        return f"no feature {s.field!r}"
    if s.subfield is not None:
        cols = src.subfield_columns(s.field, s.subfield)
        if cols is None:
            return f"field_descriptions of {s.field} have no sub-field {s.subfield!r}"
        if s.index is not None and max(s.index) >= len(cols):
            return f"sub-field {s.field}[{s.subfield}] has {len(cols)} column(s), the mapping reads column {max(s.index)}"
    if s.names is not None:
        have = src.subfield_column_names(s.field, s.subfield)
        if have is None:
            return f"{s.describe()} has no column names (needed: {', '.join(s.names)})"
        missing = [n for n in s.names if n not in have]
        if missing:
            return f"{s.describe()} has no column named {', '.join(map(repr, missing))} (has: {', '.join(have)})"
    return None


def _reduce(kind: str, entries: tuple[Entry, ...], src: LeRobotSource, problems: list[str], warnings: list[str]) -> tuple[Entry, ...]:
    out = []
    for e in entries:
        why = {}
        for s in e.sources:
            reason = _resolve_source(src, s)
            if reason is not None:
                why[s] = reason
        usable = tuple(s for s in e.sources if s not in why)
        if usable:
            out.append(dataclasses.replace(e, sources=usable) if len(usable) != len(e.sources) else e)
            continue
        reasons = "; ".join(why.values())
        if e.required:
            problems.append(f"{src.info_path}: {reasons} (required by {kind}[{e.name}])")
        else:
            warnings.append(f"{src.info_path}: {reasons}: {kind}[{e.name}] not mapped, slot(s) {', '.join(e.slots)} masked")
    return tuple(out)


def prepare_archive(path: Path, mapping: RobotMapping, robot_type: str | None = None) -> Archive:
    """Open an archive and check it against the mapping (see the module docstring).

    robot_type: the expected info.json robot_type (a mismatch is a warning), or None.
    """
    arc = Archive(path)
    try:
        src = LeRobotSource(path)
    except LeRobotSourceError as err:
        arc.problems.append(str(err))
        return arc
    arc.source = src
    if robot_type is not None and src.robot_type != robot_type:
        arc.warnings.append(f"{src.info_path}: robot_type {src.robot_type!r}, expected {robot_type!r}")
    if abs(src.fps - mapping.fps) > 1e-6:
        arc.problems.append(f"{src.info_path}: fps {src.fps:g} but the mapping {Path(mapping.path).name} is {mapping.fps} fps")
    try:
        state = _reduce("state", mapping.state, src, arc.problems, arc.warnings)
        action = _reduce("action", mapping.action, src, arc.problems, arc.warnings)
    except LeRobotSourceError as err:  # malformed field_descriptions
        arc.problems.append(str(err))
        return arc
    views = []
    for view in mapping.views:
        bound = view.pick(set(src.video_keys))
        if bound is None:
            arc.problems.append(
                f"{src.info_path}: no video feature {' or '.join(map(repr, view.candidates))} for view {view.key} "
                f"(camera {view.camera}); has: {', '.join(src.video_keys) or 'none'}"
            )
        else:
            views.append(bound)
    arc.mapping = dataclasses.replace(mapping, state=state, action=action, views=tuple(views))
    return arc


@dataclass(frozen=True)
class EpisodeRef:
    archive: int  # position in the archive list
    episode: LeRobotEpisode
    source_id: str


def _task_text(src: LeRobotSource, ep: LeRobotEpisode, cols: dict[str, np.ndarray], warnings: list[str]) -> str:
    ti = cols.get("task_index")
    if ti is not None and ti.size:
        ti = ti.reshape(-1)
        if (ti != ti[0]).any():
            warnings.append(f"episode {ep.index}: task_index changes within the episode; the first task is used")
        text = src.tasks.get(int(ti[0]))
        if text and text.strip():
            return " ".join(text.split())
    for t in ep.tasks:
        if t.strip():
            return " ".join(t.split())
    return ""


def load_episode(arc: Archive, ref: EpisodeRef) -> SlotEpisode:
    """Read one episode of a prepared archive into slot space. Raises EpisodeError listing every problem."""
    src, mapping, ep = arc.source, arc.mapping, ref.episode
    assert src is not None and mapping is not None
    data_file = src.describe(src.data_file(ep))
    try:
        cols = src.episode_columns(ep)
    except LeRobotSourceError as err:
        raise EpisodeError(ref.source_id, [str(err)], file=data_file) from err
    problems: list[str] = []
    warnings = list(arc.warnings)
    n = int(ep.length)
    rows = next((int(c.shape[0]) for c in cols.values()), 0)
    if rows != n:
        meta = "meta/episodes.jsonl" if src.version == "v2.1" else "meta/episodes/"
        problems.append(f"{data_file}: {rows} rows but {meta} gives the episode length {n}")
    fi = cols.get("frame_index")
    if fi is not None and fi.shape[0] == n and not np.array_equal(fi.reshape(-1), np.arange(n)):
        warnings.append(f"{data_file}: frame_index is not 0..{n - 1}")
    task = _task_text(src, ep, cols, warnings)
    if not task:
        problems.append(f"{src.describe(src.root / 'meta')}: episode {ep.index} has no task text (tasks.jsonl / episodes.jsonl)")
    if n == 0:
        problems.append(f"{data_file}: episode has 0 frames")
    if problems and rows != n:
        raise EpisodeError(ref.source_id, problems, file=data_file)
    arrays, slot_problems = assemble(mapping, cols.get, n, subfields=src.subfield_columns, names=src.subfield_column_names)
    problems += slot_problems
    if problems:
        raise EpisodeError(ref.source_id, problems, file=data_file)
    views = [View(spec, src.video(ep, spec.source)) for spec in mapping.views]
    metadata = {"archive": str(arc.path), **src.episode_metadata(ep)}
    return SlotEpisode(ref.source_id, data_file, arrays, task, views, metadata=metadata, warnings=warnings)


def open_archives(
    src: str | Path,
    mapping: RobotMapping,
    stack: contextlib.ExitStack,
    *,
    robot_type: str | None = None,
    episodes: set[int] | None = None,
) -> tuple[list[Archive], list[EpisodeRef], list[EpisodeError]]:
    """Open every archive of `src` (closed by `stack`) and list its episodes.

    Returns (archives, refs to convert, errors to quarantine): an unreadable archive gives one
    `<archive>/*` error, an archive-level problem quarantines each of its episodes.
    `episodes` keeps only these episode indices of every archive.
    """
    archives: list[Archive] = []
    refs: list[EpisodeRef] = []
    errors: list[EpisodeError] = []
    for path in find_archives(src):
        arc = prepare_archive(path, mapping, robot_type)
        if arc.source is not None:
            stack.callback(arc.source.close)
        archives.append(arc)
        if arc.source is None:
            errors.append(EpisodeError(f"{arc.name}/*", arc.problems, file=str(path)))
            continue
        for ep in arc.source.episodes:
            if episodes is not None and ep.index not in episodes:
                continue
            ref = EpisodeRef(len(archives) - 1, ep, f"{arc.name}/episode_{ep.index:06d}")
            if arc.problems:
                errors.append(EpisodeError(ref.source_id, arc.problems, file=arc.source.info_path))
            else:
                refs.append(ref)
    return archives, refs, errors
