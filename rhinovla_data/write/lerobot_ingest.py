"""Ingest of LeRobot datasets (v2.1 / v3.0, archives or trees) into the slot contract.

Shared by every converter whose source is a LeRobot dataset (AgiBot G2 archives, Galbot
RoboCOIN releases, OXE hub ports). Per archive, before any episode is read:
- a sub-field (or a named column) used by a REQUIRED entry that the archive does not describe
  quarantines all of that archive's episodes, with a reason naming its info.json and the
  sub-field; so does a malformed field_descriptions, an fps other than the mapping's, or a
  camera of a REQUIRED view that the archive lacks (a view may list alternative sources);
- an OPTIONAL view (`required: false`) the archive lacks: when no archive has it, the run leaves
  it out of the dataset (shards.run_views, through `has_view`); when others have it, this
  archive's episodes are quarantined naming the view (a dataset has one set of video features);
- an OPTIONAL entry whose sub-field or column name is not there is left out for that archive:
  its slots stay masked and a warning is recorded on every episode.
Task text comes from the dataset's tasks (task_index -> tasks, else the episode's tasks).
"""

from __future__ import annotations

import contextlib
import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rhinovla_data.contract.errors import EpisodeError, RhinoVLAError
from rhinovla_data.contract.mapping import Entry, RobotMapping, Source, ViewSpec
from rhinovla_data.contract.problems import check_selection
from rhinovla_data.sources.frames import FramePick, FrameRange, FrameSource, FrameSourceError
from rhinovla_data.sources.lerobot import INFO, LeRobotEpisode, LeRobotSource, LeRobotSourceError, archive_stem, is_archive
from rhinovla_data.sources.timing import grid_rows, recorded_timing
from rhinovla_data.write.assemble import assemble
from rhinovla_data.write.episode import SlotEpisode, Subtask, View

RESAMPLE_HELP = (  # the --resample flag of every family reading LeRobot datasets
    "LeRobot sources whose recorded timestamps disagree with the declared fps: put them on the declared grid by nearest "
    "recorded row (default: write every row, re-timed to frame_index / fps, with a warning giving the measured rate)"
)
SEARCH_DEPTH = 3  # a directory of archives, of task folders of archives (AgiBot World 2026: <task>/<a>_<b>.tar.gz), ...


def find_archives(src: str | Path) -> list[Path]:
    """One archive / dataset tree, or every one inside a directory, up to SEARCH_DEPTH levels down
    (sorted by path; a dataset tree is not searched further, hidden entries are skipped)."""
    p = Path(src)
    if not p.exists():
        raise RhinoVLAError(f"{p}: does not exist")
    if p.is_file():
        if not is_archive(p):
            raise RhinoVLAError(f"{p}: not a .tar.gz / .tgz / .tar archive or a LeRobot dataset directory")
        return [p]
    if (p / INFO).is_file():
        return [p]
    found: list[Path] = []

    def walk(d: Path, depth: int) -> None:
        for c in sorted(d.iterdir()):
            if c.name.startswith("."):
                continue
            if c.is_file() and is_archive(c):
                found.append(c)
            elif c.is_dir() and (c / INFO).is_file():
                found.append(c)
            elif c.is_dir() and depth < SEARCH_DEPTH:
                walk(c, depth + 1)

    walk(p, 1)
    if not found:
        raise RhinoVLAError(f"{p}: no LeRobot v2.1 / v3.0 archive (.tar.gz) or dataset directory (with {INFO}) found")
    return found


def archive_name(path: Path, src: str | Path) -> str:
    """How an archive is named in source ids: its path below SRC without the suffix
    (`task_3477/0_99`), or its own name when it is SRC."""
    src = Path(src)
    if path.name == "data" and path != src and (path / INFO).is_file():
        path = path.parent  # an unpacked AgiBot World 2026 archive: <a>_<b>/data/meta/info.json
    if path == src or not path.is_relative_to(src):
        return archive_stem(path)
    rel = path.relative_to(src)
    return (rel.parent / archive_stem(rel)).as_posix()


@dataclass(frozen=True)
class Cut:
    """Frames [start, end) of a source episode converted as one episode (e.g. one task of a long
    recording), with its own task text and sub-tasks (frames relative to `start`)."""

    start: int
    end: int
    task: str | None = None  # None: the dataset's task text
    subtasks: tuple[Subtask, ...] = ()
    label: str = ""  # appended to the source id; "" for a whole episode
    metadata: dict = field(default_factory=dict, compare=False)


