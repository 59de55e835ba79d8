"""Any LeRobot dataset (codebase v2.1 or v3.0) -> LeRobot v3.0 in the 72-D slot contract.

    rhinovla-convert lerobot SRC --robot FILE.yaml --out OUT

SRC is a local dataset folder, a `.tar.gz` of one, or a folder holding several (searched a few
levels down); every episode of every dataset goes into ONE output, recorded in the sidecar as
`<dataset>/episode_<index:06d>`. The robot YAML (`converter: lerobot`, the same schema as every
robot mapping) maps the dataset's features to slots by column NAME (`names:`, read from the
feature's `names` in any form releases write: a flat list, `[[...]]` as Unitree's v2.1
info.json, `{"motors": [...]}` as ALOHA's) or by position (`index:`), and its cameras
(`observation.images.<key>`) to views. Shipped mappings with `converter: lerobot` are listed
by `rhinovla-convert --list`.

Everything is checked per dataset before an episode is read (rhinovla_data.write.lerobot_ingest):
a feature or column name a REQUIRED entry needs, the fps, a required camera; a dataset that fails
is quarantined as a whole with the reason naming its info.json.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
from pathlib import Path

from converters.registry import Invocation
from rhinovla_data.contract.errors import RhinoVLAError
from rhinovla_data.contract.mapping import get_robot_mapping, robot_mappings
from rhinovla_data.write.lerobot_ingest import has_view, load_episode, open_archives
from rhinovla_data.write.shards import RunOptions, convert_sharded
from rhinovla_data.write.summary import WriteSummary

NAME = "lerobot"
HELP = "any LeRobot v2.1 / v3.0 dataset (folder or .tar.gz; Unitree, ALOHA, SO-101, ...) with a robot YAML"
SRC_HELP = "SRC (a LeRobot dataset folder or .tar.gz, or a folder of them)"
ROBOTS = tuple(sorted(name for name, m in robot_mappings().items() if m.converter == NAME))
USER_MAPPING = "--robot FILE.yaml"


def convert(
    src: str | Path, out_dir: str | Path, robot: str | None = None, options: RunOptions = RunOptions(),
    *, episodes: list[int] | None = None,
) -> WriteSummary:
    """Convert LeRobot datasets (one, or a folder of them) into one slot-contract dataset.

    `robot` is a shipped robot name or a mapping YAML path (required: a LeRobot dataset does not
    say which joint is which slot). `episodes` keeps these episode indices of every dataset.
    """
    if not robot:
        raise RhinoVLAError("give --robot FILE.yaml (the robot mapping: which feature column is which slot)")
    mapping = options.select(get_robot_mapping(robot, NAME))
    options.require_in_process("lerobot: the datasets are opened (and archives extracted) once, in this process")
    with contextlib.ExitStack() as stack:
        archives, refs, errors = open_archives(src, mapping, stack, episodes=set(episodes) if episodes else None)
        return convert_sharded(
            refs, lambda ref, m: load_episode(archives[ref.archive], ref, m), mapping, out_dir, options,
            describe=lambda ref: ref.source_id, pre_quarantined=errors, has_view=functools.partial(has_view, archives),
        )


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("src", nargs="?", metavar="SRC", help="a LeRobot v2.1 / v3.0 dataset folder or .tar.gz, or a folder of them")
    shipped = f"shipped: {', '.join(ROBOTS)}; " if ROBOTS else ""
    p.add_argument("--robot", metavar="NAME|FILE.yaml", help=f"robot mapping ({shipped}or your YAML with converter: lerobot)")
    p.add_argument("--episodes", nargs="+", type=int, metavar="N", help="only these SOURCE episode indices, in every dataset")
    p.add_argument("--demo", action="store_true", help="generate a small Unitree G1 (Dex1) v2.1 dataset (names nested as Unitree writes them) and convert it")


def from_args(args: argparse.Namespace) -> Invocation:
    robot = args.robot or ("unitree_g1_dex1" if args.demo else None)
    if not robot:
        raise RhinoVLAError("give --robot NAME|FILE.yaml (the robot mapping: which feature column is which slot)")
    get_robot_mapping(robot, NAME)  # a schema error stops here, before anything is generated or written
    return Invocation(args.src, robot, {"episodes": args.episodes})


def demo(tmp: Path, inv: Invocation, _variant: str | None = None) -> Invocation:
    from converters.fixtures import lerobot as fx

    src = fx.write_unitree_dataset(tmp / "unitree_g1_dex1", [fx.unitree_episode(i) for i in range(3)])
    return inv.with_source(src, label=f"a Unitree G1 (Dex1) LeRobot v2.1 dataset with 3 episodes at {src}")
