"""ROS 1 bags and ROS 2 bags (sqlite3 .db3 and MCAP) -> LeRobot v3.0 in the 72-D slot contract.

One bag (a ROS 1 `.bag` file or a ROS 2 bag directory with metadata.yaml) is one episode.
The mapping is an ordinary robot mapping (`converter: rosbag`, same schema as
schemas/robots/*.yaml) whose source fields name a topic and a message field:

    {field: /joint_states/position, names: [joint1, joint2]}   sensor_msgs/JointState, by joint name
    {field: /gripper/width, index: [0]}                         a topic alone: std_msgs scalars/arrays `.data`
    {field: /odom/twist/twist/linear/x, index: [0]}             any numeric field path below the topic
    views: [{camera: /cam/image_raw, source: /cam/image_raw, role: head, modality: rgb}]

Topic and field are split at the longest topic of the bag that prefixes the field. Messages
are stamped by header.stamp (log time when a message has no header, or with --stamps log) and
aligned onto one grid at the target fps by rhinovla_data.sources.ros (nearest / hold, tolerance); grid
frames where a required source or a view has no message within tolerance are dropped and counted.
Reading goes through `rosbags.highlevel.AnyReader`; this module knows only how ROS messages map
to fields, the mechanics live in rhinovla_data.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from converters.registry import Invocation
from rhinovla_data.contract.errors import EpisodeError, RhinoVLAError
from rhinovla_data.contract.mapping import RobotMapping, get_robot_mapping
from rhinovla_data.contract.sidecar import SIDECAR
from rhinovla_data.sources import ros
from rhinovla_data.write.assemble import assemble
from rhinovla_data.write.episode import SlotEpisode, View
from rhinovla_data.write.shards import RunOptions, convert_sharded
from rhinovla_data.write.summary import WriteSummary

log = logging.getLogger(__name__)

CONVERTER = "rosbag"
NAME = CONVERTER
HELP = "ROS 1 bags and ROS 2 bags (sqlite3, MCAP) with a topic -> slot mapping YAML (--mapping)"
SRC_HELP = "BAG..."
ROBOTS: tuple[str, ...] = ()  # mappings are user files (configs/rosbag/*.yaml), not shipped robots
DEFAULT_TOLERANCE_MS = 50.0
STAMP_MODES = ("header", "log")
JOINT_ARRAYS = ("position", "velocity", "effort")  # sensor_msgs/JointState arrays named by msg.name
IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")


@dataclass(frozen=True)
class Settings:
    """How bags are put on the frame grid (CLI flags; the mapping schema has no place for them)."""

    fps: int | None = None  # target fps; None = the mapping's fps
    align: ros.AlignPolicy = "nearest"
    tolerance_ms: float = DEFAULT_TOLERANCE_MS
    stamps: str = "header"  # header.stamp when present, else log time; "log": log time always
    task: str | None = None  # task text; None = the bag's name

    def check(self) -> None:
        problems = []
        if self.fps is not None and (not isinstance(self.fps, int) or self.fps <= 0):
            problems.append(f"--fps: expected a positive integer, got {self.fps!r}")
        if self.align not in ros.ALIGN_POLICIES:
            problems.append(f"--align: {self.align!r}; known: {', '.join(ros.ALIGN_POLICIES)}")
        if not self.tolerance_ms >= 0:
            problems.append(f"--tolerance-ms: expected >= 0, got {self.tolerance_ms!r}")
        if self.stamps not in STAMP_MODES:
            problems.append(f"--stamps: {self.stamps!r}; known: {', '.join(STAMP_MODES)}")
        if problems:
            raise RhinoVLAError("; ".join(problems))


@dataclass(frozen=True)
class BagRef:
    path: Path

    @property
    def source_id(self) -> str:
        return self.path.stem if self.path.suffix == ".bag" else self.path.name


# -- discovery --------------------------------------------------------------------------------


def _is_ros2_dir(p: Path) -> bool:
    return p.is_dir() and (p / "metadata.yaml").is_file()


def discover(paths: list[str | Path]) -> list[BagRef]:
    """Every bag named by `paths`: ROS 1 .bag files, ROS 2 bag directories (metadata.yaml), the
    .db3/.mcap file of a ROS 2 bag, or a directory holding any of those (one level, sorted)."""
    refs: list[BagRef] = []
    for raw in paths:
        p = Path(raw)
        if p.is_file() and p.suffix == ".bag":
            refs.append(BagRef(p))
        elif p.is_file() and p.suffix in (".db3", ".mcap") and _is_ros2_dir(p.parent):
            refs.append(BagRef(p.parent))
        elif _is_ros2_dir(p):
            refs.append(BagRef(p))
        elif p.is_dir():
            found = [BagRef(c) for c in sorted(p.iterdir()) if (c.is_file() and c.suffix == ".bag") or _is_ros2_dir(c)]
            if not found:
                raise RhinoVLAError(f"{p}: no bags inside (expected ROS 1 *.bag files or ROS 2 bag directories with metadata.yaml)")
            refs.extend(found)
        elif not p.exists():
            raise RhinoVLAError(f"{p}: no such file or directory")
        else:
            raise RhinoVLAError(f"{p}: not a bag (expected a ROS 1 .bag file or a ROS 2 bag directory with metadata.yaml)")
    seen: dict[Path, BagRef] = {}
    for r in refs:
        seen.setdefault(r.path.resolve(), r)
    return list(seen.values())


# -- message fields ----------------------------------------------------------------------------


class _FieldError(Exception):
    pass


def resolve_field(field: str, topics: set[str]) -> tuple[str, tuple[str, ...]] | None:
    """Split a mapping field into (topic, attribute path) using the bag's topics; None when no topic matches."""
    if field in topics:
        return field, ()
    best = max((t for t in topics if field.startswith(t.rstrip("/") + "/")), key=len, default=None)
    if best is None:
        return None
    rest = field[len(best.rstrip("/")) + 1 :]
    return best, tuple(a for a in rest.replace(".", "/").split("/") if a)


