"""AgiBot G1 raw recordings -> LeRobot v3.0 in the 72-D slot contract, in both published layouts.

AgiBot World Beta (SPEC section 4; OpenDriveLab/AgiBot-World@d99b20fcc1235a1d35b067460f33690366b3fe1e:
scripts/convert_to_lerobot.py reads the same layout, `converters/fixtures/agibot.py` writes it):
    task_info/task_<task_id>.json
    observations/<task_id>/<episode_id>/videos/*.mp4, depth/head_depth_<frame:06d>.png
    proprio_stats/<task_id>/<episode_id>/proprio_stats.h5
AgiBot A2D in-house recordings (the layout and its sources: converters/fixtures/agibot.py):
    <job_id>/<robot SN>/<episode_id>/aligned_joints.h5, data_info.json, meta_info.json,
        parameters/camera/*, head_color.mp4 ... or camera/<frame>/head_color.jpg, head_depth.png
The HDF5 keys are the same in both (`aligned_joints.h5` may also hold one group per frame);
RAW_ROOT is the Beta tree, or an A2D job / SN / episode folder or a folder of jobs (detected).
Task texts: `english_task_name` / `english_action_text` are preferred where present (A2D writes
Chinese `task_name` / `action_text`); the original texts are kept in the sidecar's metadata.
The field -> slot mapping is data (`schemas/robots/agibot_g1*.yaml`); a view lists the places its
frames can be (`source: [videos/head_color.mp4, head_color.mp4, "camera/{frame}/head_color.jpg"]`),
the first that exists for an episode is used.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from converters.registry import Invocation
from rhinovla_data.contract.errors import EpisodeError, RhinoVLAError
from rhinovla_data.contract.inputs import InputError, read_json, require_regular
from rhinovla_data.contract.lazy import lazy_import
from rhinovla_data.contract.mapping import RobotMapping, ViewSpec, get_robot_mapping
from rhinovla_data.contract.problems import check_selection
from rhinovla_data.contract.text import TextError, as_text
from rhinovla_data.sources.frames import FrameSource, PngSequence, VideoFile
from rhinovla_data.write.assemble import assemble
from rhinovla_data.write.episode import SlotEpisode, Subtask, View
from rhinovla_data.write.shards import RunOptions, convert_sharded
from rhinovla_data.write.summary import WriteSummary

h5py = lazy_import("h5py")  # imported on first use: `--help` and `--list` stay fast

log = logging.getLogger(__name__)

ROBOTS = ("agibot_g1", "agibot_g1_dexhand")
NAME = "agibot"
HELP = "AgiBot World Beta raw trees (AgiBot G1, grippers or dexterous hands)"
SRC_HELP = "RAW_ROOT (an AgiBot World Beta raw tree)"
H5_NAME = "proprio_stats.h5"


@dataclass(frozen=True)
class EpisodeRef:
    """A Beta episode (task_id, episode_id), or an A2D episode folder (`a2d_dir`)."""

    task_id: str
    episode_id: str
    info: dict[str, Any] | None  # the episode's task_info / data_info object; None when missing
    info_file: str
    a2d_dir: str | None = None  # A2D: the episode folder; source_id is its path below RAW_ROOT (in task_id)

    @property
    def source_id(self) -> str:
        return self.task_id if self.a2d_dir else f"task_{self.task_id}/episode_{self.episode_id}"


def texts(info: dict[str, Any], where: str = "task_info") -> tuple[str, dict[str, str], list[str]]:
    """(instruction, originals, notes): the English task name where one is given (with the scene text
    only when it is English too), else task_name + init_scene_text; originals that were not used.

    Each field goes through contract.text.as_text: a list of texts is joined (noted), a field that
    is not text raises TextError when it is the task name used, and is dropped (noted) otherwise."""
    notes: list[str] = []

    def text(key: str, required: bool) -> str:
        try:
            value, note = as_text(info.get(key), f"{where}.{key}")
        except TextError as err:
            if required:
                raise
            notes.append(f"{err}; left out")
            return ""
        if note:
            notes.append(note)
        return value

    english = text("english_task_name", False)
    if not english:
        return compose_task(text("task_name", True), text("init_scene_text", False)), {}, notes
    originals = {k: v for k in ("task_name", "init_scene_text") if (v := text(k, False))}
    return compose_task(english, text("english_init_scene_text", False)), originals, notes


def compose_task(task_name: str, init_scene_text: str | None) -> str:
    """`task_name` + `init_scene_text` as one instruction: "Pick up the cup. The cup is on the table."."""
    name = " ".join(str(task_name).split())
    scene = " ".join(str(init_scene_text or "").split())
    if not scene:
        return name
    return f"{name}{'' if name.endswith(('.', '!', '?')) else '.'} {scene}"


def _load_task_info(path: Path) -> tuple[dict[str, dict], str | None]:
    try:
        doc = read_json(path, "task_info")  # a FIFO, a device, bytes that are not UTF-8, text that is not JSON: named
    except InputError as err:
        return {}, str(err)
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
        a2d = find_a2d(root)
        if a2d:
            if tasks:
                raise RhinoVLAError(f"{root}: --tasks selects AgiBot World Beta task ids; an A2D tree has none (use --episodes EPISODE_ID)")
            return discover_a2d(root, a2d, episodes)
        raise RhinoVLAError(
            f"{root}: not an AgiBot raw tree (expected task_info/ and proprio_stats/ of AgiBot World Beta, or "
            f"A2D episode folders <job>/<SN>/<episode>/{A2D_H5} up to {A2D_DEPTH} levels down)"
        )
    task_ids = sorted({p.name for p in (root / "proprio_stats").iterdir() if p.is_dir()} | {
        p.stem.removeprefix("task_") for p in (root / "task_info").glob("task_*.json")
    }, key=lambda s: (len(s), s))
    if tasks:
        check_selection(str(root), "--tasks", tasks, task_ids)
        task_ids = [t for t in task_ids if t in set(tasks)]
    refs: list[EpisodeRef] = []
    errors: list[EpisodeError] = []
    seen: set[str] = set()
    for tid in task_ids:
        info_path = root / "task_info" / f"task_{tid}.json"
        infos, problem = _load_task_info(info_path) if os.path.lexists(info_path) else ({}, None)
        proprio_dir = root / "proprio_stats" / tid
        on_disk = {p.name for p in proprio_dir.iterdir() if p.is_dir()} if proprio_dir.is_dir() else set()
        seen |= on_disk | set(infos)
        for eid in sorted(on_disk | set(infos), key=lambda s: (len(s), s)):
            if episodes and eid not in episodes:
                continue
            ref = EpisodeRef(tid, eid, infos.get(eid), str(info_path))
            if problem:
                errors.append(EpisodeError(ref.source_id, [problem], file=str(info_path)))
            else:
                refs.append(ref)
    if episodes:
        check_selection(str(root), "--episodes", episodes, seen)
    return refs, errors


A2D_H5 = "aligned_joints.h5"
A2D_DEPTH = 3  # RAW_ROOT may be a folder of jobs, a job, an SN folder or one episode folder


def find_a2d(root: Path) -> list[Path]:
    """A2D episode folders (holding aligned_joints.h5) at or below root, up to A2D_DEPTH levels down."""
    if not root.is_dir():
        return []
    found = [root] if (root / A2D_H5).is_file() else []
    level = [root]
    for _ in range(A2D_DEPTH if not found else 0):
        level = [c for d in level for c in sorted(d.iterdir()) if c.is_dir() and not c.name.startswith(".")]
        found += [d for d in level if (d / A2D_H5).is_file()]
    return sorted(found)


def discover_a2d(root: Path, dirs: list[Path], episodes: list[str] | None) -> tuple[list[EpisodeRef], list[EpisodeError]]:
    if episodes:
        check_selection(str(root), "--episodes", episodes, (d.name for d in dirs))
    refs, errors = [], []
    for d in dirs:
        if episodes and d.name not in episodes:
            continue
        rel = d.relative_to(root).as_posix() if d != root else d.name
        info_file = d / "data_info.json"
        try:
            info = read_json(info_file, "data_info.json") if os.path.lexists(info_file) else None
            if info is not None and not isinstance(info, dict):
                raise InputError(info_file, f"data_info.json must be a JSON object, got {type(info).__name__}")
        except InputError as err:  # a FIFO, not UTF-8, not JSON, ...
            errors.append(EpisodeError(rel, [str(err)], file=str(info_file)))
            continue
        refs.append(EpisodeRef(rel, d.name, info, str(info_file), a2d_dir=str(d)))
    return refs, errors


def _subtasks(ref: EpisodeRef, n: int, warnings: list[str]) -> list[Subtask]:
    out = []
    label = (ref.info or {}).get("label_info")
    configs = (label.get("action_config") if isinstance(label, dict) else None) or []
    for k, c in enumerate(configs if isinstance(configs, list) else []):
        where = f"{ref.info_file}: episode {ref.episode_id} action_config[{k}]"
        try:
            s, e = int(c["start_frame"]), int(c["end_frame"])
            original, note = as_text(c.get("action_text"), f"{where}.action_text")
            english, english_note = as_text(c.get("english_action_text"), f"{where}.english_action_text")
            skill = as_text(c.get("skill"), f"{where}.skill")[0] or None
            text = english or original
            if not text:
                raise KeyError("action_text")
        except TextError as err:
            warnings.append(f"{err}; sub-task dropped")
            continue
        except (KeyError, TypeError, ValueError, AttributeError):
            warnings.append(f"{where} lacks start_frame/end_frame/action_text; dropped")
            continue
        warnings += [n for n in (note, english_note) if n]
        if not 0 <= s < e or s >= n:
            warnings.append(f"{ref.info_file}: action_config[{k}] frames [{s}, {e}) outside the episode's {n} frames; dropped")
            continue
        if e > n:
            warnings.append(f"{ref.info_file}: action_config[{k}] end_frame {e} > {n} frames; clipped")
            e = n
        out.append(Subtask(s, e, text, skill, original if original and original != text else None))
    return out


def _view_source(obs_dir: Path, pattern: str, n: int, spec: ViewSpec) -> FrameSource:
    if "{frame" in pattern:  # depth images are millimetres: 16-bit PNGs only (an 8-bit one is refused per frame)
        return PngSequence(str(obs_dir), pattern, n, bits=16 if spec.modality == "depth" else None)
    return VideoFile(str(obs_dir / pattern))


def _present(obs_dir: Path, pattern: str) -> bool:
    # lexists, not is_file: a FIFO, directory or dangling link in a camera's place is refused by name when read (frames.py), not skipped
    return os.path.lexists(obs_dir / (pattern.format(frame=0) if "{frame" in pattern else pattern))


def _obs_dir(raw_root: Path, ref: EpisodeRef) -> Path:
    return Path(ref.a2d_dir) if ref.a2d_dir else raw_root / "observations" / ref.task_id / ref.episode_id


def has_view(raw_root: str, ref: EpisodeRef, view: ViewSpec) -> bool:
    """Does the episode have one of the view's sources? (for shards.run_views)"""
    obs = _obs_dir(Path(raw_root), ref)
    return any(_present(obs, c) for c in view.candidates)