CutEpisode = Callable[[LeRobotSource, LeRobotEpisode, list[str]], "list[Cut] | None"]
"""(source, episode, warnings) -> how to cut the episode (None: whole, the dataset's task text)."""


@dataclass
class Archive:
    """One opened archive and what the mapping makes of it."""

    path: Path
    source: LeRobotSource | None = None
    mapping: RobotMapping | None = None  # the robot mapping reduced to what this archive describes
    views: dict[str, ViewSpec] = field(default_factory=dict)  # view key -> view bound to this archive's video key
    problems: list[str] = field(default_factory=list)  # archive-level: every episode is quarantined
    warnings: list[str] = field(default_factory=list)  # archive-level: added to every episode

    name: str = ""  # archive_name(): how source ids name it

    def __post_init__(self) -> None:
        self.name = self.name or archive_stem(self.path)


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
    elif s.index is not None:
        width = src.width(s.field)
        if width is not None and max(s.index) >= width:
            return f"{s.field} is declared {width} wide in info.json, the mapping reads column {max(s.index)}"
    if s.names is not None:
        have = src.subfield_column_names(s.field, s.subfield)
        if have is None:
            return f"{s.describe()} has no column names (needed: {', '.join(s.names)})"
        missing = [n for n in s.names if n not in have]
        if missing:
            return f"{s.describe()} has no column named {', '.join(map(repr, missing))} (has: {', '.join(have)})"
        twice = [n for n in src.duplicate_names(s.field, s.subfield) if n in s.names]
        if twice:
            where = ", ".join(f"{n!r} at columns {[i for i, x in enumerate(have) if x == n]}" for n in twice)
            return f"{s.describe()} names several columns {where}, so selecting them by name is ambiguous: select them by `index:` instead"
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


def prepare_archive(path: Path, mapping: RobotMapping, robot_type: str | None = None, name: str = "") -> Archive:
    """Open an archive and check it against the mapping (see the module docstring).

    robot_type: the expected info.json robot_type (a mismatch is a warning), or None.
    """
    arc = Archive(path, name=name)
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
    for view in mapping.views:
        bound = view.pick(set(src.view_keys))
        if bound is not None:
            arc.views[view.key] = bound
            declared = src.video_info(bound.source).get("video.fps")
            if isinstance(declared, (int, float)) and abs(float(declared) - src.fps) > 1e-6:
                arc.warnings.append(f"{src.info_path}: {bound.source} declares video.fps {declared:g}, the dataset {src.fps:g} fps")
        elif view.required:
            arc.problems.append(f"{_no_view(src, view)} (required view)")
    arc.mapping = dataclasses.replace(mapping, state=state, action=action, views=tuple(arc.views.values()))
    return arc


def _no_view(src: LeRobotSource, view: ViewSpec) -> str:
    return (
        f"{src.info_path}: no video or image feature {' or '.join(map(repr, view.candidates))} for view {view.key} "
        f"(camera {view.camera}); has: {', '.join(src.view_keys) or 'none'}"
    )


def stray_hint(src: LeRobotSource, key: str) -> str:
    """'' or a note naming mp4s of `key` found elsewhere in the tree than video_path puts them."""
    stray = [] if key in src.image_keys else src.stray_videos(key)
    if not stray:
        return ""
    return (f"; but {', '.join(stray)}{' ...' if len(stray) == 3 else ''} hold(s) {key} elsewhere: info.json's video_path "
            f"{src.info.get('video_path')!r} does not say where the files are (fix the template or move the files)")


def has_view(archives: list[Archive], ref: EpisodeRef, view: ViewSpec) -> bool:
    """Does the episode have this view: a video feature of its archive whose mp4 is on disk? (for shards.run_views)"""
    arc = archives[ref.archive]
    bound = arc.views.get(view.key)
    return bound is not None and arc.source is not None and arc.source.has_video(ref.episode, bound.source)


@dataclass(frozen=True)
class EpisodeRef:
    archive: int  # position in the archive list
    episode: LeRobotEpisode
    source_id: str
    cut: Cut | None = None  # None: the whole episode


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


