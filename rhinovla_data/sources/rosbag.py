"""ROS 1 bags, ROS 2 bags (sqlite3 .db3 and MCAP) and protobuf MCAP files, read onto one frame grid.

One bag (a ROS 1 `.bag` file, a ROS 2 bag directory with metadata.yaml, or a bare `.mcap` file
whose channels are protobuf-encoded, as Galbot records them) is one episode. A mapping field
names a topic and a message field (`/joint_states/position`, `/gripper/width`,
`/odom/twist/twist/linear/x`); topic and field are split at the longest topic of the bag that
prefixes the field. Messages are stamped by header.stamp (log time when a message has no header,
or with `stamps="log"`) and aligned onto one grid at the target fps by rhinovla_data.sources.ros
(nearest / hold, tolerance); grid frames where a required source or a view has no message within
tolerance are dropped and counted. A protobuf field path walks messages, map keys and repeated
items (`singorix/wbcs/sensor/joint_sensor_map/left_arm/position`, see
rhinovla_data.sources.mcap_protobuf); a message that lacks a map key simply has no value there,
and each field is aligned on the stamps of the messages that carry it.

Reading goes through a small backend per container (`_RosbagsBackend`: rosbags' AnyReader for
ROS 1 / ROS 2 bags; `_ProtobufBackend`: rhinovla_data.sources.mcap_protobuf for bare protobuf MCAP
files), so alignment, tolerance, dropped-frame accounting and image decoding are one
implementation. `read_bag` returns the aligned fields as a getter; placing them into slots is the
caller's (`place`, e.g. rhinovla_data.write.assemble), so this reader never imports the writer.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rhinovla_data.contract.errors import EpisodeError, RhinoVLAError
from rhinovla_data.contract.mapping import RobotMapping, ViewSpec
from rhinovla_data.sources import mcap_protobuf, ros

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
        return self.path.stem if self.path.suffix in (".bag", ".mcap") else self.path.name

    @property
    def bare_mcap(self) -> bool:
        """A lone .mcap file (no ROS 2 metadata.yaml beside it): read as a protobuf MCAP."""
        return self.path.suffix == ".mcap" and self.path.is_file()


# -- discovery --------------------------------------------------------------------------------


def _is_ros2_dir(p: Path) -> bool:
    return p.is_dir() and (p / "metadata.yaml").is_file()


def discover(paths: list[str | Path]) -> list[BagRef]:
    """Every bag named by `paths`: ROS 1 .bag files, ROS 2 bag directories (metadata.yaml), the
    .db3/.mcap file of a ROS 2 bag, a bare .mcap file (protobuf channels; one episode per file), or
    a directory holding any of those (one level, sorted)."""
    refs: list[BagRef] = []
    for raw in paths:
        p = Path(raw)
        if p.is_file() and p.suffix == ".bag":
            refs.append(BagRef(p))
        elif p.is_file() and p.suffix in (".db3", ".mcap") and _is_ros2_dir(p.parent):
            refs.append(BagRef(p.parent))
        elif p.is_file() and p.suffix == ".mcap":
            refs.append(BagRef(p))
        elif _is_ros2_dir(p):
            refs.append(BagRef(p))
        elif p.is_dir():
            found = [
                BagRef(c) for c in sorted(p.iterdir())
                if not c.name.startswith(".") and ((c.is_file() and c.suffix in (".bag", ".mcap")) or _is_ros2_dir(c))
            ]
            if not found:
                raise RhinoVLAError(
                    f"{p}: no bags inside (expected ROS 1 *.bag files, ROS 2 bag directories with metadata.yaml or *.mcap files)"
                )
            refs.extend(found)
        elif not p.exists():
            raise RhinoVLAError(f"{p}: no such file or directory")
        else:
            raise RhinoVLAError(f"{p}: not a bag (expected a ROS 1 .bag file, a ROS 2 bag directory with metadata.yaml or an .mcap file)")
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


def _stamp(ns: int | None, log_ns: int, mode: str) -> tuple[int, bool]:
    """(stamp ns, unset header) from a message's own stamp `ns` (None: it has none) and its log time.

    The message's stamp when set and mode is 'header', else log time. The flag is True when the
    message has a stamp field that is 0 (the publisher never set it).
    """
    if mode == "header" and ns is not None:
        if ns > 0:
            return ns, False
        return int(log_ns), True
    return int(log_ns), False


def _ros_stamp(msg: Any) -> int | None:
    stamp = getattr(getattr(msg, "header", None), "stamp", None)
    return None if stamp is None else int(stamp.sec) * ros.NS + int(stamp.nanosec)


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


# -- containers --------------------------------------------------------------------------------


class _RosbagsBackend:
    """ROS 1 / ROS 2 bags through rosbags' AnyReader (CDR / ROS 1 serialization, ROS message types)."""

    kind = "bag"

    def __init__(self, ref: BagRef):
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        # ROS 2 sqlite3 bags may not embed message definitions: fall back to the Humble type store.
        self._reader = AnyReader([ref.path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        self._reader.open()
        self._conns: dict[str, list] = {}
        for c in self._reader.connections:
            self._conns.setdefault(c.topic, []).append(c)
        self.topics = {t: ", ".join(sorted({c.msgtype for c in cs})) for t, cs in self._conns.items()}
        self._type = {t: cs[0].msgtype for t, cs in self._conns.items()}

    def close(self) -> None:
        self._reader.close()

    def messages(self, topics: set[str], decode: set[str]):
        """(topic, log ns, message index in its topic, message or None when not decoded), in bag order."""
        conns = [c for t in topics for c in self._conns[t]]
        counters = dict.fromkeys(topics, 0)
        # (rosbags reads EVERY connection when given an empty list)
        for conn, log_ns, raw in self._reader.messages(connections=conns) if conns else ():
            t = conn.topic
            i = counters[t]
            counters[t] += 1
            yield t, int(log_ns), i, (self._reader.deserialize(raw, conn.msgtype) if t in decode else None)

    def value(self, msg: Any, topic: str, path: tuple[str, ...]):
        return extract(msg, self._type[topic], path)

    def stamp(self, msg: Any) -> int | None:
        return _ros_stamp(msg)

    def image_problem(self, topic: str) -> str | None:
        types = {c.msgtype for c in self._conns[topic]}
        if types <= set(IMAGE_TYPES):
            return None
        return f"carries {', '.join(sorted(types))}, a view needs {' or '.join(IMAGE_TYPES)}"

    def image(self, msg: Any, topic: str) -> tuple:
        return _image_payload(msg, self._type[topic])


class _ProtobufBackend:
    """A bare MCAP file with protobuf channels, decoded with its own descriptors (rhinovla_data.sources.mcap_protobuf)."""

    kind = "mcap"

    def __init__(self, ref: BagRef):
        self._f = mcap_protobuf.ProtobufMcap(ref.path)
        if not self._f.topics:
            other = ", ".join(f"{t} ({e})" for t, e in sorted(self._f.other_topics.items())) or "none"
            self._f.close()
            raise RhinoVLAError(
                f"no protobuf channel in this bare .mcap file (channels: {other}); a ROS 2 MCAP bag is read from its bag "
                "directory with metadata.yaml"
            )
        self.topics = {t: i.schema for t, i in self._f.topics.items()}

    def close(self) -> None:
        self._f.close()

    def messages(self, topics: set[str], decode: set[str]):
        for t, log_ns, i, msg in self._f.messages(sorted(topics)):
            yield t, log_ns, i, msg

    def value(self, msg: Any, topic: str, path: tuple[str, ...]):
        try:
            got = mcap_protobuf.extract(msg, path)
        except mcap_protobuf.FieldError as err:
            raise _FieldError(str(err)) from err
        return None if got is mcap_protobuf.Missing else got

    def stamp(self, msg: Any) -> int | None:
        return mcap_protobuf.header_stamp(msg)

    def image_problem(self, topic: str) -> str | None:
        d = self._f.descriptor(topic)
        if mcap_protobuf.is_image_schema(d):
            return None
        fields = ", ".join(f.name for f in d.fields)
        return (f"carries {d.full_name} ({fields}), a view needs a CompressedImage-like message (format + bytes data) "
                "or a raw image (width, height, encoding, bytes data)")

    def image(self, msg: Any, topic: str) -> tuple:
        return mcap_protobuf.image_payload(msg)


def _open(ref: BagRef):
    return _ProtobufBackend(ref) if ref.bare_mcap else _RosbagsBackend(ref)


def topics_of(ref: BagRef) -> set[str]:
    """The topics a bag records (opens it; raises EpisodeError for an unreadable one)."""
    try:
        backend = _open(ref)
    except Exception as err:
        raise EpisodeError(ref.source_id, [f"unreadable bag ({type(err).__name__}: {err})"], file=str(ref.path)) from err
    try:
        return set(backend.topics)
    finally:
        backend.close()


def has_view(ref: BagRef, view: ViewSpec) -> bool:
    """Does the bag record one of the view's topics? (for shards.run_views; an unreadable bag says no)"""
    try:
        return view.pick(topics_of(ref)) is not None
    except EpisodeError:
        return False


# -- one episode -------------------------------------------------------------------------------


Place = Callable[..., tuple[Any, list[str]]]
"""place(mapping, get, n, names=...) -> (slot arrays, problems): puts the aligned fields into slots
(rhinovla_data.write.assemble.assemble); non-empty problems quarantine the bag."""


@dataclass
class BagEpisode:
    """One bag on the frame grid: the placed slot arrays, its views and the alignment report."""

    source_id: str
    source_file: str
    arrays: Any  # what `place` returned
    views: list[tuple[ViewSpec, ros.MessageFrames]]  # each mapped view with its aligned image messages
    metadata: dict[str, Any]
    warnings: list[str] = dataclasses.field(default_factory=list)


def read_bag(ref: BagRef, mapping: RobotMapping, place: Place, settings: Settings = Settings()) -> BagEpisode:
    """Read one bag onto the aligned frame grid and place it with `place`. Raises EpisodeError listing every problem."""
    bag = str(ref.path)
    fps = settings.fps or mapping.fps
    try:
        backend = _open(ref)
    except Exception as err:  # rosbags / mcap raise several types for unreadable bags
        raise EpisodeError(ref.source_id, [f"unreadable bag ({type(err).__name__}: {err})"], file=bag) from err
    try:
        return _load(backend, ref, mapping, place, settings, fps)
    except mcap_protobuf.McapProtobufError as err:
        raise EpisodeError(ref.source_id, [f"bag {ref.source_id}: {err}"], file=bag) from err
    finally:
        backend.close()


def _stream(topic: str, path: tuple[str, ...]) -> str:
    """The alignment key of a numeric field: its canonical `topic/path` (the topic alone for `.data`)."""
    return f"{topic.rstrip('/')}/{'/'.join(path)}" if path else topic


def _load(backend, ref: BagRef, mapping: RobotMapping, place: Place, settings: Settings, fps: int) -> BagEpisode:
    bag = str(ref.path)
    topics = set(backend.topics)
    # a view may list alternative topics: bind each to the first one this bag records
    mapping = dataclasses.replace(mapping, views=tuple(v.pick(topics) or v for v in mapping.views))
    problems: list[str] = []
    warnings: list[str] = []
    listing = ", ".join(sorted(topics)) if len(topics) <= 12 else ", ".join(sorted(topics)[:12]) + f", ... ({len(topics)} topics)"
    derive = mapping.action_from == "next_state"  # an action entry with no recorded topic is derived, not missing

    # Which topic and path each source reads; the grid spans required entries and views.
    wanted: dict[str, set[tuple[str, ...]]] = {}  # numeric topic -> attribute paths
    fields: dict[str, tuple[str, tuple[str, ...]]] = {}  # mapping field -> (topic, path)
    required_streams: set[str] = set()
    chosen: list[tuple[str, Any]] = []  # (where, source) actually used per entry
    optional_absent: list[str] = []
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
                picked = picked or (src, hit)
            tried = ", ".join(s.field for s in entry.sources)
            if picked is None:
                if entry.required and not (kind == "action" and derive):
                    problems.append(
                        f"bag {ref.source_id}: {where}: no topic for field {tried} in the bag (rule: a required entry's topic must be "
                        f"recorded; bag topics: {listing})"
                    )
                elif not entry.required and not (kind == "action" and derive):
                    optional_absent.append(f"{where} (optional): no topic for field {tried} in the bag: slot(s) {', '.join(entry.slots)} masked")
                continue
            chosen.append((where, picked[0]))
            if entry.required:
                required_streams.add(_stream(*picked[1]))
    view_topics: dict[str, str] = {}
    for spec in mapping.views:
        if spec.source not in topics:
            alt = f" (or {', '.join(spec.alternatives)})" if spec.alternatives else ""
            problems.append(
                f"bag {ref.source_id}: view {spec.key} (camera {spec.camera}): topic {spec.source}{alt} is not in the bag "
                f"(rule: every mapped view's topic must be recorded{'' if spec.required else '; this optional view is in other bags of the run'}; "
                f"bag topics: {listing})"
            )
            continue
        why = backend.image_problem(spec.source)
        if why is not None:
            problems.append(f"bag {ref.source_id}: view {spec.key}: topic {spec.source} {why}")
            continue
        view_topics[spec.key] = spec.source
        required_streams.add(spec.source)
    if problems:
        raise EpisodeError(ref.source_id, problems, file=bag)
    warnings += optional_absent

    # Pass 1: stamps of every used topic and the values of the numeric fields (stamped per field:
    # a protobuf message may lack a map key, then that field has no sample there).
    used = set(wanted) | set(view_topics.values())
    topic_stamps: dict[str, list[int]] = {t: [] for t in used}
    rows: dict[tuple[str, tuple[str, ...]], list] = {(t, p): [] for t, ps in wanted.items() for p in ps}
    row_stamps: dict[tuple[str, tuple[str, ...]], list[int]] = {k: [] for k in rows}
    no_header: dict[str, int] = {}
    field_errors: dict[tuple[str, tuple[str, ...]], str] = {}
    image_only = set(view_topics.values()) - set(wanted)
    decode = used if settings.stamps != "log" else set(wanted)
    for t, log_ns, i, msg in backend.messages(used, decode):
        if msg is None:
            topic_stamps[t].append(int(log_ns))
            continue
        ns, unset = _stamp(backend.stamp(msg), log_ns, settings.stamps)
        topic_stamps[t].append(ns)
        if unset:
            no_header[t] = no_header.get(t, 0) + 1
        if t in image_only:
            continue
        for p in wanted.get(t, ()):
            key = (t, p)
            if key in field_errors:
                continue
            try:
                got = backend.value(msg, t, p)
            except _FieldError as err:
                field_errors[key] = f"bag {ref.source_id}: field {_stream(t, p)}: {err}" + (f" (topic {t} message {i})" if backend.kind == "mcap" else "")
                continue
            if got is not None:
                rows[key].append(got)
                row_stamps[key].append(ns)
    problems += list(field_errors.values())
    for t, k in sorted(no_header.items()):
        warnings.append(f"topic {t}: {k} message(s) with an unset (zero) header stamp, stamped by log time")
    stamps: dict[str, np.ndarray] = {t: np.asarray(v, np.int64) for t, v in topic_stamps.items() if t in view_topics.values()}
    for (t, p), v in row_stamps.items():
        stamps[_stream(t, p)] = np.asarray(v, np.int64)
    for s in sorted(required_streams):
        if len(stamps.get(s, ())) == 0 and not any(s == _stream(t, p) for t, p in field_errors):
            t = s if s in topic_stamps else next(t for t, p in rows if _stream(t, p) == s)
            if not topic_stamps[t]:
                problems.append(f"bag {ref.source_id}: topic {t} has no messages (rule: required topics and views must be recorded)")
            else:
                problems.append(
                    f"bag {ref.source_id}: field {s}: none of the {len(topic_stamps[t])} message(s) of topic {t} carries it "
                    "(rule: a required field must be recorded)"
                )
    if problems:
        raise EpisodeError(ref.source_id, problems, file=bag)

    series: dict[tuple[str, tuple[str, ...]], _Series] = {}
    for (t, p), r in rows.items():
        if not r:
            continue
        series[(t, p)] = s = _series(r, _stream(t, p))
        warnings += s.notes
    for where, src in chosen:
        hit = fields[src.field]
        s = series.get(hit)
        if s is not None and src.index is not None and s.order_varies:
            problems.append(
                f"bag {ref.source_id}: {where}: field {src.field} selects columns by position but the joint name order "
                f"changes between messages; select them by `names` ({', '.join(s.names or [])})"
            )

    # Alignment onto the grid at the target fps.
    align_stamps = {k: v for k, v in stamps.items() if len(v)}
    tol = int(round(settings.tolerance_ms * 1e6))
    al = ros.align(align_stamps, fps, settings.align, tol, sorted(required_streams))
    if al.n_grid == 0:
        firsts = {t: int(align_stamps[t].min()) for t in required_streams}
        lasts = {t: int(align_stamps[t].max()) for t in required_streams}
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
        if hit is None or hit not in series:
            return None
        key = _stream(*hit)
        return ros.sample(series[hit].values, al.index[key], al.valid[key])  # (n, width), NaN = no message in tolerance

    def names(field: str, subfield: str | None) -> list[str] | None:
        hit = fields.get(field)
        return None if hit is None or subfield is not None or hit not in series else series[hit].names

    run_mapping = mapping if fps == mapping.fps else dataclasses.replace(mapping, fps=fps)
    arrays, slot_problems = place(run_mapping, get, n, names=names)
    if slot_problems:
        raise EpisodeError(ref.source_id, [f"bag {ref.source_id}: {p}" for p in slot_problems], file=bag)

    # Pass 2: keep the payloads of the image messages the kept frames show.
    need = {t: np.unique(al.index[t]) for t in set(view_topics.values())}
    payloads: dict[str, dict[int, tuple]] = {t: {} for t in need}
    wanted_idx = {t: set(int(i) for i in v) for t, v in need.items()}
    for t, _, i, msg in backend.messages(set(need), set(need)):
        if i in wanted_idx[t] and i not in payloads[t]:
            payloads[t][i] = backend.image(msg, t)
    views = []
    for spec in mapping.views:
        t = view_topics[spec.key]
        used_idx = need[t]
        order = np.searchsorted(used_idx, al.index[t])  # (n,) position of each frame's message in `used_idx`
        where = f"bag {ref.source_id}: topic {t}"
        items = [(int(i), int(stamps[t][int(i)]), payloads[t][int(i)]) for i in used_idx]
        src = ros.MessageFrames(f"{bag}:{t}", items, order, _image_decoder(spec.modality, where))
        views.append((spec, src))
    return BagEpisode(
        source_id=ref.source_id,
        source_file=bag,
        arrays=arrays,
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
