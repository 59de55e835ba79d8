"""ROS 1 bags, ROS 2 bags (sqlite3 .db3 and MCAP) and bare MCAP files: discovery and container backends.

One bag is one episode (or one per segment, when the bag is split at gaps: see
rhinovla_data.sources.bag_read). A bag is a ROS 1 `.bag` file, a ROS 2 bag directory with
`metadata.yaml`, or a bare file: an `.mcap` file without metadata.yaml (ROS 2 CDR channels, read by
rosbags' AnyReader as recorded by non-rosbag2 tools such as PrismaX's collector; or protobuf
channels, as Galbot records them) or a `.db3` file whose metadata.yaml is missing.

A bag directory that lost its metadata.yaml is not skipped and not read silently: each of its
storage files is read as a bare file, with a warning in its episode (a split bag's files then
become one episode each; `ros2 bag reindex DIR` rebuilds the metadata). A bare `.mcap` file that
carries rosbag2's own metadata record (so it came from a bag directory) gets the same warning;
one without it (a recording tool's own MCAP) reads without one.

Reading goes through a small backend per container (`_RosbagsBackend`: rosbags' AnyReader for
ROS 1 / ROS 2 bags and bare ROS 2 files; `_ProtobufBackend`: rhinovla_data.sources.mcap_protobuf
for protobuf MCAP files), so alignment, tolerance, dropped-frame accounting and image decoding
are one implementation (bag_read).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rhinovla_data.contract.errors import EpisodeError, RhinoVLAError
from rhinovla_data.contract.mapping import ViewSpec
from rhinovla_data.sources import mcap_protobuf, ros
from rhinovla_data.sources.bag_fields import FieldError, extract, ros_stamp

DEFAULT_TOLERANCE_MS = 50.0
# A required stream silent for longer than this splits the bag (or quarantines it): 5 frames at
# 10 fps, 15 at 30 fps; the recorder lost data there, and splicing would hide a jump in time.
DEFAULT_MAX_GAP_MS = 500.0
STAMP_MODES = ("header", "log")
GAP_MODES = ("split", "quarantine")
IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
STORAGE_SUFFIXES = (".db3", ".mcap")  # rosbag2 storage files
ROS_ENCODINGS = ("cdr", "ros2msg", "ros2idl", "ros1", "ros1msg")  # MCAP channel / schema encodings rosbags reads


@dataclass(frozen=True)
class Settings:
    """How bags are put on the frame grid (CLI flags; the mapping schema has no place for them)."""

    fps: int | None = None  # target fps; None = the mapping's fps
    align: ros.AlignPolicy = "nearest"
    tolerance_ms: float = DEFAULT_TOLERANCE_MS
    stamps: str = "header"  # header.stamp when present, else log time; "log": log time always
    task: str | None = None  # task text; None = the bag's name
    max_gap_ms: float = DEFAULT_MAX_GAP_MS  # a required stream silent longer than this is a gap
    on_gap: str = "split"  # "split": one episode per gap-free segment; "quarantine": refuse the bag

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
        if not (self.max_gap_ms > 0 and np.isfinite(self.max_gap_ms)):
            problems.append(f"--max-gap-ms: expected a finite number > 0, got {self.max_gap_ms!r}")
        elif self.tolerance_ms * 2 > self.max_gap_ms:
            # a grid frame may sit tolerance away from its message on both sides of a silence: a
            # tolerance over half the gap limit would bridge the gaps this limit splits at
            problems.append(
                f"--tolerance-ms {self.tolerance_ms:g} is more than half of --max-gap-ms {self.max_gap_ms:g} (rule: the tolerance "
                "may not bridge a gap; raise --max-gap-ms with it)"
            )
        if self.on_gap not in GAP_MODES:
            problems.append(f"--on-gap: {self.on_gap!r}; known: {', '.join(GAP_MODES)}")
        if problems:
            raise RhinoVLAError("; ".join(problems))

    @property
    def tolerance_ns(self) -> int:
        return int(round(self.tolerance_ms * 1e6))

    @property
    def max_gap_ns(self) -> int:
        return int(round(self.max_gap_ms * 1e6))


@dataclass(frozen=True)
class Segment:
    """Part `index` of `count` of a bag split at gaps: the messages stamped in [start_ns, end_ns]."""

    index: int
    count: int
    start_ns: int
    end_ns: int
    note: str  # how and where the bag was split (a warning of each segment's episode)


@dataclass(frozen=True)
class BagRef:
    path: Path
    segment: Segment | None = None

    @property
    def bag_id(self) -> str:
        return self.path.stem if self.path.suffix in (".bag", *STORAGE_SUFFIXES) and not self.path.is_dir() else self.path.name

    @property
    def source_id(self) -> str:
        return self.bag_id if self.segment is None else f"{self.bag_id}/segment_{self.segment.index:02d}"

    @property
    def bare(self) -> bool:
        """A storage file read without a ROS 2 metadata.yaml (a bare .mcap or .db3 file)."""
        return self.path.suffix in STORAGE_SUFFIXES and not self.path.is_dir()


# -- discovery --------------------------------------------------------------------------------


def _is_ros2_dir(p: Path) -> bool:
    return p.is_dir() and (p / "metadata.yaml").is_file()


def _storage_files(d: Path) -> list[Path]:
    """The rosbag2 storage files directly in `d` (regular files only)."""
    return [c for c in sorted(d.iterdir()) if c.suffix in STORAGE_SUFFIXES and c.is_file() and not c.name.startswith(".")]


def _inside(p: Path) -> list[BagRef]:
    """The bags of a directory that is not itself a ROS 2 bag: .bag/.mcap/.db3 files, bag directories,
    and the storage files of sub-directories that hold them without metadata.yaml (one level)."""
    found: list[BagRef] = []
    for c in sorted(p.iterdir()):
        if c.name.startswith("."):
            continue
        if c.is_file() and c.suffix in (".bag", *STORAGE_SUFFIXES):
            found.append(BagRef(c))
        elif _is_ros2_dir(c):
            found.append(BagRef(c))
        elif c.is_dir():
            found += [BagRef(f) for f in _storage_files(c)]  # a bag directory whose metadata.yaml is missing
    return found


def discover(paths: list[str | Path]) -> list[BagRef]:
    """Every bag named by `paths`: ROS 1 .bag files, ROS 2 bag directories (metadata.yaml), the
    .db3/.mcap file of a ROS 2 bag, a bare .mcap or .db3 file (one episode per file), or a
    directory holding any of those (one level, sorted; see the module doc for bag directories
    without metadata.yaml)."""
    refs: list[BagRef] = []
    for raw in paths:
        p = Path(raw)
        if p.is_file() and p.suffix == ".bag":
            refs.append(BagRef(p))
        elif p.is_file() and p.suffix in STORAGE_SUFFIXES and _is_ros2_dir(p.parent):
            refs.append(BagRef(p.parent))
        elif p.is_file() and p.suffix in STORAGE_SUFFIXES:
            refs.append(BagRef(p))
        elif _is_ros2_dir(p):
            refs.append(BagRef(p))
        elif p.is_dir():
            found = _inside(p)
            if not found:
                raise RhinoVLAError(
                    f"{p}: no bags inside (expected ROS 1 *.bag files, ROS 2 bag directories with metadata.yaml, *.mcap or *.db3 files)"
                )
            refs.extend(found)
        elif not p.exists():
            raise RhinoVLAError(f"{p}: no such file or directory")
        else:
            raise RhinoVLAError(
                f"{p}: not a bag (expected a regular ROS 1 .bag file, a ROS 2 bag directory with metadata.yaml, or an .mcap / .db3 file)"
            )
    seen: dict[Path, BagRef] = {}
    for r in refs:
        seen.setdefault(r.path.resolve(), r)
    return list(seen.values())


def bare_file_note(ref: BagRef) -> str | None:
    """The warning a bare storage file gets when it looks like part of a ROS 2 bag directory whose
    metadata.yaml is missing (always for .db3; for .mcap when it carries rosbag2's metadata record)."""
    if not ref.bare:
        return None
    if ref.path.suffix == ".mcap" and "rosbag2" not in _mcap_metadata_names(ref.path):
        return None  # a recording tool's own MCAP file: bare by design
    siblings = [f.name for f in _storage_files(ref.path.parent) if f != ref.path]
    split = f"; its directory holds {len(siblings)} more storage file(s), each read as its own episode" if siblings else ""
    return (
        f"{ref.path.name}: no metadata.yaml in {ref.path.parent}: read as a bare {ref.path.suffix[1:]} storage file{split} "
        f"(rosbag2 writes metadata.yaml beside its storage files; `ros2 bag reindex {ref.path.parent}` rebuilds it)"
    )


def _mcap_metadata_names(path: Path) -> set[str]:
    """Names of the metadata records of an MCAP file (rosbag2 writes one named "rosbag2"); empty when unreadable."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            return {m.name for m in make_reader(f).iter_metadata()}
    except (McapError, OSError, EOFError, ValueError):
        return set()


# -- images ------------------------------------------------------------------------------------


def _image_payload(msg: Any, msgtype: str) -> tuple:
    data = bytes(memoryview(np.ascontiguousarray(msg.data)).cast("B"))
    if msgtype.endswith("/CompressedImage"):
        return ("compressed", str(msg.format), data)
    return ("raw", str(msg.encoding), int(msg.height), int(msg.width), int(msg.step), data, bool(msg.is_bigendian))


# -- containers --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Malformed:
    """A message that does not deserialize as its declared type (what the reader said)."""

    msgtype: str
    error: str


class _RosbagsBackend:
    """ROS 1 / ROS 2 bags (and bare ROS 2 .mcap / .db3 files) through rosbags' AnyReader."""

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

    def _raw(self, topics: set[str]):
        """(connection, log ns, message index in its topic, serialized bytes), in bag order."""
        conns = [c for t in topics for c in self._conns[t]]
        counters = dict.fromkeys(topics, 0)
        # (rosbags reads EVERY connection when given an empty list)
        for conn, log_ns, raw in self._reader.messages(connections=conns) if conns else ():
            i = counters[conn.topic]
            counters[conn.topic] += 1
            yield conn, int(log_ns), i, raw

    def messages(self, topics: set[str], decode: set[str]):
        """(topic, log ns, message index in its topic, message / Malformed / None when not decoded), in bag order."""
        for conn, log_ns, i, raw in self._raw(topics):
            t = conn.topic
            msg = None
            if t in decode:
                try:
                    msg = self._reader.deserialize(raw, conn.msgtype)
                except Exception as err:  # rosbags raises several types for a malformed message
                    msg = Malformed(conn.msgtype, f"{type(err).__name__}: {err}")
            yield t, log_ns, i, msg

    def header_stamps(self, topics: set[str]):
        """(topic, log ns, message index, header stamp ns or None) in bag order, without deserializing:
        a type whose first field is a std_msgs/Header has its stamp at a fixed place in the bytes
        (CDR: after the 4-byte encapsulation; ROS 1: after the uint32 seq); a type without a
        header field has none. Other types are deserialized. Used to find gaps before converting."""
        layout = {t: self._header_layout(self._type[t]) for t in topics}
        for conn, log_ns, i, raw in self._raw(topics):
            t = conn.topic
            how = layout[t]
            if how == "none":
                yield t, log_ns, i, None
            elif how == "first" and len(raw) >= 12:
                if self._reader.is2:  # CDR encapsulation: byte 1 is 1 for little endian
                    sec, nsec = struct.unpack_from("<iI" if raw[1] == 1 else ">iI", raw, 4)
                else:
                    sec, nsec = struct.unpack_from("<II", raw, 4)
                yield t, log_ns, i, int(sec) * ros.NS + int(nsec)
            else:
                try:
                    yield t, log_ns, i, ros_stamp(self._reader.deserialize(raw, conn.msgtype))
                except Exception:  # a malformed message: the load reports it; here it only has its log time
                    yield t, log_ns, i, None

    def _header_layout(self, msgtype: str) -> str:
        """"first": a std_msgs/Header is the first field; "none": no field named header; "other": deserialize."""
        try:
            fields = self._reader.typestore.fielddefs[msgtype][1]
        except (AttributeError, KeyError):
            return "other"
        names = [f[0] for f in fields]
        if "header" not in names:
            return "none"
        first = fields[0]
        return "first" if first[0] == "header" and first[1][-1] == "std_msgs/msg/Header" else "other"

    def value(self, msg: Any, topic: str, path: tuple[str, ...]):
        return extract(msg, self._type[topic], path)

    def stamp(self, msg: Any) -> int | None:
        return ros_stamp(msg)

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

    def __init__(self, f: mcap_protobuf.ProtobufMcap):
        self._f = f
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
            raise FieldError(str(err)) from err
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


def open_backend(ref: BagRef):
    """The backend of a bag: protobuf for an .mcap file with protobuf channels, rosbags otherwise."""
    if ref.bare and ref.path.suffix == ".mcap":
        f = mcap_protobuf.ProtobufMcap(ref.path)
        if f.topics:
            return _ProtobufBackend(f)
        other = dict(f.other_topics)
        f.close()
        if not any(e.lower() in ROS_ENCODINGS for e in other.values()):
            listing = ", ".join(f"{t} ({e})" for t, e in sorted(other.items())) or "none"
            raise RhinoVLAError(f"no protobuf or ROS (cdr / ros1) channel in this .mcap file (channels: {listing})")
    return _RosbagsBackend(ref)


def topics_of(ref: BagRef) -> set[str]:
    """The topics a bag records (opens it; raises EpisodeError for an unreadable one)."""
    try:
        backend = open_backend(ref)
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