def load_episode(arc: Archive, ref: EpisodeRef, run: RobotMapping | None = None, *, resample: bool | None = None) -> SlotEpisode:
    """Read one episode of a prepared archive into slot space. Raises EpisodeError listing every problem.

    `run` is the run's mapping (its views are the dataset's; default: every view the archive has).
    Rows whose recorded `timestamp`s are off the declared fps grid are written frame by frame
    with a warning giving the measured rate (their output times are frame_index / fps), or, with
    `resample`, put onto the declared grid by nearest recorded row (views follow the same rows);
    None: the family offers no --resample (the warning does not name it).
    """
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
        meta = "meta/episodes.jsonl" if src.per_episode_files else "meta/episodes/"
        problems.append(f"{data_file}: {rows} rows but {meta} gives the episode length {n}")
    fi = cols.get("frame_index")
    if fi is not None and fi.shape[0] == n and not np.array_equal(fi.reshape(-1), np.arange(n)):
        warnings.append(f"{data_file}: frame_index is not 0..{n - 1}")
    cut = ref.cut
    picked, timing_meta = None, None
    if rows == n and n > 1:
        picked, timing_meta = recorded_rows(src, ep, cols, cut, resample, data_file, warnings, problems)
        if picked is not None:
            cols = {k: v[picked] for k, v in cols.items()}
            n = rows = int(picked.size)
    if cut is not None and rows == n:
        cols = {k: v[cut.start : cut.end] for k, v in cols.items()}
        n = rows = cut.end - cut.start
    task = cut.task if cut is not None and cut.task else _task_text(src, ep, cols, warnings)
    if not task:
        problems.append(f"{src.describe(src.root / 'meta')}: episode {ep.index} has no task text (tasks.jsonl / episodes.jsonl)")
    if n == 0:
        problems.append(f"{data_file}: episode has 0 frames")
    views = list(mapping.views) if run is None else [arc.views.get(v.key) for v in run.views]
    for want, bound in zip(run.views if run is not None else views, views, strict=True):
        if bound is None:
            problems.append(f"{_no_view(src, want)}: optional view, but other sources of this run have it (one set of views per dataset)")
        elif not src.has_video(ep, bound.source):
            kind = "required view" if want.required else (
                "optional view, but other episodes of this run have it (one set of views per dataset)"
            )
            what = "column not found" if bound.source in src.image_keys else "file not found"
            problems.append(f"{src.view_location(ep, bound.source)}: {what}: {bound.source} of episode {ep.index} ({kind})")
    if problems and rows != n:
        raise EpisodeError(ref.source_id, problems, file=data_file)
    arrays, slot_problems = assemble(mapping, cols.get, n, subfields=src.subfield_columns, names=src.subfield_column_names)
    problems += slot_problems
    if problems:
        raise EpisodeError(ref.source_id, problems, file=data_file)
    try:
        views = [View(spec, _frames(src.video(ep, spec.source), cut, picked)) for spec in views]
    except (LeRobotSourceError, FrameSourceError) as err:
        raise EpisodeError(ref.source_id, [str(err)], file=data_file) from err
    metadata = {"archive": str(arc.path), **src.episode_metadata(ep)}
    if timing_meta is not None:
        metadata["recorded_timing"] = timing_meta
    if cut is not None:
        metadata.update({"frames": [cut.start, cut.end], **cut.metadata})
    subtasks = list(cut.subtasks) if cut is not None else []
    return SlotEpisode(ref.source_id, data_file, arrays, task, views, subtasks=subtasks, metadata=metadata, warnings=warnings)


def _frames(source: FrameSource, cut: Cut | None, picked: np.ndarray | None = None) -> FrameSource:
    if picked is not None:
        source = FramePick(source, tuple(int(i) for i in picked))
    return source if cut is None or cut.label == "" and cut.start == 0 else FrameRange(source, cut.start, cut.end)


def recorded_rows(
    src: LeRobotSource, ep: LeRobotEpisode, cols: dict[str, np.ndarray], cut: Cut | None, resample: bool | None,
    data_file: str, warnings: list[str], problems: list[str],
) -> tuple[np.ndarray | None, dict | None]:
    """Compare the rows' recorded timestamps with the declared fps (never re-time silently).

    Shared by every reader of LeRobot episodes (this module's load_episode, the OXE hub ports).
    `resample`: True puts the rows on the declared grid by nearest row, False warns naming
    --resample, None warns without naming it (a family that offers no such flag); `cut`: an
    episode cut into parts is never resampled.

    Returns (rows to keep for the declared grid, or None for every row as recorded; what the
    sidecar records, or None when the rows are on the grid).
    """
    ts = cols.get("timestamp")
    if ts is None:
        return None, None
    timing = recorded_timing(ts.reshape(-1), src.fps)
    if timing.on_grid:
        return None, None
    meta = {"measured_fps": round(timing.measured_fps, 4), "declared_fps": src.fps, "max_drift_s": round(timing.drift_s, 6),
            "end_drift_s": round(timing.end_drift_s, 6), "resampled": False}
    if not resample or cut is not None:
        if resample:
            why = "; --resample does not apply to an episode cut into parts"
        else:
            why = "" if resample is None else " (--resample puts them on the declared grid by nearest row)"
        warnings.append(f"{data_file}: {timing.describe()}: rows written one per frame at frame_index / {src.fps:g}, re-timed{why}")
        return None, meta
    try:
        plan = grid_rows(ts.reshape(-1), src.fps)
    except ValueError as err:
        problems.append(f"{data_file}: {timing.describe()}; --resample refused: {err}")
        return None, meta
    warnings.append(f"{data_file}: {timing.describe()}: {plan.describe(int(ts.size), src.fps)}")
    meta.update({"resampled": True, "rows": int(ts.size), "frames": int(plan.rows.size),
                 "repeated": plan.repeated, "skipped": plan.skipped})
    return plan.rows, meta