def _fields_of(msg: Any) -> list[str]:
    return [f.name for f in dataclasses.fields(msg) if not f.name.isupper() and not f.name.startswith("__")] if dataclasses.is_dataclass(msg) else []


def _numeric(obj: Any, what: str) -> np.ndarray:
    if isinstance(obj, (bool, int, float, np.integer, np.floating, np.bool_)):
        return np.array([float(obj)])
    if isinstance(obj, np.ndarray) and (np.issubdtype(obj.dtype, np.number) or obj.dtype == bool):
        return obj.astype(np.float64).reshape(-1)
    if isinstance(obj, list) and all(isinstance(x, (bool, int, float)) for x in obj):
        return np.asarray(obj, np.float64)
    if dataclasses.is_dataclass(obj):
        names = _fields_of(obj)
        for axes in (("x", "y", "z", "w"), ("x", "y", "z"), ("x", "y", "theta")):
            if tuple(names) == axes:
                return np.array([float(getattr(obj, a)) for a in axes])
    kind = getattr(obj, "__msgtype__", type(obj).__name__)
    raise _FieldError(f"{what} is a {kind}, not a number or numeric array (select a numeric field below it)")


def extract(msg: Any, msgtype: str, path: tuple[str, ...]) -> tuple[np.ndarray, list[str] | None]:
    """The numeric value at `path` of a message -> ((k,) float64, column names or None).

    JointState position / velocity / effort are named by msg.name; a bare topic reads `.data`.
    """
    obj, parent = msg, None
    for depth, attr in enumerate(path):
        if not dataclasses.is_dataclass(obj) or attr not in _fields_of(obj):
            at = "/".join(path[:depth]) or "the message"
            kind = getattr(obj, "__msgtype__", msgtype)
            raise _FieldError(f"{at} ({kind}) has no field {attr!r} (fields: {', '.join(_fields_of(obj)) or 'none'})")
        parent, obj = obj, getattr(obj, attr)
    if not path:
        names = _fields_of(msg)
        if msgtype.endswith("/JointState"):
            raise _FieldError(f"{msgtype} holds several arrays: name one of {', '.join(JOINT_ARRAYS)} (e.g. <topic>/position)")
        if "data" in names:
            obj = msg.data
    values = _numeric(obj, "/".join(path) or msgtype)
    names = None
    if path and path[-1] in JOINT_ARRAYS and parent is not None and isinstance(getattr(parent, "name", None), list):
        names = [str(n) for n in parent.name]
    return values, names


