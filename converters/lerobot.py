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
from rhinovla_data.write.lerobot_ingest import RESAMPLE_HELP, has_view, load_episode, open_archives
from rhinovla_data.write.shards import RunOptions, convert_sharded
from rhinovla_data.write.summary import WriteSummary

NAME = "lerobot"
HELP = "any LeRobot v2.1 / v3.0 dataset (folder or .tar.gz; Unitree, ALOHA, SO-101, ...) with a robot YAML"
SRC_HELP = "SRC (a LeRobot dataset folder or .tar.gz, or a folder of them)"
ROBOTS = tuple(sorted(name for name, m in robot_mappings().items() if m.converter == NAME))
USER_MAPPING = "--robot FILE.yaml"
EXAMPLES = """examples:
  rhinovla-convert lerobot --demo --out out/unitree_demo
  rhinovla-convert lerobot /data/so101_pick --draft-mapping my_so101.yaml    # a draft mapping from the dataset itself
  #   ... edit every TODO in my_so101.yaml (each guess is commented with its evidence), then:
  rhinovla-convert lerobot /data/so101_pick --robot my_so101.yaml --out out/so101
  rhinovla-convert lerobot /data/unitree_g1_sets --robot unitree_g1_dex1 --out out/g1 --episodes 0 1 2
  rhinovla-convert lerobot /data/cloth_v21 --robot cloth.yaml --out out/cloth --resample   # recorded at another rate than declared

SRC: a LeRobot v2.1 / v3.0 dataset folder (meta/info.json), a .tar.gz of one, or a folder of them.
The mapping names each column by the feature's own names (`names:`), so any feature can be read
(observation.state, state, actions, ...); units: rad, deg, lerobot's normalized norm_m100_100 /
norm_0_100, servo ticks, mm, m (see README: mapping a robot)."""


def convert(
    src: str | Path, out_dir: str | Path, robot: str | None = None, options: RunOptions = RunOptions(),
    *, episodes: list[int] | None = None, resample: bool = False,
) -> WriteSummary:
    """Convert LeRobot datasets (one, or a folder of them) into one slot-contract dataset.

    `robot` is a shipped robot name or a mapping YAML path (required: a LeRobot dataset does not
    say which joint is which slot). `episodes` keeps these episode indices of every dataset.
    `resample`: episodes whose recorded timestamps are off the declared fps grid are put onto it
    by nearest recorded row (default: every row is written, re-timed, with a warning).
    """
    if not robot:
        raise RhinoVLAError("give --robot FILE.yaml (the robot mapping: which feature column is which slot)")
    mapping = options.select(get_robot_mapping(robot, NAME))
    options.require_in_process("lerobot: the datasets are opened (and archives extracted) once, in this process")
    with contextlib.ExitStack() as stack:
        archives, refs, errors = open_archives(src, mapping, stack, episodes=set(episodes) if episodes else None)
        return convert_sharded(
            refs, lambda ref, m: load_episode(archives[ref.archive], ref, m, resample=resample), mapping, out_dir, options,
            describe=lambda ref: ref.source_id, pre_quarantined=errors, has_view=functools.partial(has_view, archives),
        )


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("src", nargs="?", metavar="SRC", help="a LeRobot v2.1 / v3.0 dataset folder or .tar.gz, or a folder of them")
    shipped = f"shipped: {', '.join(ROBOTS)}; " if ROBOTS else ""
    p.add_argument("--robot", metavar="NAME|FILE.yaml", help=f"robot mapping ({shipped}or your YAML with converter: lerobot)")
    p.add_argument("--episodes", nargs="+", type=int, metavar="N", help="only these SOURCE episode indices, in every dataset")
    p.add_argument("--resample", action="store_true", help=RESAMPLE_HELP)
    p.add_argument(
        "--draft-mapping", metavar="FILE.yaml",
        help="write a draft robot mapping for SRC (slots, units, grippers and views guessed from its feature names, shapes and value "
        "ranges, each guess commented, unknowns TODO) and exit; converting refuses it while a TODO is left",
    )
    p.add_argument("--demo", action="store_true", help="generate a small Unitree G1 (Dex1) v2.1 dataset (names nested as Unitree writes them) and convert it")


def answer(args: argparse.Namespace) -> int | None:
    """`--draft-mapping FILE`: write the draft for SRC (its first dataset) and exit 0; None otherwise."""
    if not getattr(args, "draft_mapping", None):
        return None
    from rhinovla_data.tools.draft_mapping import write_draft
    from rhinovla_data.write.lerobot_ingest import find_archives

    if not args.src:
        raise RhinoVLAError("--draft-mapping needs SRC (the LeRobot dataset to draft a mapping for)")
    found = find_archives(args.src)
    path, todos = write_draft(found[0], args.draft_mapping, overwrite=args.overwrite)
    more = f" (from {found[0]}, the first of the {len(found)} datasets under {args.src})" if len(found) > 1 else ""
    left = f"decide its {todos} TODO value(s), then" if todos else "check its guesses, then"
    print(f"wrote the draft mapping {path}{more}: {left} run\n  rhinovla-convert lerobot {args.src} --robot {path} --out OUT_DIR")
    return 0


def from_args(args: argparse.Namespace) -> Invocation:
    robot = args.robot or ("unitree_g1_dex1" if args.demo else None)
    if not robot:
        raise RhinoVLAError("give --robot NAME|FILE.yaml (the robot mapping: which feature column is which slot)")
    get_robot_mapping(robot, NAME)  # a schema error stops here, before anything is generated or written
    return Invocation(args.src, robot, {"episodes": args.episodes, "resample": args.resample})


def demo(tmp: Path, inv: Invocation, _variant: str | None = None) -> Invocation:
    from converters.fixtures import lerobot as fx

    src = fx.write_unitree_dataset(tmp / "unitree_g1_dex1", [fx.unitree_episode(i) for i in range(3)])
    return inv.with_source(src, label=f"a Unitree G1 (Dex1) LeRobot v2.1 dataset with 3 episodes at {src}")