def open_archives(
    src: str | Path,
    mapping: RobotMapping,
    stack: contextlib.ExitStack,
    *,
    robot_type: str | None = None,
    episodes: set[int] | None = None,
    cut: CutEpisode | None = None,
) -> tuple[list[Archive], list[EpisodeRef], list[EpisodeError]]:
    """Open every archive of `src` (closed by `stack`) and list its episodes.

    Returns (archives, refs to convert, errors to quarantine): an unreadable archive gives one
    `<archive>/*` error, an archive-level problem quarantines each of its episodes.
    `episodes` keeps only these episode indices of every archive; `cut` splits a source episode
    into several (its warnings are added to each of them).
    """
    archives: list[Archive] = []
    refs: list[EpisodeRef] = []
    errors: list[EpisodeError] = []
    held: set[int] = set()  # episode indices of the readable archives (an --episodes id must be in one)
    for path in find_archives(src):
        arc = prepare_archive(path, mapping, robot_type, archive_name(path, src))
        if arc.source is not None:
            stack.callback(arc.source.close)
        archives.append(arc)
        if arc.source is None:
            errors.append(EpisodeError(f"{arc.name}/*", arc.problems, file=str(path)))
            continue
        held.update(ep.index for ep in arc.source.episodes)
        for ep in arc.source.episodes:
            if episodes is not None and ep.index not in episodes:
                continue
            base = f"{arc.name}/episode_{ep.index:06d}"
            if arc.problems:
                errors.append(EpisodeError(base, arc.problems, file=arc.source.info_path))
                continue
            notes: list[str] = []
            cuts = cut(arc.source, ep, notes) if cut is not None else None
            if notes:
                arc.warnings.extend(notes)
            for c in cuts if cuts is not None else [None]:
                sid = f"{base}/{c.label}" if c is not None and c.label else base
                refs.append(EpisodeRef(len(archives) - 1, ep, sid, c))
    if archives and all(a.source is None for a in archives):  # nothing readable (a clone without git-lfs, ...): refused as a whole
        lines = [p for a in archives for p in a.problems]
        raise RhinoVLAError(
            (f"the dataset at {src} cannot be read" if len(archives) == 1 else f"none of the {len(archives)} datasets at {src} can be read")
            + ", so nothing was written: " + "; ".join(lines[:8]) + (f"; ... ({len(lines)} problems)" if len(lines) > 8 else "")
        )
    if archives and all(a.source is not None and a.problems for a in archives):  # the mapping fits no archive: a config error
        lines = dict.fromkeys(p for a in archives for p in a.problems)
        raise RhinoVLAError(
            f"{Path(mapping.path).name} does not fit {'the dataset' if len(archives) == 1 else f'any of the {len(archives)} datasets'} "
            f"at {src}, so nothing was written: " + "; ".join(list(lines)[:8]) + (f"; ... ({len(lines)} problems)" if len(lines) > 8 else "")
        )
    if episodes and held:
        check_selection(str(src), "--episodes", sorted(episodes), held)
    for view in mapping.views:  # a required view whose mp4s are on disk for no episode fails every one alike: a mapping error
        bound = [r for r in refs if view.key in archives[r.archive].views]
        if view.required and bound and not any(has_view(archives, r, view) for r in bound):
            arc = archives[bound[0].archive]
            assert arc.source is not None
            key = arc.views[view.key].source
            example = arc.source.view_location(bound[0].episode, key)
            raise RhinoVLAError(
                f"view {view.key} (camera {view.camera}) is required by {Path(mapping.path).name}, but none of the {len(bound)} episode(s) "
                f"has its video file (e.g. {example} is missing{stray_hint(arc.source, key)}), so nothing was written; mark the view "
                "`required: false` to convert without it, or fetch the videos"
            )
    return archives, refs, errors