@dataclass
class _Series:
    """One mapped field over a topic's messages: (M, width) float64 values, NaN where a message lacks a column."""

    values: np.ndarray
    names: list[str] | None
    order_varies: bool
    notes: list[str]


def _series(rows: list[tuple[np.ndarray, list[str] | None]], field: str) -> _Series:
    notes: list[str] = []
    if any(n is not None for _, n in rows):
        columns: list[str] = []
        seen_orders = set()
        for v, n in rows:
            if n is not None and len(v):
                seen_orders.add(tuple(n))
                columns += [x for x in n if x not in columns]
        out = np.full((len(rows), len(columns)), np.nan)
        pos = {c: i for i, c in enumerate(columns)}
        bad = 0
        for r, (v, n) in enumerate(rows):
            if n is None or not len(v):
                continue
            if len(v) != len(n):
                bad += 1
                continue
            out[r, [pos[x] for x in n]] = v
        if bad:
            notes.append(f"field {field}: {bad} message(s) whose value count differs from their name count ignored (masked)")
        return _Series(out, columns, len(seen_orders) > 1, notes)
    width = max((len(v) for v, _ in rows), default=0)
    out = np.full((len(rows), width), np.nan)
    for r, (v, _) in enumerate(rows):
        out[r, : len(v)] = v
    if len({len(v) for v, _ in rows}) > 1:
        notes.append(f"field {field}: array length varies between messages ({width} max); shorter ones are masked where short")
    return _Series(out, None, False, notes)


def _stamp(msg: Any, log_ns: int, mode: str) -> tuple[int, bool]:
    """(stamp ns, unset header). header.stamp when set and mode is 'header', else log time.

    The flag is True when the message has a header whose stamp is 0 (the publisher never set it).
    """
    if mode == "header":
        stamp = getattr(getattr(msg, "header", None), "stamp", None)
        if stamp is not None:
            ns = int(stamp.sec) * ros.NS + int(stamp.nanosec)
            if ns > 0:
                return ns, False
            return int(log_ns), True
    return int(log_ns), False


# -- images ------------------------------------------------------------------------------------


def _image_payload(msg: Any, msgtype: str) -> tuple:
    data = bytes(memoryview(np.ascontiguousarray(msg.data)).cast("B"))
    if msgtype.endswith("/CompressedImage"):
        return ("compressed", str(msg.format), data)
    return ("raw", str(msg.encoding), int(msg.height), int(msg.width), int(msg.step), data, bool(msg.is_bigendian))


def _image_decoder(modality: str, where: str) -> Callable[[tuple], np.ndarray]:
    """Decoder of (message index, stamp ns, payload) items; errors name the message and its stamp."""

    def decode(item: tuple) -> np.ndarray:
        i, ns, p = item
        at = f"{where} message {i} (stamp {ns / ros.NS:.6f} s)"
        if p[0] == "compressed":
            return ros.decode_compressed(p[1], p[2], modality, at)
        return ros.decode_image(p[1], p[2], p[3], p[4], p[5], p[6], modality, at)

    return decode


# -- one episode -------------------------------------------------------------------------------


def _open(ref: BagRef):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    # ROS 2 sqlite3 bags may not embed message definitions: fall back to the Humble type store.
    return AnyReader([ref.path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))


def load_episode(ref: BagRef, mapping: RobotMapping, settings: Settings = Settings()) -> SlotEpisode:
    """Read one bag into slot space on the aligned frame grid. Raises EpisodeError listing every problem."""
    bag = str(ref.path)
    fps = settings.fps or mapping.fps
    try:
        reader = _open(ref)
        reader.open()
    except Exception as err:  # rosbags raises several types for unreadable bags
        raise EpisodeError(ref.source_id, [f"unreadable bag ({type(err).__name__}: {err})"], file=bag) from err
    try:
        return _load(reader, ref, mapping, settings, fps)
    finally:
        reader.close()


