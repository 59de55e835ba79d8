"""AgiBot World 2026 (AgiBot G2) archives -> LeRobot v3.0 in the 72-D slot contract.

Input (SPEC section 4): archives of LeRobot v2.1 datasets (robot_type g2a), `.tar.gz` or
unpacked, read through rhinovla_data.lerobot_source.LeRobotSource. SRC is one archive / tree,
or a directory of them; all their episodes go into ONE output dataset, each recorded in the
sidecar as `<archive>/episode_<index:06d>`.

The `observation.state` / `action` layout differs between archives and is described per
archive by `field_descriptions` in info.json. The mapping (`schemas/robots/agibot_g2.yaml`)
names sub-fields, and the columns inside them by position or by name, so two archives with
different layouts give the same slot values. Per archive, before any episode is read:
- a sub-field (or a named column) used by a REQUIRED entry that the archive does not describe
  quarantines all of that archive's episodes, with a reason naming its info.json and the
  sub-field; so does a malformed field_descriptions, an fps other than the mapping's, or a
  camera of the mapping's views that the archive lacks;
- an OPTIONAL entry (head / waist joints) whose sub-field or column name is not there is left
  out for that archive: its slots stay masked and a warning is recorded on every episode.
Task text comes from the v2.1 tasks (task_index -> meta/tasks.jsonl, else episodes.jsonl).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from converters.registry import Converter, register
from rhinovla_data.assemble import assemble
from rhinovla_data.parallel import convert_sharded
from rhinovla_data.episode import SlotEpisode, View
from rhinovla_data.errors import EpisodeError, RhinoVLAError
from rhinovla_data.lerobot_source import INFO, LeRobotEpisode, LeRobotSource, LeRobotSourceError, archive_stem, is_archive
from rhinovla_data.mapping import Entry, RobotMapping, Source, get_robot_mapping
from rhinovla_data.writer import WriteSummary

ROBOTS = ("agibot_g2",)
ROBOT_TYPE = "g2a"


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


def prepare_archive(path: Path, mapping: RobotMapping) -> Archive:
    """Open an archive and check it against the mapping (see the module docstring)."""
    arc = Archive(path)
    try:
        src = LeRobotSource(path)
    except LeRobotSourceError as err:
        arc.problems.append(str(err))
        return arc
    arc.source = src
    if src.robot_type != ROBOT_TYPE:
        arc.warnings.append(f"{src.info_path}: robot_type {src.robot_type!r}, expected {ROBOT_TYPE!r}")
    if abs(src.fps - mapping.fps) > 1e-6:
        arc.problems.append(f"{src.info_path}: fps {src.fps:g} but the mapping {Path(mapping.path).name} is {mapping.fps} fps")
    try:
        state = _reduce("state", mapping.state, src, arc.problems, arc.warnings)
        action = _reduce("action", mapping.action, src, arc.problems, arc.warnings)
    except LeRobotSourceError as err:  # malformed field_descriptions
        arc.problems.append(str(err))
        return arc
    for view in mapping.views:
        if view.source not in src.video_keys:
            arc.problems.append(
                f"{src.info_path}: no video feature {view.source!r} for view {view.key} (camera {view.camera}); has: {', '.join(src.video_keys) or 'none'}"
            )
    arc.mapping = dataclasses.replace(mapping, state=state, action=action)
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
    return SlotEpisode(
        source_id=ref.source_id,
        source_file=data_file,
        arrays=arrays,
        task=task,
        views=views,
        metadata={
            "archive": str(arc.path),
            "episode_index": ep.index,
            "codebase_version": src.version,
            "robot_type": src.robot_type,
        },
        warnings=warnings,
    )


def convert(
    src: str | Path,
    out_dir: str | Path,
    robot: str = "agibot_g2",
    *,
    episodes: list[int] | None = None,
    overwrite: bool = False,
    progress: bool = True,
    resume: bool = False,
    shard_size: int | None = None,
    reencode: bool = False,
) -> WriteSummary:
    """Convert AgiBot World 2026 archives (one, or a directory of them) into one LeRobot v3.0 dataset.

    `robot` is a shipped robot name or a mapping YAML path (a schema error raises before anything
    is written); `episodes` keeps only these episode indices of every archive. Bad archives and
    episodes are quarantined (see the summary and OUT_DIR/meta/quarantine.json).
    """
    mapping = get_robot_mapping(robot)
    paths = find_archives(src)
    wanted = set(episodes) if episodes else None
    with contextlib.ExitStack() as stack:
        archives: list[Archive] = []
        refs: list[EpisodeRef] = []
        errors: list[EpisodeError] = []
        for path in paths:
            arc = prepare_archive(path, mapping)
            if arc.source is not None:
                stack.callback(arc.source.close)
            archives.append(arc)
            if arc.source is None:
                errors.append(EpisodeError(f"{arc.name}/*", arc.problems, file=str(path)))
                continue
            for ep in arc.source.episodes:
                if wanted is not None and ep.index not in wanted:
                    continue
                ref = EpisodeRef(len(archives) - 1, ep, f"{arc.name}/episode_{ep.index:06d}")
                if arc.problems:
                    errors.append(EpisodeError(ref.source_id, arc.problems, file=arc.source.info_path))
                else:
                    refs.append(ref)
        # One process: the archives are opened (and extracted) once here, so the loader is a
        # closure over them; shards still make the run resumable.
        return convert_sharded(
            refs,
            lambda ref, _mapping: load_episode(archives[ref.archive], ref),
            mapping,
            out_dir,
            overwrite=overwrite,
            progress=progress,
            describe=lambda ref: ref.source_id,
            pre_quarantined=errors,
            resume=resume,
            shard_size=shard_size,
            reencode=reencode,
        )


# -- command line -------------------------------------------------------------------------


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("src", nargs="?", metavar="SRC", help="an AgiBot World 2026 archive (.tar.gz or unpacked LeRobot v2.1 tree), or a directory of them")
    p.add_argument("--episodes", nargs="+", type=int, metavar="N", help="only these episode indices (of every archive)")
    p.add_argument(
        "--robot",
        default="agibot_g2",
        metavar="NAME|FILE.yaml",
        help="robot mapping: agibot_g2 (default), or a mapping YAML file",
    )
    p.add_argument("--demo", action="store_true", help="generate two demo archives (different layouts, one packed) and convert them")


def _run(args: argparse.Namespace) -> int:
    from converters import lerobot_fixtures as fx
    from converters.cli import finish_conversion

    get_robot_mapping(args.robot)  # a schema error stops here, before anything is generated or written
    sharded = [
        opt
        for opt, on in (
            ("--workers", getattr(args, "workers", 1) not in (None, 1)),
            ("--executor", getattr(args, "executor", "local") not in (None, "local")),
        )
        if on
    ]
    if sharded:
        # The archives are opened (and .tar.gz extracted) once in this process; sharded workers
        # would each need their own extraction. Refuse rather than silently run serially.
        raise RhinoVLAError(f"agibot-g2 converts in one process (the archives are extracted once); {', '.join(sharded)} not supported yet")
    with tempfile.TemporaryDirectory(prefix="rhinovla-agibot-g2-demo-") as tmp:
        if args.demo:
            if args.src:
                raise RhinoVLAError("--demo generates its own archives; do not pass SRC with it")
            src = Path(tmp) / "archives"
            fx.write_g2_archive(src, "g2_demo_a", [fx.G2Episode(0), fx.G2Episode(1)])
            fx.write_g2_archive(src, "g2_demo_b", [fx.G2Episode(0, seed=7)], order=tuple(reversed(fx.G2_ORDER)), pack=True)
            print(f"demo: generated 2 AgiBot World 2026 style archives (3 episodes) at {src}")
        elif not args.src:
            raise RhinoVLAError("give SRC (an AgiBot World 2026 archive or a directory of them) or --demo")
        else:
            src = Path(args.src)
        summary = convert(
            src, args.out, args.robot, episodes=args.episodes, overwrite=args.overwrite, progress=not args.quiet,
            resume=args.resume, shard_size=args.shard_size, reencode=args.reencode,
        )
    return finish_conversion(summary, args)


register(
    Converter(
        name="agibot-g2",
        help="AgiBot World 2026 archives (AgiBot G2; LeRobot v2.1, .tar.gz or unpacked)",
        robots=ROBOTS,
        add_arguments=_add_arguments,
        run=_run,
    )
)
