"""AgiBot World Beta (AgiBot G1) raw trees -> LeRobot v3.0 in the 72-D slot contract.

Raw layout (SPEC section 4; `converters/fixtures/agibot.py` writes the same layout):
    task_info/task_<task_id>.json
    observations/<task_id>/<episode_id>/videos/*.mp4, depth/head_depth_<frame:06d>.png
    proprio_stats/<task_id>/<episode_id>/proprio_stats.h5
The field -> slot mapping is data (`schemas/robots/agibot_g1*.yaml`); this module only knows
how the raw tree is laid out and how task text and sub-task annotations are stored.
"""

from __future__ import annotations

import argparse
import functools
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from converters.registry import Invocation
from rhinovla_data.contract.errors import EpisodeError, RhinoVLAError
from rhinovla_data.contract.mapping import RobotMapping, get_robot_mapping
from rhinovla_data.sources.frames import FrameSource, PngSequence, VideoFile
from rhinovla_data.write.assemble import assemble
from rhinovla_data.write.episode import SlotEpisode, Subtask, View
from rhinovla_data.write.shards import RunOptions, convert_sharded
from rhinovla_data.write.summary import WriteSummary

ROBOTS = ("agibot_g1", "agibot_g1_dexhand")
NAME = "agibot"
HELP = "AgiBot World Beta raw trees (AgiBot G1, grippers or dexterous hands)"
SRC_HELP = "RAW_ROOT (an AgiBot World Beta raw tree)"
H5_NAME = "proprio_stats.h5"


@dataclass(frozen=True)
class EpisodeRef:
    task_id: str
    episode_id: str
    info: dict[str, Any] | None  # the episode's task_info object; None when task_info lacks it
    info_file: str

    @property
    def source_id(self) -> str:
        return f"task_{self.task_id}/episode_{self.episode_id}"


def compose_task(task_name: str, init_scene_text: str | None) -> str:
    """`task_name` + `init_scene_text` as one instruction: "Pick up the cup. The cup is on the table."."""
    name = " ".join(str(task_name).split())
    scene = " ".join(str(init_scene_text or "").split())
    if not scene:
        return name
    return f"{name}{'' if name.endswith(('.', '!', '?')) else '.'} {scene}"


def _load_task_info(path: Path) -> tuple[dict[str, dict], str | None]:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as err:
        return {}, f"{path}: unreadable task_info ({err})"
    if not isinstance(doc, list):
        return {}, f"{path}: task_info must be a JSON list of episode objects, got {type(doc).__name__}"
    return {str(e.get("episode_id")): e for e in doc if isinstance(e, dict)}, None


def discover(
    raw_root: str | Path, tasks: list[str] | None = None, episodes: list[str] | None = None
) -> tuple[list[EpisodeRef], list[EpisodeError]]:
    """Every episode of the tree (from proprio_stats/ and task_info/), in (task, episode) order.

    Returns (refs, errors): task_info files that cannot be read quarantine all their episodes.
    """
    root = Path(raw_root)
    if not (root / "task_info").is_dir() or not (root / "proprio_stats").is_dir():
        raise RhinoVLAError(f"{root}: not an AgiBot World raw tree (expected task_info/ and proprio_stats/ directories)")
    task_ids = sorted({p.name for p in (root / "proprio_stats").iterdir() if p.is_dir()} | {
        p.stem.removeprefix("task_") for p in (root / "task_info").glob("task_*.json")
    }, key=lambda s: (len(s), s))
    if tasks:
        unknown = sorted(set(tasks) - set(task_ids))
        if unknown:
            raise RhinoVLAError(f"{root}: unknown task id(s) {', '.join(unknown)}; known: {', '.join(task_ids)}")
        task_ids = [t for t in task_ids if t in set(tasks)]
    refs: list[EpisodeRef] = []
    errors: list[EpisodeError] = []
    for tid in task_ids:
        info_path = root / "task_info" / f"task_{tid}.json"
        infos, problem = _load_task_info(info_path) if info_path.exists() else ({}, None)
        proprio_dir = root / "proprio_stats" / tid
        on_disk = {p.name for p in proprio_dir.iterdir() if p.is_dir()} if proprio_dir.is_dir() else set()
        for eid in sorted(on_disk | set(infos), key=lambda s: (len(s), s)):
            if episodes and eid not in episodes:
                continue
            ref = EpisodeRef(tid, eid, infos.get(eid), str(info_path))
            if problem:
                errors.append(EpisodeError(ref.source_id, [problem], file=str(info_path)))
            else:
                refs.append(ref)
    return refs, errors


def _subtasks(ref: EpisodeRef, n: int, warnings: list[str]) -> list[Subtask]:
    out = []
    configs = ((ref.info or {}).get("label_info") or {}).get("action_config") or []
    for k, c in enumerate(configs):
        try:
            s, e = int(c["start_frame"]), int(c["end_frame"])
            text = str(c["action_text"])
        except (KeyError, TypeError, ValueError):
            warnings.append(f"{ref.info_file}: episode {ref.episode_id} action_config[{k}] lacks start_frame/end_frame/action_text; dropped")
            continue
        if not 0 <= s < e or s >= n:
            warnings.append(f"{ref.info_file}: action_config[{k}] frames [{s}, {e}) outside the episode's {n} frames; dropped")
            continue
        if e > n:
            warnings.append(f"{ref.info_file}: action_config[{k}] end_frame {e} > {n} frames; clipped")
            e = n
        out.append(Subtask(s, e, text, c.get("skill")))
    return out


