"""AgiBot World 2026 (AgiBot G2) archives -> LeRobot v3.0 in the 72-D slot contract.

Input (SPEC section 4; the layout with its public sources: converters/fixtures/agibot_g2.py):
`<task>/<start>_<end>.tar.gz` archives (or unpacked trees), each a LeRobot v2.1 dataset under
`data/`, robot_type g2a, read through rhinovla_data.sources.lerobot.LeRobotSource. SRC is one
archive / tree, a task folder, or a folder of task folders; all their episodes go into ONE
output dataset, each recorded in the sidecar as `<task>/<archive>/episode_<index:06d>[/<cut>]`.

The `observation.state` / `action` layout differs between archives (169 / 162 wide) and is
described per archive by `field_descriptions`; the mapping (`schemas/robots/agibot_g2.yaml`)
names parts (`state/joint/position`, ...) and positions inside them, so two archives with
different layouts give the same slot values (rhinovla_data.write.lerobot_ingest checks each
archive against the mapping before any episode is read).

What this module adds, from info.json (keyed by the episode index as a string):
- `key_frame`: a recording with dual `Task Frame` entries is cut into one episode per Task
  Frame, frames [start, end), whose task text is the frame's `frame_detail.comment`
  (`--no-key-frames` converts whole recordings). Overlapping or out-of-range Task Frames are
  dropped with a warning.
- `instruction_segments`: entries of track `default` become the episode's sub-tasks (clipped to
  the cut, frames relative to it); other tracks (e.g. per arm) are kept only in the metadata count.
- task text: the Task Frame comment, else `high_level_instruction`, else the v2.1 tasks
  (which in the release hold a collection name such as "Homestay 1 - Imitation Learning.").
"""

from __future__ import annotations

import argparse
import contextlib
import functools
from pathlib import Path
from typing import Any

from converters.registry import Invocation
from rhinovla_data.contract.mapping import get_robot_mapping
from rhinovla_data.contract.text import TextError, as_text
from rhinovla_data.sources.lerobot import LeRobotEpisode, LeRobotSource
from rhinovla_data.write.episode import Subtask
from rhinovla_data.write.lerobot_ingest import Cut, has_view, load_episode, open_archives
from rhinovla_data.write.shards import RunOptions, convert_sharded
from rhinovla_data.write.summary import WriteSummary

ROBOTS = ("agibot_g2",)
NAME = "agibot-g2"
HELP = "AgiBot World 2026 archives (AgiBot G2; LeRobot v2.1, .tar.gz or unpacked)"
SRC_HELP = "SRC (an AgiBot World 2026 archive, task folder, or a folder of them)"
ROBOT_TYPE = "g2a"
TASK_FRAME = "task frame"  # frame_type_name of the key frames that delimit tasks (case and spaces ignored)
DEFAULT_TRACK = "default"


def _per_episode(info: dict[str, Any], key: str, ep: LeRobotEpisode) -> Any:
    table = info.get(key)
    return table.get(str(ep.index)) if isinstance(table, dict) else None


def _text(value: Any, where: str, warnings: list[str]) -> str:
    """A text field of info.json (contract.text: a list of texts joined, anything else not text left out; both warned)."""
    try:
        text, note = as_text(value, where)
    except TextError as err:
        warnings.append(f"{err}; left out")
        return ""
    if note:
        warnings.append(note)
    return text


def task_frames(src: LeRobotSource, ep: LeRobotEpisode, warnings: list[str]) -> list[tuple[int, int, str]]:
    """The episode's dual Task Frames as (start, end, comment), in order, checked."""
    kf = _per_episode(src.info, "key_frame", ep)
    if not isinstance(kf, dict):
        return []
    where = f"{src.info_path}: key_frame[{ep.index}]"
    frames = []
    for k, e in enumerate(kf.get("dual") or []):
        if not isinstance(e, dict) or " ".join(str(e.get("frame_type_name", "")).lower().split()) != TASK_FRAME:
            continue
        try:
            s, t = int(e["start"]), int(e["end"])
        except (KeyError, TypeError, ValueError):
            warnings.append(f"{where}.dual[{k}]: Task Frame without integer start/end; dropped")
            continue
        if not 0 <= s < t <= ep.length:
            warnings.append(f"{where}.dual[{k}]: frames [{s}, {t}) outside the recording's {ep.length} frames; dropped")
            continue
        detail = e.get("frame_detail")
        comment = _text(detail.get("comment") if isinstance(detail, dict) else None, f"{where}.dual[{k}].frame_detail.comment", warnings)
        frames.append((s, t, comment))
    frames.sort()
    kept = []
    for s, t, c in frames:
        if kept and s < kept[-1][1]:
            warnings.append(f"{where}: Task Frame [{s}, {t}) overlaps [{kept[-1][0]}, {kept[-1][1]}); dropped")
            continue
        kept.append((s, t, c))
    return kept


