"""ROS 1 bags, ROS 2 bags (sqlite3 .db3 and MCAP) and protobuf MCAP files -> LeRobot v3.0 in the 72-D slot contract.

One bag (a ROS 1 `.bag` file, a ROS 2 bag directory with metadata.yaml, or a bare `.mcap` / `.db3`
file: ROS 2 CDR channels, or protobuf ones as Galbot records them) is one episode, or one per
segment when a required topic falls silent for longer than --max-gap-ms (or it is quarantined,
--on-gap quarantine): frames are never spliced across a gap.
The mapping is an ordinary robot mapping (`converter: rosbag`, same schema as
schemas/robots/*.yaml) whose source fields name a topic and a message field:

    {field: /joint_states/position, names: [joint1, joint2]}   sensor_msgs/JointState, by joint name
    {field: /gripper/width, index: [0]}                         a topic alone: std_msgs scalars/arrays `.data`
    {field: /odom/twist/twist/linear/x, index: [0]}             any numeric field path below the topic
    views: [{camera: /cam/image_raw, source: /cam/image_raw, role: head, modality: rgb}]

Reading (discovery and backends: rhinovla_data.sources.rosbag; one bag onto the frame grid, faults,
gaps and segments: rhinovla_data.sources.bag_read) lives in rhinovla_data; this module is the
mapping and the command line around it.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import logging
from pathlib import Path
from typing import Any

from converters.registry import Invocation
from rhinovla_data.contract.errors import RhinoVLAError
from rhinovla_data.contract.mapping import RobotMapping, get_robot_mapping
from rhinovla_data.contract.sidecar import SIDECAR, iter_episodes
from rhinovla_data.sources import ros
from rhinovla_data.sources.bag_read import read_bag, segment_refs
from rhinovla_data.sources.rosbag import (  # noqa: F401  (re-exported: galbot and the tests use them from here)
    DEFAULT_MAX_GAP_MS,
    DEFAULT_TOLERANCE_MS,
    GAP_MODES,
    STAMP_MODES,
    BagRef,
    Settings,
    discover,
    has_view,
)
from rhinovla_data.write.assemble import assemble
from rhinovla_data.write.episode import SlotEpisode, View
from rhinovla_data.write.shards import RunOptions, convert_sharded
from rhinovla_data.write.summary import WriteSummary

log = logging.getLogger(__name__)

CONVERTER = "rosbag"
NAME = CONVERTER
HELP = "ROS 1 bags, ROS 2 bags (sqlite3, MCAP) and protobuf .mcap files with a topic -> slot mapping YAML (--mapping)"
SRC_HELP = "BAG..."
ROBOTS: tuple[str, ...] = ()  # mappings are user files (configs/rosbag/*.yaml), not shipped robots


def load_episode(ref: BagRef, mapping: RobotMapping, settings: Settings = Settings()) -> SlotEpisode:
    """Read one bag into slot space on the aligned frame grid. Raises EpisodeError listing every problem."""
    bag = read_bag(ref, mapping, assemble, settings)
    return SlotEpisode(
        source_id=bag.source_id,
        source_file=bag.source_file,
        arrays=bag.arrays,
        task=settings.task or ref.source_id,
        views=[View(spec, src) for spec, src in bag.views],
        metadata=bag.metadata,
        warnings=bag.warnings,
    )


# -- library entry point -----------------------------------------------------------------------


def load_mapping(path: str | Path) -> RobotMapping:
    mapping = get_robot_mapping(str(path))
    if mapping.converter != CONVERTER:
        raise RhinoVLAError(f"{path}: mapping is for converter {mapping.converter!r}; `rhinovla-convert rosbag` reads `converter: {CONVERTER}` mappings")
    return mapping


def convert(
    bags: list[str | Path], out_dir: str | Path, mapping: str | Path, options: RunOptions = RunOptions(),
    *, settings: Settings = Settings(), episodes: list[dict[str, Any]] | None = None,
) -> WriteSummary:
    """Convert bags (one episode each) into one LeRobot v3.0 dataset at `out_dir`.

    `mapping` is a mapping YAML (`converter: rosbag`); a schema error raises before anything is
    written. A bag with gaps (`settings.max_gap_ms`) becomes one episode per segment
    (`settings.on_gap="split"`, read once more for its stamps first) or is quarantined. `episodes`,
    when given, receives one row per episode: source, status, grid / kept / dropped frame counts
    (the alignment report the CLI prints).
    """
    settings.check()
    m = load_mapping(mapping)
    refs = segment_refs(discover(bags), m, settings)
    fps = settings.fps or m.fps
    run_mapping = m if fps == m.fps else dataclasses.replace(m, fps=fps)
    load = functools.partial(load_run_episode, settings=settings, mapping=m)
    summary = convert_sharded(refs, load, run_mapping, out_dir, options, describe=_describe, has_view=has_view)
    if episodes is not None:
        episodes.extend(alignment_rows(summary, refs))
    return summary


def _describe(ref: BagRef) -> str:
    return ref.source_id


def load_run_episode(
    ref: BagRef, run_mapping: RobotMapping, *, settings: Settings, mapping: RobotMapping,
) -> SlotEpisode:
    """One bag with the run's views (`--views`, optional views no bag has left out)."""
    return load_episode(ref, dataclasses.replace(mapping, views=run_mapping.views), settings)


