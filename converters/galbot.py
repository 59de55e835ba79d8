"""Galbot G1 -> LeRobot v3.0 in the 72-D slot contract, from every public form of its data.

SRC is one of
(a) Galbot's own recordings: `.mcap` files with PROTOBUF channels (one episode per file; a file or
    a directory of them), decoded with the schemas embedded in the file and read through the
    rosbag family's loader (alignment, tolerance, dropped frames and image decoding are that one
    implementation) with rhinovla_data.sources.mcap_protobuf as its container backend. When a
    directory holds both `<name>.FIN.mcap` (raw) and `<name>.SYNC.mcap` (time-aligned) of one
    recording, as Galbot's stack writes them (RLinf: "Conversion uses the SYNC files"), only the
    SYNC file is converted. ROS 2 bag directories are read the same way.
(b) a LeRobot release (directory, .tar.gz, or a directory of them) in one of the KNOWN layouts
    below, read with rhinovla_data.write.lerobot_ingest, every column chosen by NAME.
One mapping (`schemas/robots/galbot_g1.yaml`) serves all: each entry lists one source per form.

Layout check (before anything is written): an archive whose observation.state matches none of
`LAYOUTS` (by width and column names) has all its episodes quarantined, with a reason naming
the expected names of every known layout and the names found. Positions are never trusted: a
23-D export read with the 21-D RoboCOIN positions would put leg joints into the arm slots.

Gripper units: the forms store the gripper at different scales; each source in the YAML says
its `scale` to the entry's metres (MCAP raw / 1000, RoboCOIN open scale x 0.1 m).
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import logging
from dataclasses import dataclass
from pathlib import Path

from converters import rosbag
from converters.registry import Invocation
from rhinovla_data.contract.errors import EpisodeError, RhinoVLAError
from rhinovla_data.contract.mapping import get_robot_mapping
from rhinovla_data.sources.lerobot import LeRobotSource, is_archive
from rhinovla_data.write.lerobot_ingest import RESAMPLE_HELP, find_archives, has_view, load_episode, open_archives
from rhinovla_data.write.shards import RunOptions, convert_sharded
from rhinovla_data.write.summary import WriteSummary

log = logging.getLogger(__name__)

ROBOTS = ("galbot_g1",)
NAME = "galbot"
HELP = "Galbot G1: protobuf MCAP recordings, galbot-mcap2lerobot exports, RoboCOIN LeRobot releases"
SRC_HELP = "SRC (Galbot .mcap files, or a LeRobot release)"
DEMOS = ("mcap", "mcap-no-target", "lerobot", "galbot-lerobot", "robocoin38")


@dataclass(frozen=True)
class Layout:
    """A published observation.state layout, by column name.

    `state` holds every column name when `width` is None (the whole list is public); otherwise
    only the names that must be present in a `width`-wide state (the rest are not known).
    """

    label: str
    source: str
    state: tuple[str, ...]
    width: int | None = None

    def matches(self, names: list[str], width: int) -> bool:
        if self.width is None:
            return width == len(self.state) and sorted(names) == sorted(self.state)
        return width == self.width and set(self.state) <= set(names)

    def describe(self) -> str:
        if self.width is None:
            return f"{self.label} ({len(self.state)}-D: {', '.join(self.state)}; {self.source})"
        return f"{self.label} ({self.width}-D including {', '.join(self.state)}; {self.source})"


_RC_JOINTS = (
    "torso_joint_1_rad", "torso_joint_2_rad", "torso_joint_3_rad", "head_joint_1_rad", "head_joint_2_rad",
    *(f"left_arm_joint_{i}_rad" for i in range(1, 8)), "left_gripper_open",
    *(f"right_arm_joint_{i}_rad" for i in range(1, 8)), "right_gripper_open",
)
LAYOUTS = (
    Layout(
        "galbot-mcap2lerobot export",
        "Lavalx100/galbot-mcap2lerobot@904d251334fecd4b2cf8c6539cd52bf90624755d:src/galbot_mcap2lerobot/joint_constants.py",
        (*(f"leg_joint{i}" for i in range(1, 6)), "head_joint1", "head_joint2", *(f"left_arm_joint{i}" for i in range(1, 8)),
         "left_gripper_joint1", *(f"right_arm_joint{i}" for i in range(1, 8)), "right_gripper_joint1"),
    ),
    Layout(
        "RoboCOIN 21-D",
        "Kouyouyi/simrender@59e1dfdb8f1bbfe2582c6f624906a0dfb3e68d96:packages/retarget_galbot/retarget_galbot/robocoin/replay.py",
        _RC_JOINTS,
    ),
    Layout(  # no public names list: the joint names and base_orient_quat_w (a third-party audit note) only
        "RoboCOIN 38-D", "the RoboCOIN joint names plus base_orient_quat_w (third-party audit note; no public names list)",
        (*_RC_JOINTS, "base_orient_quat_w"), width=38,
    ),
)

def check_layout(src: LeRobotSource) -> str | None:
    """Why this release's observation.state is in no known layout, or None when it is."""
    info = src.info_path
    if "observation.state" not in src.features:
        return f"{info}: no observation.state feature (a Galbot release has one; features: {', '.join(src.features)})"
    width = src.width("observation.state")
    names = src.column_names("observation.state")
    expected = "; ".join(lay.describe() for lay in LAYOUTS)
    rule = "rule: Galbot LeRobot releases are read by column name, in a known layout only"
    if names is None:
        return f"{info}: observation.state has {width} columns and no column names ({rule}); expected one of: {expected}"
    if any(lay.matches(names, width) for lay in LAYOUTS):
        return None
    closest = max(LAYOUTS, key=lambda lay: len(set(lay.state) & set(names)))
    missing = [n for n in closest.state if n not in names]
    extra = [n for n in names if n not in closest.state] if closest.width is None else []
    diff = "; ".join(x for x in (
        f"missing {', '.join(missing)}" if missing else "",
        f"unexpected {', '.join(extra)}" if extra else "",
        f"width {width}, expected {closest.width or len(closest.state)}" if width != (closest.width or len(closest.state)) else "",
    ) if x)
    return (
        f"{info}: observation.state ({width}-D) has names {', '.join(names)}: matches no known Galbot G1 layout ({rule}); "
        f"expected one of: {expected}; closest is {closest.label}: {diff}. A new layout needs its names in "
        "converters/galbot.py LAYOUTS and schemas/robots/galbot_g1.yaml"
    )


