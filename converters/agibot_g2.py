"""AgiBot World 2026 (AgiBot G2) archives -> LeRobot v3.0 in the 72-D slot contract.

Input (SPEC section 4): archives of LeRobot v2.1 datasets (robot_type g2a), `.tar.gz` or
unpacked, read through rhinovla_data.sources.lerobot.LeRobotSource. SRC is one archive / tree,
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
from pathlib import Path

from converters.registry import Invocation
from rhinovla_data.contract.mapping import get_robot_mapping
from rhinovla_data.write.lerobot_ingest import load_episode, open_archives
from rhinovla_data.write.shards import RunOptions, convert_sharded
from rhinovla_data.write.summary import WriteSummary

ROBOTS = ("agibot_g2",)
NAME = "agibot-g2"
HELP = "AgiBot World 2026 archives (AgiBot G2; LeRobot v2.1, .tar.gz or unpacked)"
SRC_HELP = "SRC (an AgiBot World 2026 archive or a directory of them)"
ROBOT_TYPE = "g2a"


def convert(
    src: str | Path, out_dir: str | Path, robot: str = "agibot_g2", options: RunOptions = RunOptions(),
    *, episodes: list[int] | None = None,
) -> WriteSummary:
    """Convert AgiBot World 2026 archives (one, or a directory of them) into one LeRobot v3.0 dataset.

    `robot` is a shipped robot name or a mapping YAML path (a schema error raises before anything
    is written); `episodes` keeps only these episode indices of every archive. Bad archives and
    episodes are quarantined (see the summary and OUT_DIR/meta/quarantine.json).
    """
    mapping = get_robot_mapping(robot)
    # The archives are opened (and .tar.gz extracted) once in this process; sharded workers
    # would each need their own extraction. Refuse rather than silently run serially.
    options.require_in_process("agibot-g2 converts in one process (the archives are extracted once)")
    with contextlib.ExitStack() as stack:
        archives, refs, errors = open_archives(
            src, mapping, stack, robot_type=ROBOT_TYPE, episodes=set(episodes) if episodes else None
        )
        # The loader is a closure over the open archives; shards still make the run resumable.
        return convert_sharded(
            refs, lambda ref, _mapping: load_episode(archives[ref.archive], ref), mapping, out_dir, options,
            describe=lambda ref: ref.source_id, pre_quarantined=errors,
        )


# -- command line -------------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("src", nargs="?", metavar="SRC", help="an AgiBot World 2026 archive (.tar.gz or unpacked LeRobot v2.1 tree), or a directory of them")
    p.add_argument("--episodes", nargs="+", type=int, metavar="N", help="only these SOURCE episode indices, in every archive (episode_index of its meta/episodes)")
    p.add_argument(
        "--robot",
        default="agibot_g2",
        metavar="NAME|FILE.yaml",
        help="robot mapping: agibot_g2 (default), or a mapping YAML file",
    )
    p.add_argument("--demo", action="store_true", help="generate two demo archives (different layouts, one packed) and convert them")


def from_args(args: argparse.Namespace) -> Invocation:
    get_robot_mapping(args.robot)  # a schema error stops here, before anything is generated or written
    return Invocation(args.src, args.robot, {"episodes": args.episodes})


def demo(tmp: Path, inv: Invocation, _variant: str | None = None) -> Invocation:
    from converters.fixtures import lerobot as fx

    src = tmp / "archives"
    fx.write_g2_archive(src, "g2_demo_a", [fx.G2Episode(0), fx.G2Episode(1)])
    fx.write_g2_archive(src, "g2_demo_b", [fx.G2Episode(0, seed=7)], order=tuple(reversed(fx.G2_ORDER)), pack=True)
    return inv.with_source(src, label=f"2 AgiBot World 2026 style archives (3 episodes) at {src}")