def alignment_rows(summary: WriteSummary, refs: list[BagRef]) -> list[dict[str, Any]]:
    """One row per bag: source, status, grid / kept / dropped frames (from the written sidecar)."""
    side_path = Path(summary.out_dir) / SIDECAR
    written = {}
    if side_path.exists():
        for e in iter_episodes(summary.out_dir):
            md = e.get("metadata", {})
            written[e["source"]] = {"grid": md.get("grid_frames"), "kept": md.get("kept_frames"), "dropped": md.get("dropped_frames")}
    rows = []
    for r in refs:
        row = written.get(r.source_id, {"grid": None, "kept": None, "dropped": None})
        rows.append({"source": r.source_id, **row, "status": "written" if r.source_id in written else "quarantined"})
    return rows


# -- command line ------------------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bags", nargs="*", metavar="BAG", help="ROS 1 .bag file, ROS 2 bag directory (sqlite3 or MCAP), bare .mcap (ROS 2 or protobuf) or .db3 file, or a directory of them")
    p.add_argument("--mapping", metavar="MAP.yaml", help="robot mapping with `converter: rosbag` (fields are /topic/field); see configs/rosbag/")
    p.add_argument("--fps", type=int, metavar="N", help="target frame rate of the grid (default: the mapping's fps)")
    p.add_argument("--align", choices=ros.ALIGN_POLICIES, default="nearest", help="nearest message, or hold the last one at or before (default nearest)")
    p.add_argument("--tolerance-ms", type=float, default=DEFAULT_TOLERANCE_MS, metavar="T", help=f"max |grid time - message stamp| (default {DEFAULT_TOLERANCE_MS:g})")
    p.add_argument("--stamps", choices=STAMP_MODES, default="header", help="header.stamp when present, else log time (default); or log time always")
    p.add_argument("--max-gap-ms", type=float, default=DEFAULT_MAX_GAP_MS, metavar="G",
                   help=f"a required topic silent for longer than G ms is a gap: frames are never spliced across it (default {DEFAULT_MAX_GAP_MS:g})")
    p.add_argument("--on-gap", choices=GAP_MODES, default="split", help="split a bag into one episode per gap-free segment (default), or quarantine it")
    p.add_argument("--task", metavar="TEXT", help="task instruction for every episode (default: the bag's name)")
    p.add_argument("--demo", action="store_true", help="generate small fixture bags (MCAP + sqlite3) and convert them with their mapping")


def from_args(args: argparse.Namespace) -> Invocation:
    settings = Settings(fps=args.fps, align=args.align, tolerance_ms=args.tolerance_ms, stamps=args.stamps, task=args.task,
                        max_gap_ms=args.max_gap_ms, on_gap=args.on_gap)
    settings.check()
    if args.mapping:
        load_mapping(args.mapping)  # a schema error stops here, before anything is written
    elif not args.demo:
        raise RhinoVLAError("give BAG... and --mapping MAP.yaml (or --demo)")
    return Invocation(args.bags or None, args.mapping, {"settings": settings, "episodes": []})


def demo(tmp: Path, inv: Invocation, _variant: str | None = None) -> Invocation:
    from converters.fixtures import rosbag as fx

    bags = fx.write_demo(tmp)
    mapping = inv.robot or str(fx.write_mapping(tmp / "fixture_arm.yaml"))
    return inv.with_source(bags, mapping, label=f"{len(bags)} ROS 2 bags at {tmp}")


def report(summary: WriteSummary, inv: Invocation) -> tuple[list[str], list[list[Any]]] | None:
    """The per-bag alignment table (headers, rows) printed after the summary."""
    rows = inv.params["episodes"]
    if not rows:
        return None
    dash = lambda v: "-" if v is None else v  # noqa: E731
    headers = ["bag", "grid frames", "kept", "dropped", "status"]
    return headers, [[r["source"], dash(r["grid"]), dash(r["kept"]), dash(r["dropped"]), r["status"]] for r in rows]