def is_lerobot_source(src: Path) -> bool:
    """A LeRobot dataset / archive, or a folder holding them as the ingest finds them (else: MCAP files / ROS bags)."""
    if src.is_file():
        return is_archive(src)
    try:
        find_archives(src)
    except RhinoVLAError:
        return False
    return True


def discover(src: Path) -> list[rosbag.BagRef]:
    """The recordings under `src`; of a `<name>.FIN.mcap` / `<name>.SYNC.mcap` pair only the SYNC file."""
    refs = rosbag.discover([src])
    names = {r.path.name for r in refs}
    keep = []
    for r in refs:
        if r.path.name.endswith(".FIN.mcap") and r.path.name.removesuffix(".FIN.mcap") + ".SYNC.mcap" in names:
            log.info("%s: its SYNC file is converted instead", r.path)
            continue
        keep.append(r)
    return keep


def _describe(ref) -> str:
    return ref.source_id


def convert(
    src: str | Path, out_dir: str | Path, robot: str = "galbot_g1", options: RunOptions = RunOptions(),
    *, settings: rosbag.Settings = rosbag.Settings(), resample: bool = False,
) -> WriteSummary:
    """Convert Galbot G1 recordings (protobuf MCAP files or LeRobot releases) into one dataset.

    `resample` (LeRobot releases): rows recorded off the declared fps go onto its grid by nearest row."""
    mapping = get_robot_mapping(robot, NAME)
    src = Path(src)
    if not src.exists():
        raise RhinoVLAError(f"{src}: does not exist")
    if not is_lerobot_source(src):
        settings.check()
        refs = rosbag.segment_refs(discover(src), mapping, settings)  # a recording with gaps: one episode per segment
        load = functools.partial(rosbag.load_run_episode, settings=settings, mapping=mapping)
        return convert_sharded(refs, load, mapping, out_dir, options, describe=_describe, has_view=rosbag.has_view)
    options.require_in_process("galbot: LeRobot releases convert in one process (the archives are opened once)")
    with contextlib.ExitStack() as stack:
        archives, refs, errors = open_archives(src, mapping, stack)
        refused = {}
        for i, arc in enumerate(archives):
            if arc.source is None:
                continue
            why = check_layout(arc.source)
            if why is not None:
                refused[i] = why
        # a refused layout replaces the per-entry reasons the ingest found for that archive (the layout is the cause)
        refused_files = {archives[i].source.info_path: i for i in refused}
        errors = [e for e in errors if e.file not in refused_files]
        for i, why in refused.items():
            arc = archives[i]
            errors += [EpisodeError(f"{arc.name}/episode_{ep.index:06d}", [why], file=arc.source.info_path) for ep in arc.source.episodes]
        refs = [r for r in refs if r.archive not in refused]
        return convert_sharded(
            refs, lambda ref, m: load_episode(archives[ref.archive], ref, m, resample=resample), mapping, out_dir, options,
            describe=_describe, pre_quarantined=errors, has_view=functools.partial(has_view, archives),
        )


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("src", nargs="?", metavar="SRC", help="Galbot .mcap files (a file or a directory), or a LeRobot release (dir or .tar.gz, or a dir of them)")
    p.add_argument("--robot", default="galbot_g1", metavar="NAME|FILE.yaml", help="robot mapping: galbot_g1 (default) or a mapping YAML")
    p.add_argument("--tolerance-ms", type=float, default=rosbag.DEFAULT_TOLERANCE_MS, metavar="T", help="MCAP: max |grid time - stamp|")
    p.add_argument("--stamps", choices=rosbag.STAMP_MODES, default="header", help="MCAP: header.timestamp when set (default), or the MCAP log time")
    p.add_argument("--task", metavar="TEXT", help="MCAP: task text (default: the file's name)")
    p.add_argument("--resample", action="store_true", help=RESAMPLE_HELP)
    p.add_argument(
        "--demo", nargs="?", const="mcap", choices=DEMOS,
        help="generate a small input and convert it: mcap (protobuf MCAP with teleop targets; the default), mcap-no-target (action = next "
        "state), lerobot (RoboCOIN 21-D release), galbot-lerobot (galbot-mcap2lerobot 23-D export), robocoin38 (38-D release)",
    )