def encode_mixed_views(mapping: RobotMapping, refs: list[EpisodeRef], raw_root: str) -> RobotMapping:
    """Views that the run's A2D episodes record in mixed forms (mp4 here, one image per frame there)
    are encoded for every episode: one dataset view holds one stream (file checks only)."""
    a2d = [r for r in refs if r.a2d_dir]
    if not a2d:
        return mapping
    views = []
    for v in mapping.views:
        forms = {("images" if "{frame" in c else "video") for r in a2d for c in v.candidates if _present(Path(r.a2d_dir), c)}
        if len(forms) > 1:
            log.info("view %s: episodes record it as mp4 and as images; every episode is encoded", v.key)
            v = dataclasses.replace(v, encode=True)
        views.append(v)
    return dataclasses.replace(mapping, views=tuple(views))


H5_MIN_CAP = 64 << 20  # bytes one dataset may declare whatever the file size (a long real episode is ~10 MB)
H5_EXPANSION = 100  # declared bytes per file byte: HDF5 fill values let a 38 KB file "hold" 10^8 rows


def _h5_getter(f: h5py.File, refused: dict[str, str]):
    """get(key) over whole-array datasets, or over one group per frame ("0", "1", ...) stacked.

    Nothing is read whose declared size the file cannot hold (or, once `limit_rows` is set, that
    is longer than the episode): such a field reads as absent and `refused[key]` says why, so an
    optional one is masked and a required one quarantines the episode, never an allocation of GBs.
    The same for a dataset without a dataspace (h5py.Empty) and, one group per frame, a field
    some frame lacks or holds in another shape.
    `declared_rows(key)` gives a field's row count from its shape alone (to bound the timestamp,
    which defines the episode's length, by the state fields before it is read).
    """
    from rhinovla_data.sources import hdf5  # h5py's low-level reads; imported here, where h5py is (--help imports neither)

    groups = {k: g for k in f if k.isdigit() and hdf5.is_group(g := hdf5.node(f.id, k))}  # the A2D layout: one group per frame
    frames = sorted(groups, key=int)
    size = Path(f.filename).stat().st_size
    node_at = functools.cache(functools.partial(hdf5.node, f.id))  # path -> low-level object or None: one lookup each

    cap = max(H5_MIN_CAP, H5_EXPANSION * size)
    limit_rows: list[int] = []  # [n] once the episode length is known

    def fits(key: str, nodes: list, shapes: list, rows: int | None) -> bool:
        """May these datasets (one whole array, or one per frame group) be read as `rows` rows?"""
        if None in shapes:
            refused[key] = "is an HDF5 dataset without a dataspace (h5py.Empty: no values); not read (rule: a field holds one row per frame)"
            return False
        odd = next((k for k, s in enumerate(shapes) if s != shapes[0]), None)  # (only frame groups can differ)
        if odd is not None:
            refused[key] = f"frame {frames[odd]} has shape {shapes[odd]}, frame {frames[0]} {shapes[0]}; not read (rule: one shape per field in every frame)"
            return False
        rows = rows if rows is not None else (shapes[0][0] if shapes[0] else 1)
        declared = len(shapes) * math.prod(shapes[0]) * max(n.dtype.itemsize for n in nodes)
        if declared > cap:
            shape = shapes[0] if len(nodes) == 1 else f"{len(nodes)} x {shapes[0]}"
            refused[key] = f"declares shape {shape} ({declared / 2**20:.0f} MiB), more than the {size / 2**10:.0f} KiB file can hold; not read (rule: declared shapes fit the file and the episode)"
        elif limit_rows and rows > 2 * limit_rows[0] + 16:
            refused[key] = f"declares {rows} rows, the episode has {limit_rows[0]} frames; not read (rule: declared shapes fit the file and the episode)"
        else:
            return True
        return False

    def declared_rows(key: str) -> int | None:
        """The rows a field declares (its shape, nothing read); None when absent or not a dataset."""
        node = node_at(key)
        if hdf5.is_dataset(node):
            return int(node.shape[0]) if node.shape else 1
        if frames and node_at(f"{frames[0]}/{key}") is not None:
            return len(frames)
        return None

    def get(key: str) -> np.ndarray | None:
        node = node_at(key)
        if hdf5.is_dataset(node):  # one whole array
            shape = node.shape
            return hdf5.read(node, shape) if fits(key, [node], [shape], None) else None
        first = hdf5.node(groups[frames[0]], key) if frames else None
        if not hdf5.is_dataset(first):  # absent (or not a dataset) in frame 0: not a field of this file
            return None
        rows = [first, *(hdf5.node(groups[k], key) for k in frames[1:])]
        if lost := next((k for k, r in zip(frames, rows, strict=True) if not hdf5.is_dataset(r)), None):
            refused[key] = f"frame {lost} has no dataset {key}, frame {frames[0]} has; not read (rule: every frame group holds the field)"
            return None
        shapes = [r.shape for r in rows]
        return np.stack([hdf5.read(r, s) for r, s in zip(rows, shapes, strict=True)]) if fits(key, rows, shapes, len(rows)) else None

    return get, declared_rows, len(frames), limit_rows