def _load(reader, ref: BagRef, mapping: RobotMapping, settings: Settings, fps: int) -> SlotEpisode:
    bag = str(ref.path)
    conns: dict[str, list] = {}
    for c in reader.connections:
        conns.setdefault(c.topic, []).append(c)
    topics = set(conns)
    # a view may list alternative topics: bind each to the first one this bag records
    mapping = dataclasses.replace(mapping, views=tuple(v.pick(topics) or v for v in mapping.views))
    problems: list[str] = []
    warnings: list[str] = []
    listing = ", ".join(sorted(topics)) if len(topics) <= 12 else ", ".join(sorted(topics)[:12]) + f", ... ({len(topics)} topics)"

    # Which topic and path each source reads; the grid spans required entries and views.
    wanted: dict[str, set[tuple[str, ...]]] = {}  # numeric topic -> attribute paths
    fields: dict[str, tuple[str, tuple[str, ...]]] = {}  # mapping field -> (topic, path)
    required_topics: set[str] = set()
    chosen: list[tuple[str, Any]] = []  # (where, source) actually used per entry
    for kind in ("state", "action"):
        for entry in getattr(mapping, kind):
            where = f"{kind}[{entry.name}]"
            picked = None
            for src in entry.sources:
                hit = resolve_field(src.field, topics)
                if hit is None:
                    continue
                fields[src.field] = hit
                wanted.setdefault(hit[0], set()).add(hit[1])
                picked = picked or (src, hit[0])
            if picked is None:
                if entry.required:
                    tried = ", ".join(s.field for s in entry.sources)
                    problems.append(
                        f"bag {ref.source_id}: {where}: no topic for field {tried} in the bag (rule: a required entry's topic must be "
                        f"recorded; bag topics: {listing})"
                    )
                continue
            chosen.append((where, picked[0]))
            if entry.required:
                required_topics.add(picked[1])
    view_topics: dict[str, str] = {}
    for spec in mapping.views:
        if spec.source not in topics:
            problems.append(
                f"bag {ref.source_id}: view {spec.key} (camera {spec.camera}): topic {spec.source} is not in the bag "
                f"(rule: every mapped view's topic must be recorded; bag topics: {listing})"
            )
            continue
        types = {c.msgtype for c in conns[spec.source]}
        if not types <= set(IMAGE_TYPES):
            problems.append(
                f"bag {ref.source_id}: view {spec.key}: topic {spec.source} carries {', '.join(sorted(types))}, "
                f"a view needs {' or '.join(IMAGE_TYPES)}"
            )
            continue
        view_topics[spec.key] = spec.source
        required_topics.add(spec.source)
    if problems:
        raise EpisodeError(ref.source_id, problems, file=bag)

    # Pass 1: stamps of every used topic and the values of the numeric fields.
    stamps: dict[str, list[int]] = {t: [] for t in set(wanted) | set(view_topics.values())}
    rows: dict[tuple[str, tuple[str, ...]], list] = {(t, p): [] for t, ps in wanted.items() for p in ps}
    no_header: dict[str, int] = {}
    field_errors: dict[tuple[str, tuple[str, ...]], str] = {}
    use = [c for t in stamps for c in conns[t]]
    image_only = set(view_topics.values()) - set(wanted)
    for conn, log_ns, raw in reader.messages(connections=use):
        t = conn.topic
        if t in image_only and settings.stamps == "log":
            stamps[t].append(int(log_ns))
            continue
        msg = reader.deserialize(raw, conn.msgtype)
        ns, unset = _stamp(msg, log_ns, settings.stamps)
        stamps[t].append(ns)
        if unset:
            no_header[t] = no_header.get(t, 0) + 1
        for p in wanted.get(t, ()):
            key = (t, p)
            if key in field_errors:
                continue
            try:
                rows[key].append(extract(msg, conn.msgtype, p))
            except _FieldError as err:
                field_errors[key] = f"bag {ref.source_id}: field {t}/{'/'.join(p)}".rstrip("/") + f": {err}"
    problems += list(field_errors.values())
    for t, k in sorted(no_header.items()):
        warnings.append(f"topic {t}: {k} message(s) with an unset (zero) header stamp, stamped by log time")
    empty = [t for t in sorted(required_topics) if not stamps[t]]
    for t in empty:
        problems.append(f"bag {ref.source_id}: topic {t} has no messages (rule: required topics and views must be recorded)")
    if problems:
        raise EpisodeError(ref.source_id, problems, file=bag)

    series: dict[tuple[str, tuple[str, ...]], _Series] = {}
    for (t, p), r in rows.items():
        field_name = f"{t}/{'/'.join(p)}".rstrip("/")
        series[(t, p)] = s = _series(r, field_name)
        warnings += s.notes
    for where, src in chosen:
        t, p = fields[src.field]
        s = series[(t, p)]
        if src.index is not None and s.order_varies:
            problems.append(
                f"bag {ref.source_id}: {where}: field {src.field} selects columns by position but the joint name order "
                f"changes between messages; select them by `names` ({', '.join(s.names or [])})"
            )

    # Alignment onto the grid at the target fps.
    ts = {t: np.asarray(v, np.int64) for t, v in stamps.items()}
    tol = int(round(settings.tolerance_ms * 1e6))
    al = ros.align(ts, fps, settings.align, tol, sorted(required_topics))
    if al.n_grid == 0:
        firsts = {t: int(ts[t].min()) for t in required_topics}
        lasts = {t: int(ts[t].max()) for t in required_topics}
        t0, t1 = max(firsts, key=firsts.get), min(lasts, key=lasts.get)
        problems.append(
            f"bag {ref.source_id}: the required topics do not overlap in time: {t0} starts at {firsts[t0] / ros.NS:.3f} s, "
            f"after {t1} ends at {lasts[t1] / ros.NS:.3f} s ({settings.stamps} stamps)"
        )
    elif al.n_frames == 0:
        problems.append(f"bag {ref.source_id}: no grid frame kept: {al.describe()} (rule: every required topic and view within tolerance)")
    if problems:
        raise EpisodeError(ref.source_id, problems, file=bag)
    n = al.n_frames
    if al.dropped:
        warnings.insert(0, al.describe())

    def get(field: str) -> np.ndarray | None:
        hit = fields.get(field)
        if hit is None:
            return None
        return ros.sample(series[hit].values, al.index[hit[0]], al.valid[hit[0]])  # (n, width), NaN = no message in tolerance

    def names(field: str, subfield: str | None) -> list[str] | None:
        hit = fields.get(field)
        return None if hit is None or subfield is not None else series[hit].names

    run_mapping = mapping if fps == mapping.fps else dataclasses.replace(mapping, fps=fps)
    arrays, slot_problems = assemble(run_mapping, get, n, names=names)
    if slot_problems:
        raise EpisodeError(ref.source_id, [f"bag {ref.source_id}: {p}" for p in slot_problems], file=bag)

    # Pass 2: keep the payloads of the image messages the kept frames show.
    need = {t: np.unique(al.index[t]) for t in set(view_topics.values())}
    payloads: dict[str, dict[int, tuple]] = {t: {} for t in need}
    counters = {t: 0 for t in need}
    wanted_idx = {t: set(int(i) for i in v) for t, v in need.items()}
    image_conns = [c for t in need for c in conns[t]]
    # (rosbags reads EVERY connection when given an empty list: a mapping without views reads none)
    for conn, _, raw in reader.messages(connections=image_conns) if image_conns else ():
        t = conn.topic
        i = counters[t]
        counters[t] += 1
        if i not in wanted_idx[t] or i in payloads[t]:
            continue
        payloads[t][i] = _image_payload(reader.deserialize(raw, conn.msgtype), conn.msgtype)
    views = []
    for spec in mapping.views:
        t = view_topics[spec.key]
        used = need[t]
        order = np.searchsorted(used, al.index[t])  # (n,) position of each frame's message in `used`
        where = f"bag {ref.source_id}: topic {t}"
        items = [(int(i), int(ts[t][int(i)]), payloads[t][int(i)]) for i in used]
        src = ros.MessageFrames(f"{bag}:{t}", items, order, _image_decoder(spec.modality, where))
        views.append(View(spec, src))
    return SlotEpisode(
        source_id=ref.source_id,
        source_file=bag,
        arrays=arrays,
        task=settings.task or ref.source_id,
        views=views,
        metadata={
            "bag": bag,
            "fps": fps,
            "align": settings.align,
            "tolerance_ms": settings.tolerance_ms,
            "stamps": settings.stamps,
            "grid_frames": al.n_grid,
            "kept_frames": n,
            "dropped_frames": al.dropped,
            "dropped_by_topic": {t: k for t, k in al.dropped_by.items() if k},
            "start_ns": int(al.grid_ns[0]),
        },
        warnings=warnings,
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
    written. `episodes`, when given, receives one row per bag: source, status, grid / kept /
    dropped frame counts (the alignment report the CLI prints).
    """
    settings.check()
    m = load_mapping(mapping)
    refs = discover(bags)
    fps = settings.fps or m.fps
    run_mapping = m if fps == m.fps else dataclasses.replace(m, fps=fps)
    load = functools.partial(_load_sharded, settings=settings, mapping=m)
    summary = convert_sharded(refs, load, run_mapping, out_dir, options, describe=_describe)
    if episodes is not None:
        episodes.extend(alignment_rows(summary, refs))
    return summary


def _describe(ref: BagRef) -> str:
    return ref.source_id


def _load_sharded(ref: BagRef, run_mapping: RobotMapping, *, settings: Settings, mapping: RobotMapping) -> SlotEpisode:
    return load_episode(ref, mapping, settings)


def alignment_rows(summary: WriteSummary, refs: list[BagRef]) -> list[dict[str, Any]]:
    """One row per bag: source, status, grid / kept / dropped frames (from the written sidecar)."""
    side_path = Path(summary.out_dir) / SIDECAR
    written = {}
    if side_path.exists():
        for e in json.loads(side_path.read_text())["episodes"]:
            md = e.get("metadata", {})
            written[e["source"]] = {"grid": md.get("grid_frames"), "kept": md.get("kept_frames"), "dropped": md.get("dropped_frames")}
    rows = []
    for r in refs:
        row = written.get(r.source_id, {"grid": None, "kept": None, "dropped": None})
        rows.append({"source": r.source_id, **row, "status": "written" if r.source_id in written else "quarantined"})
    return rows


# -- command line ------------------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bags", nargs="*", metavar="BAG", help="ROS 1 .bag file, ROS 2 bag directory (sqlite3 or MCAP), or a directory of bags")
    p.add_argument("--mapping", metavar="MAP.yaml", help="robot mapping with `converter: rosbag` (fields are /topic/field); see configs/rosbag/")
    p.add_argument("--fps", type=int, metavar="N", help="target frame rate of the grid (default: the mapping's fps)")
    p.add_argument("--align", choices=ros.ALIGN_POLICIES, default="nearest", help="nearest message, or hold the last one at or before (default nearest)")
    p.add_argument("--tolerance-ms", type=float, default=DEFAULT_TOLERANCE_MS, metavar="T", help=f"max |grid time - message stamp| (default {DEFAULT_TOLERANCE_MS:g})")
    p.add_argument("--stamps", choices=STAMP_MODES, default="header", help="header.stamp when present, else log time (default); or log time always")
    p.add_argument("--task", metavar="TEXT", help="task instruction for every episode (default: the bag's name)")
    p.add_argument("--demo", action="store_true", help="generate small fixture bags (MCAP + sqlite3) and convert them with their mapping")


def from_args(args: argparse.Namespace) -> Invocation:
    settings = Settings(fps=args.fps, align=args.align, tolerance_ms=args.tolerance_ms, stamps=args.stamps, task=args.task)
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
