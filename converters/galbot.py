"""Galbot G1 -> LeRobot v3.0 in the 72-D slot contract, from either published form.

SRC is (a) a LeRobot release in the RoboCOIN layout (a dataset directory, a .tar.gz, or a
directory of them), read with rhinovla_data.write.lerobot_ingest, or (b) MCAP / ROS 2 bags (a bag
directory, an .mcap file, or a directory of bags), read with rosbags through the rosbag
family's loader and aligned to the mapping's fps. One mapping (`schemas/robots/galbot_g1.yaml`)
serves both: each entry lists a LeRobot source and a ROS source.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
from pathlib import Path

from converters import rosbag
from converters.registry import Invocation
from rhinovla_data.contract.errors import RhinoVLAError
from rhinovla_data.contract.mapping import RobotMapping, get_robot_mapping
from rhinovla_data.sources.lerobot import INFO, is_archive
from rhinovla_data.write.lerobot_ingest import load_episode, open_archives
from rhinovla_data.write.shards import RunOptions, convert_sharded
from rhinovla_data.write.summary import WriteSummary

ROBOTS = ("galbot_g1",)
NAME = "galbot"
HELP = "Galbot G1: RoboCOIN LeRobot releases or MCAP (ROS 2) logs"
SRC_HELP = "SRC (a RoboCOIN LeRobot release or MCAP bags)"


def is_lerobot_source(src: Path) -> bool:
    """A LeRobot dataset / archive, or a directory holding them (else: ROS bags)."""
    if src.is_file():
        return is_archive(src)
    if (src / INFO).is_file():
        return True
    return any((c / INFO).is_file() or (c.is_file() and is_archive(c)) for c in src.iterdir() if not c.name.startswith("."))


def _describe(ref) -> str:
    return ref.source_id


def _load_bag(ref: rosbag.BagRef, _mapping: RobotMapping, *, mapping: RobotMapping, settings: rosbag.Settings):
    return rosbag.load_episode(ref, mapping, settings)


def convert(
    src: str | Path, out_dir: str | Path, robot: str = "galbot_g1", options: RunOptions = RunOptions(),
    *, settings: rosbag.Settings = rosbag.Settings(),
) -> WriteSummary:
    """Convert Galbot G1 recordings (RoboCOIN LeRobot releases or MCAP bags) into one dataset."""
    mapping = get_robot_mapping(robot)
    src = Path(src)
    if not src.exists():
        raise RhinoVLAError(f"{src}: does not exist")
    if not is_lerobot_source(src):
        settings.check()
        refs = rosbag.discover([src])
        load = functools.partial(_load_bag, mapping=mapping, settings=settings)
        return convert_sharded(refs, load, mapping, out_dir, options, describe=_describe)
    options.require_in_process("galbot: LeRobot releases convert in one process (the archives are opened once)")
    with contextlib.ExitStack() as stack:
        archives, refs, errors = open_archives(src, mapping, stack)
        return convert_sharded(
            refs, lambda ref, _m: load_episode(archives[ref.archive], ref), mapping, out_dir, options,
            describe=_describe, pre_quarantined=errors,
        )


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("src", nargs="?", metavar="SRC", help="RoboCOIN LeRobot release (dir or .tar.gz, or a dir of them), or MCAP / ROS 2 bags")
    p.add_argument("--robot", default="galbot_g1", metavar="NAME|FILE.yaml", help="robot mapping: galbot_g1 (default) or a mapping YAML")
    p.add_argument("--tolerance-ms", type=float, default=rosbag.DEFAULT_TOLERANCE_MS, metavar="T", help="bags: max |grid time - stamp|")
    p.add_argument("--task", metavar="TEXT", help="bags: task text (default: the bag's name)")
    p.add_argument("--demo", choices=("lerobot", "mcap"), help="generate a small RoboCOIN release or MCAP bags and convert them")


def from_args(args: argparse.Namespace) -> Invocation:
    get_robot_mapping(args.robot)  # a schema error stops here, before anything is generated or written
    settings = rosbag.Settings(tolerance_ms=args.tolerance_ms, task=args.task)
    return Invocation(args.src, args.robot, {"settings": settings})


def demo(tmp: Path, inv: Invocation, kind: str | None) -> Invocation:
    from converters.fixtures import galbot as fx

    eps = [fx.GalbotEpisode(i) for i in range(3)]
    if kind == "lerobot":
        src = fx.write_robocoin(tmp / "robocoin", eps)
    else:
        src = tmp / "bags"
        for e in eps:
            fx.write_mcap(src, e)
    return inv.with_source(src, label=f"a Galbot G1 {kind} recording with {len(eps)} episodes at {src}")