def load_episode(raw_root: str | Path, ref: EpisodeRef, mapping: RobotMapping) -> SlotEpisode:
    """Read one raw episode into slot space. Raises EpisodeError listing every problem found."""
    root = Path(raw_root)
    h5_path = Path(ref.a2d_dir) / A2D_H5 if ref.a2d_dir else root / "proprio_stats" / ref.task_id / ref.episode_id / H5_NAME
    problems: list[str] = []
    task, originals, text_notes = "", {}, []
    if ref.info is None:
        problems.append(f"{ref.info_file}: {'missing' if ref.a2d_dir else f'task_info has no entry for episode {ref.episode_id}'}")
    else:
        try:
            task, originals, text_notes = texts(ref.info, f"{ref.info_file}: episode {ref.episode_id}")
        except TextError as err:
            problems.append(str(err))
        else:
            if not task:
                problems.append(f"{ref.info_file}: episode {ref.episode_id} has no task_name (task text is required)")
    if not os.path.lexists(h5_path):
        problems.append(f"{h5_path}: proprio_stats file missing")
        raise EpisodeError(ref.source_id, problems, file=str(h5_path))
    try:
        require_regular(h5_path, "HDF5 file")  # h5py would block on a FIFO forever
        f = h5py.File(h5_path, "r")
    except InputError as err:
        raise EpisodeError(ref.source_id, problems + [str(err)], file=str(h5_path)) from err
    except OSError as err:
        raise EpisodeError(ref.source_id, problems + [f"unreadable HDF5 ({err})"], file=str(h5_path)) from err
    with f:
        refused: dict[str, str] = {}
        get, declared_rows, grouped, limit_rows = _h5_getter(f, refused)
        # The timestamp defines the episode's frames, so the row cap of the other fields comes from it;
        # it is itself bounded by the state the mapping reads (a 12-row state beside an 8e6-row timestamp)
        state_rows = [r for r in (declared_rows(s.field) for e in mapping.state for s in e.sources) if r]
        if state_rows:
            limit_rows.append(max(state_rows))
        ts = get("timestamp")
        ts = ts if ts is not None else get("main_timestamp")
        limit_rows.clear()
        if ts is None or ts.size == 0:
            why = "; ".join(f"{k}: {v}" for k, v in refused.items())
            problems.append(f"field timestamp: missing or empty (it defines the episode's frames){' (' + why + ')' if why else ''}")
            raise EpisodeError(ref.source_id, problems, file=str(h5_path))
        n = int(ts.shape[0])
        limit_rows.append(n)
        warnings: list[str] = []
        if n > 1 and np.any(np.diff(ts.astype(np.int64)) <= 0):
            warnings.append("field timestamp: not strictly increasing")
        arrays, slot_problems = assemble(mapping, get, n)
        problems += slot_problems
        required = {s.field for e in (*mapping.state, *mapping.action) if e.required for s in e.sources}
        for key, why in refused.items():
            (problems if slot_problems and key in required else warnings).append(f"field {key}: {why}")
    if problems:
        raise EpisodeError(ref.source_id, problems, file=str(h5_path))
    obs_dir = _obs_dir(root, ref)
    views = []
    for spec in mapping.views:
        found = next((c for c in spec.candidates if _present(obs_dir, c)), None)
        if found is not None:  # else: the writer quarantines the episode, naming the view
            views.append(View(spec, _view_source(obs_dir, found, n, spec)))
    info = ref.info or {}
    warnings += text_notes
    metadata: dict[str, Any] = {"episode_id": ref.episode_id}
    if ref.a2d_dir:
        metadata.update({"layout": "a2d", "episode_dir": ref.a2d_dir, **({"h5_layout": "frame_groups"} if grouped else {})})
        metadata.update({k: info[k] for k in ("job_id", "task_id", "sn_code") if k in info})
    else:
        metadata["task_id"] = ref.task_id
    if originals:
        metadata["original_texts"] = originals
    return SlotEpisode(
        source_id=ref.source_id,
        source_file=str(h5_path),
        arrays=arrays,
        task=task,
        views=views,
        subtasks=_subtasks(ref, n, warnings),
        metadata=metadata,
        warnings=warnings,
    )