def from_args(args: argparse.Namespace) -> Invocation:
    get_robot_mapping(args.robot, NAME)  # a schema error stops here, before anything is generated or written
    settings = rosbag.Settings(tolerance_ms=args.tolerance_ms, stamps=args.stamps, task=args.task)
    settings.check()
    return Invocation(args.src, args.robot, {"settings": settings, "resample": args.resample})


def demo(tmp: Path, inv: Invocation, kind: str | None) -> Invocation:
    from converters.fixtures import galbot as fx

    eps = [fx.GalbotEpisode(i, n_frames=30) for i in range(3)]
    kind = kind or "mcap"
    if kind.startswith("mcap"):
        src = tmp / "mcap"
        for e in eps:
            fx.write_mcap(src, e, target=kind == "mcap")
        what = "protobuf MCAP recording" + (" without teleop targets" if kind != "mcap" else "")
    elif kind == "galbot-lerobot":
        src, what = fx.write_galbot_lerobot(tmp / "galbot_export", eps), "galbot-mcap2lerobot 23-D export"
    else:
        variant = "38" if kind == "robocoin38" else "21"
        src, what = fx.write_robocoin(tmp / f"robocoin{variant}", eps, variant=variant), f"RoboCOIN {variant}-D release"
    return inv.with_source(src, label=f"a Galbot G1 {what} with {len(eps)} episodes at {src}")