def segments(src: LeRobotSource, ep: LeRobotEpisode, start: int, end: int, warnings: list[str] | None = None) -> tuple[list[Subtask], int]:
    """Default-track instruction segments inside [start, end) as sub-tasks relative to start;
    also how many entries of other tracks there were."""
    rows = _per_episode(src.info, "instruction_segments", ep) or []
    out, others = [], 0
    warnings = [] if warnings is None else warnings
    where = f"{src.info_path}: instruction_segments[{ep.index}]"
    for k, r in enumerate(rows if isinstance(rows, list) else []):
        if not isinstance(r, dict):
            continue
        if r.get("track", DEFAULT_TRACK) != DEFAULT_TRACK:
            others += 1
            continue
        try:
            s, t = max(int(r["start_frame_index"]), start), min(int(r["end_frame_index"]), end)
        except (KeyError, TypeError, ValueError):
            continue
        text = _text(r.get("instruction"), f"{where}[{k}].instruction", warnings)
        if s < t and text:
            out.append(Subtask(s - start, t - start, text, _text(r.get("skill"), f"{where}[{k}].skill", warnings) or None))
    return out, others


def _instruction(src: LeRobotSource, ep: LeRobotEpisode, warnings: list[str]) -> str | None:
    hl = _per_episode(src.info, "high_level_instruction", ep)
    where = f"{src.info_path}: high_level_instruction[{ep.index}]"
    text = _text(hl.get("high_level_instruction"), where, warnings) if isinstance(hl, dict) else ""
    return text or None


def cut_episode(src: LeRobotSource, ep: LeRobotEpisode, warnings: list[str], *, key_frames: bool = True) -> list[Cut]:
    """One Cut per Task Frame (or the whole recording), with its task text and sub-tasks."""
    frames = task_frames(src, ep, warnings) if key_frames else []
    if not frames:
        subtasks, others = segments(src, ep, 0, ep.length, warnings)
        return [Cut(0, ep.length, _instruction(src, ep, warnings), tuple(subtasks), "", {"other_track_segments": others} if others else {})]
    cuts = []
    for k, (s, t, comment) in enumerate(frames):
        subtasks, others = segments(src, ep, s, t, warnings)
        meta = {"key_frame": {"task_frame": k, "start": s, "end": t}, **({"other_track_segments": others} if others else {})}
        cuts.append(Cut(s, t, comment or _instruction(src, ep, warnings), tuple(subtasks), f"task_frame_{k:02d}", meta))
    return cuts


def convert(
    src: str | Path, out_dir: str | Path, robot: str = "agibot_g2", options: RunOptions = RunOptions(),
    *, episodes: list[int] | None = None, key_frames: bool = True,
) -> WriteSummary:
    """Convert AgiBot World 2026 archives (one, a task folder, or a folder of them) into one dataset.

    `robot` is a shipped robot name or a mapping YAML path (a schema error raises before anything
    is written); `episodes` keeps only these episode indices of every archive; `key_frames` cuts
    recordings at their Task Frames. Bad archives and episodes are quarantined.
    """
    mapping = options.select(get_robot_mapping(robot, NAME))
    # The archives are opened (and .tar.gz extracted) once in this process; sharded workers
    # would each need their own extraction. Refuse rather than silently run serially.
    options.require_in_process("agibot-g2 converts in one process (the archives are extracted once)")
    with contextlib.ExitStack() as stack:
        archives, refs, errors = open_archives(
            src, mapping, stack, robot_type=ROBOT_TYPE, episodes=set(episodes) if episodes else None,
            cut=functools.partial(cut_episode, key_frames=key_frames),
        )
        # The loader is a closure over the open archives; shards still make the run resumable.
        return convert_sharded(
            refs, lambda ref, m: load_episode(archives[ref.archive], ref, m), mapping, out_dir, options,
            describe=lambda ref: ref.source_id, pre_quarantined=errors, has_view=functools.partial(has_view, archives),
        )


# -- command line -------------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("src", nargs="?", metavar="SRC", help="an AgiBot World 2026 archive (.tar.gz or unpacked), a task folder of them, or a folder of task folders")
    p.add_argument("--episodes", nargs="+", type=int, metavar="N", help="only these SOURCE episode indices, in every archive (episode_index of its meta/episodes)")
    p.add_argument("--no-key-frames", action="store_true", help="convert whole recordings instead of one episode per key_frame Task Frame")
    p.add_argument(
        "--robot",
        default="agibot_g2",
        metavar="NAME|FILE.yaml",
        help="robot mapping: agibot_g2 (default), or a mapping YAML file",
    )
    p.add_argument("--demo", action="store_true", help="generate two small archives in the release's layout (169- and 162-wide state, "
                   "one long recording with two Task Frames, double-size cameras) and convert them")


def from_args(args: argparse.Namespace) -> Invocation:
    get_robot_mapping(args.robot, NAME)  # a schema error stops here, before anything is generated or written
    return Invocation(args.src, args.robot, {"episodes": args.episodes, "key_frames": not args.no_key_frames})


def demo(tmp: Path, inv: Invocation, _variant: str | None = None) -> Invocation:
    from converters.fixtures import agibot_g2 as fx

    src = fx.demo_archives(tmp / "agibot_world_2026")
    return inv.with_source(src, label=f"2 AgiBot World 2026 archives (2 recordings, 3 Task Frames) at {src}")