# -- command line -------------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("raw_root", nargs="?", metavar="RAW_ROOT", help="AgiBot World Beta raw tree (task_info/, observations/, proprio_stats/), "
                   "or AgiBot A2D recordings (<job>/<SN>/<episode>/aligned_joints.h5: a folder of jobs, a job, an SN or an episode folder)")
    p.add_argument("--tasks", nargs="+", metavar="ID", help="only these task ids (e.g. 327 351)")
    p.add_argument("--episodes", nargs="+", metavar="ID", help="only these SOURCE episode ids (episode_id of the raw tree, e.g. 648642; A2D: the episode folder name)")
    p.add_argument(
        "--robot",
        default="agibot_g1",
        metavar="NAME|FILE.yaml",
        help=f"robot mapping: {' or '.join(ROBOTS)} (default agibot_g1), or a mapping YAML file",
    )
    p.add_argument("--demo", nargs="?", const="beta", choices=("beta", "a2d"), help="generate a built-in raw demo (AgiBot World Beta tree, default; or a2d: A2D recordings) and convert it")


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
    mapping = get_robot_mapping(robot, NAME)
    refs, errors = discover(raw_root, tasks, episodes)
    root = str(Path(raw_root).absolute())
    mapping = encode_mixed_views(mapping, refs, root)
    return convert_sharded(
        refs, functools.partial(load_episode, root), mapping, out_dir, options, describe=_describe, pre_quarantined=errors,
        has_view=functools.partial(has_view, root), prefetch=True,  # every episode reads its own files
    )


def from_args(args: argparse.Namespace) -> Invocation:
    get_robot_mapping(args.robot, NAME)  # a schema error stops here, before anything is generated or written
    return Invocation(args.raw_root, args.robot, {"tasks": args.tasks, "episodes": args.episodes})


def demo(tmp: Path, inv: Invocation, variant: str | None = None) -> Invocation:
    from converters.fixtures import agibot as fx

    if variant == "a2d":
        eps = [fx.A2DEpisode(12052353), fx.A2DEpisode(12052354, cameras="jpg", h5_layout="frames", depth=False),
               fx.A2DEpisode(12052360, sn="A2D0015AB00062", action_copy=False)]
        root = tmp / "a2d"
        for e in eps:
            fx.write_a2d_episode(root, e)
        return inv.with_source(root, label=f"AgiBot A2D recordings ({len(eps)} episodes of 2 robots) at {root}")
    demo = fx.demo_episodes(inv.robot)
    raw_root = fx.write_raw_tree(tmp, demo)
    return inv.with_source(raw_root, label=f"a raw AgiBot World tree with {len(demo)} episodes at {raw_root}")