def _view_source(obs_dir: Path, pattern: str, n: int) -> FrameSource:
    if "{frame" in pattern:
        sub = Path(pattern)
        return PngSequence(str(obs_dir / sub.parent), sub.name, n)
    return VideoFile(str(obs_dir / pattern))


def load_episode(raw_root: str | Path, ref: EpisodeRef, mapping: RobotMapping) -> SlotEpisode:
    """Read one raw episode into slot space. Raises EpisodeError listing every problem found."""
    root = Path(raw_root)
    h5_path = root / "proprio_stats" / ref.task_id / ref.episode_id / H5_NAME
    problems: list[str] = []
    if ref.info is None:
        problems.append(f"{ref.info_file}: task_info has no entry for episode {ref.episode_id}")
    elif not str(ref.info.get("task_name") or "").strip():
        problems.append(f"{ref.info_file}: episode {ref.episode_id} has no task_name (task text is required)")
    if not h5_path.exists():
        problems.append(f"{h5_path}: proprio_stats file missing")
        raise EpisodeError(ref.source_id, problems, file=str(h5_path))
    try:
        f = h5py.File(h5_path, "r")
    except OSError as err:
        raise EpisodeError(ref.source_id, problems + [f"unreadable HDF5 ({err})"], file=str(h5_path)) from err
    with f:

        def get(key: str) -> np.ndarray | None:
            node = f.get(key)
            return node[()] if isinstance(node, h5py.Dataset) else None

        ts = get("timestamp")
        if ts is None or ts.size == 0:
            problems.append("field timestamp: missing or empty (it defines the episode's frames)")
            raise EpisodeError(ref.source_id, problems, file=str(h5_path))
        n = int(ts.shape[0])
        warnings: list[str] = []
        if n > 1 and np.any(np.diff(ts.astype(np.int64)) <= 0):
            warnings.append("field timestamp: not strictly increasing")
        arrays, slot_problems = assemble(mapping, get, n)
        problems += slot_problems
    if problems:
        raise EpisodeError(ref.source_id, problems, file=str(h5_path))
    obs_dir = root / "observations" / ref.task_id / ref.episode_id
    views = [View(spec, _view_source(obs_dir, spec.source, n)) for spec in mapping.views]
    info = ref.info or {}
    return SlotEpisode(
        source_id=ref.source_id,
        source_file=str(h5_path),
        arrays=arrays,
        task=compose_task(info.get("task_name", ""), info.get("init_scene_text")),
        views=views,
        subtasks=_subtasks(ref, n, warnings),
        metadata={"task_id": ref.task_id, "episode_id": ref.episode_id},
        warnings=warnings,
    )


# -- command line -------------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("raw_root", nargs="?", metavar="RAW_ROOT", help="AgiBot World Beta raw tree (task_info/, observations/, proprio_stats/)")
    p.add_argument("--tasks", nargs="+", metavar="ID", help="only these task ids (e.g. 327 351)")
    p.add_argument("--episodes", nargs="+", metavar="ID", help="only these SOURCE episode ids (episode_id of the raw tree, e.g. 648642)")
    p.add_argument(
        "--robot",
        default="agibot_g1",
        metavar="NAME|FILE.yaml",
        help=f"robot mapping: {' or '.join(ROBOTS)} (default agibot_g1), or a mapping YAML file",
    )
    p.add_argument("--demo", action="store_true", help="generate the built-in raw demo tree and convert it")


def _describe(ref: EpisodeRef) -> str:
    return ref.source_id


def convert(
    raw_root: str | Path, out_dir: str | Path, robot: str = "agibot_g1", options: RunOptions = RunOptions(),
    *, tasks: list[str] | None = None, episodes: list[str] | None = None,
) -> WriteSummary:
    """Convert an AgiBot World Beta raw tree into one LeRobot v3.0 dataset at `out_dir`.

    `robot` is a shipped robot name or a mapping YAML path; a schema error raises before anything
    is written. Bad episodes are quarantined (see the returned summary and meta/quarantine.json).
    Runs sharded (rhinovla_data.write.shards): `options.workers` processes or Ray, resumable.
    """
    mapping = get_robot_mapping(robot)
    refs, errors = discover(raw_root, tasks, episodes)
    load = functools.partial(load_episode, str(Path(raw_root).absolute()))
    return convert_sharded(refs, load, mapping, out_dir, options, describe=_describe, pre_quarantined=errors)


def from_args(args: argparse.Namespace) -> Invocation:
    get_robot_mapping(args.robot)  # a schema error stops here, before anything is generated or written
    return Invocation(args.raw_root, args.robot, {"tasks": args.tasks, "episodes": args.episodes})


def demo(tmp: Path, inv: Invocation, _variant: str | None = None) -> Invocation:
    from converters.fixtures import agibot as fx

    demo = fx.demo_episodes(inv.robot)
    raw_root = fx.write_raw_tree(tmp, demo)
    return inv.with_source(raw_root, label=f"a raw AgiBot World tree with {len(demo)} episodes at {raw_root}")
