"""Generator of ROS bags (ROS 2 MCAP and sqlite3, and ROS 1) for the rosbag converter's tests and `--demo`.

Real bags, written with rosbags.rosbag2.Writer and CDR serialization (ROS 1: rosbags.rosbag1.Writer
and ROS 1 serialization into `<name>.bag`), holding what a robot
recording has: topics at different rates with jitter, header stamps that differ from the log
times (log = stamp + a transport delay), and the quirks the converter must handle:

    /joint_states          sensor_msgs/JointState   50 Hz  joints named shoulder, elbow, wrist, in a
                                                          different (shuffled) order in every message
    /arm_controller/command std_msgs/Float64MultiArray 25 Hz  commanded positions, (shoulder, elbow, wrist)
    /gripper/width         std_msgs/Float64         20 Hz  metres, 0.08 = open, 0.0 = closed (optional)
    /camera/image_raw      sensor_msgs/Image        15 Hz  rgb8 (or bgr8 / mono8)
    /wrist/image/compressed sensor_msgs/CompressedImage 10 Hz  JPEG

Quirks: a missing topic, a corrupt JPEG, a camera gap (frames dropped by the alignment).
Signals are deterministic functions of time so tests can compute expected values (`joint_truth`,
`command_truth`, `gripper_truth`) and which message a frame shows (`camera_colour`, `wrist_colour`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
import yaml

JOINTS = ("shoulder", "elbow", "wrist")
T0_NS = 1_700_000_000_000_000_000  # stamp of the bag's first sample
LOG_DELAY_NS = 7_000_000  # log time = header stamp + 7 ms (the converter must use the header stamp)
GRIPPER_OPEN_M = 0.08


@dataclass(frozen=True)
class FixtureBag:
    """One bag to generate. Defaults give a clean 2 s episode; fields add quirks."""

    name: str
    storage: Literal["mcap", "sqlite3", "ros1"] = "mcap"
    duration_s: float = 2.0
    joint_hz: float = 50.0
    command_hz: float = 25.0
    gripper_hz: float = 20.0
    camera_hz: float = 15.0
    wrist_hz: float = 10.0
    jitter_ms: float = 3.0  # uniform +- jitter of every stamp
    height: int = 24
    width: int = 32
    camera_encoding: Literal["rgb8", "bgr8", "mono8"] = "rgb8"
    gripper: bool = True
    drop_topics: tuple[str, ...] = ()
    corrupt_jpeg_at: int | None = None  # index of a /wrist/image/compressed message cut to 10 bytes
    camera_gap_s: tuple[float, float] | None = None  # /camera/image_raw records nothing in [a, b) s
    seed: int = 0


def joint_truth(t_s: np.ndarray) -> np.ndarray:
    """(N, 3) rad joint positions (shoulder, elbow, wrist) at times t (s from the bag start)."""
    t = np.asarray(t_s, np.float64)[:, None]
    return 0.6 * np.sin(2 * np.pi * 0.4 * t + np.arange(3)) + np.array([0.1, -0.2, 0.3])


def command_truth(t_s: np.ndarray) -> np.ndarray:
    """(N, 3) rad commanded positions: the state 0.1 s ahead."""
    return joint_truth(np.asarray(t_s, np.float64) + 0.1)


def gripper_truth(t_s: np.ndarray) -> np.ndarray:
    """(N,) gripper width in metres, between 0.08 (open) and 0 (closed)."""
    return GRIPPER_OPEN_M * (0.5 + 0.5 * np.cos(2 * np.pi * 0.5 * np.asarray(t_s, np.float64)))


def camera_colour(k: int) -> tuple[int, int, int]:
    """RGB colour of every pixel of /camera/image_raw message k (mono8: the first value)."""
    return (20 + (9 * k) % 220, 120, 200)


def wrist_colour(k: int) -> tuple[int, int, int]:
    """RGB colour of every pixel of /wrist/image/compressed message k."""
    return (200, 20 + (11 * k) % 220, 60)


def _stamps(hz: float, duration_s: float, jitter_ms: float, rng: np.random.Generator, offset_s: float = 0.0) -> np.ndarray:
    """(M,) ns header stamps at `hz` with uniform jitter, sorted, inside [0, duration]."""
    n = int(np.floor(duration_s * hz)) + 1
    t = offset_s + np.arange(n) / hz + rng.uniform(-jitter_ms, jitter_ms, n) / 1000.0
    t = np.clip(t, 0.0, duration_s)
    return T0_NS + np.sort(np.round(t * 1e9).astype(np.int64))


def topic_stamps(bag: FixtureBag) -> dict[str, np.ndarray]:
    """Header stamps (ns) of every topic a bag holds, as written."""
    rng = np.random.default_rng(bag.seed)
    out = {
        "/joint_states": _stamps(bag.joint_hz, bag.duration_s, bag.jitter_ms, rng),
        "/arm_controller/command": _stamps(bag.command_hz, bag.duration_s, bag.jitter_ms, rng, 0.004),
        "/camera/image_raw": _stamps(bag.camera_hz, bag.duration_s, bag.jitter_ms, rng, 0.002),
        "/wrist/image/compressed": _stamps(bag.wrist_hz, bag.duration_s, bag.jitter_ms, rng, 0.006),
    }
    if bag.gripper:
        out["/gripper/width"] = _stamps(bag.gripper_hz, bag.duration_s, bag.jitter_ms, rng, 0.001)
    if bag.camera_gap_s is not None:
        a, b = (T0_NS + int(x * 1e9) for x in bag.camera_gap_s)
        s = out["/camera/image_raw"]
        out["/camera/image_raw"] = s[(s < a) | (s >= b)]
    for t in bag.drop_topics:
        out.pop(t, None)
    return out


def seconds(stamps_ns: np.ndarray) -> np.ndarray:
    return (np.asarray(stamps_ns, np.int64) - T0_NS) / 1e9


def joint_orders(bag: FixtureBag, n: int) -> list[tuple[str, ...]]:
    """The name order of each /joint_states message (a different permutation per message)."""
    rng = np.random.default_rng(bag.seed + 1)
    return [tuple(JOINTS[i] for i in rng.permutation(len(JOINTS))) for _ in range(n)]


def write_bag(root: str | Path, bag: FixtureBag) -> Path:
    """Write one bag: a ROS 2 bag directory `root/<name>`, or `root/<name>.bag` for ROS 1; returns its path."""
    from rosbags.typesys import Stores, get_typestore

    ros1 = bag.storage == "ros1"
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    T = ts.types
    path = Path(root) / (f"{bag.name}.bag" if ros1 else bag.name)
    path.parent.mkdir(parents=True, exist_ok=True)

    def header(ns: int, frame: str):
        stamp = T["builtin_interfaces/msg/Time"](sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))
        return T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame) if ros1 else T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

    stamps = topic_stamps(bag)
    out: list[tuple[int, str, str, object]] = []  # (log ns, topic, type, message)
    if "/joint_states" in stamps:
        s = stamps["/joint_states"]
        vals = joint_truth(seconds(s))
        for k, (ns, order) in enumerate(zip(s, joint_orders(bag, len(s)), strict=True)):
            pos = np.array([vals[k, JOINTS.index(j)] for j in order])
            msg = T["sensor_msgs/msg/JointState"](header=header(ns, "base"), name=list(order), position=pos, velocity=pos * 0.0 + 0.1, effort=np.zeros(0))
            out.append((ns + LOG_DELAY_NS, "/joint_states", "sensor_msgs/msg/JointState", msg))
    if "/arm_controller/command" in stamps:
        s = stamps["/arm_controller/command"]
        vals = command_truth(seconds(s))
        layout = T["std_msgs/msg/MultiArrayLayout"](dim=[T["std_msgs/msg/MultiArrayDimension"](label="joint", size=3, stride=3)], data_offset=0)
        for k, ns in enumerate(s):
            # no header: the converter stamps it by log time, which lags by LOG_DELAY_NS
            msg = T["std_msgs/msg/Float64MultiArray"](layout=layout, data=vals[k].copy())
            out.append((ns, "/arm_controller/command", "std_msgs/msg/Float64MultiArray", msg))
    if "/gripper/width" in stamps:
        s = stamps["/gripper/width"]
        for ns, w in zip(s, gripper_truth(seconds(s)), strict=True):
            out.append((ns, "/gripper/width", "std_msgs/msg/Float64", T["std_msgs/msg/Float64"](data=float(w))))
    if "/camera/image_raw" in stamps:
        full = topic_stamps(replace(bag, camera_gap_s=None, drop_topics=()))["/camera/image_raw"]
        for ns in stamps["/camera/image_raw"]:
            k = int(np.searchsorted(full, ns))  # colour follows the index in the gap-free stream
            rgb = np.array(camera_colour(k), np.uint8)
            if bag.camera_encoding == "mono8":
                img, step = np.full((bag.height, bag.width, 1), rgb[0], np.uint8), bag.width
            else:
                px = rgb if bag.camera_encoding == "rgb8" else rgb[::-1]
                img, step = np.broadcast_to(px, (bag.height, bag.width, 3)).copy(), bag.width * 3
            msg = T["sensor_msgs/msg/Image"](header=header(ns, "camera"), height=bag.height, width=bag.width, encoding=bag.camera_encoding,
                                             is_bigendian=0, step=step, data=img.reshape(-1))
            out.append((ns + LOG_DELAY_NS, "/camera/image_raw", "sensor_msgs/msg/Image", msg))
    if "/wrist/image/compressed" in stamps:
        for k, ns in enumerate(stamps["/wrist/image/compressed"]):
            bgr = np.broadcast_to(np.array(wrist_colour(k)[::-1], np.uint8), (bag.height, bag.width, 3)).copy()
            ok, enc = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 95])
            assert ok
            data = enc.reshape(-1)
            if bag.corrupt_jpeg_at == k:
                data = data[:10].copy()  # a JPEG cut after its first bytes: SOI + APP0 marker only
            msg = T["sensor_msgs/msg/CompressedImage"](header=header(ns, "wrist"), format="jpeg", data=data)
            out.append((ns + LOG_DELAY_NS, "/wrist/image/compressed", "sensor_msgs/msg/CompressedImage", msg))
    out.sort(key=lambda x: x[0])
    if ros1:
        from rosbags.rosbag1 import Writer as Ros1Writer

        writer, serialize = Ros1Writer(path), ts.serialize_ros1
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        plugin = StoragePlugin.MCAP if bag.storage == "mcap" else StoragePlugin.SQLITE3
        writer, serialize = Writer(path, version=9, storage_plugin=plugin), ts.serialize_cdr
    with writer as w:
        conns = {}
        for _, topic, msgtype, _ in out:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=ts)
        for log_ns, topic, msgtype, msg in out:
            w.write(conns[topic], int(log_ns), bytes(serialize(msg, msgtype)))
    return path


def write_bags(root: str | Path, bags: list[FixtureBag]) -> list[Path]:
    return [write_bag(root, b) for b in bags]


MAPPING = {
    "robot": "fixture_arm",
    "description": "Fixture 3-joint arm with a parallel gripper, recorded as ROS 2 bags (converters/rosbag_fixtures.py)",
    "instance_id": 201,
    "converter": "rosbag",
    "slot_schema_version": 1,
    "fps": 10,
    "state": [
        {"name": "arm", "sources": [{"field": "/joint_states/position", "names": ["shoulder", "elbow", "wrist"]}],
         "slots": ["arm0_joint0", "arm0_joint1", "arm0_joint2"], "unit": "rad"},
        {"name": "gripper", "sources": [{"field": "/gripper/width", "index": [0]}], "slots": ["gripper_0"], "unit": "m",
         "conversion": {"kind": "closed_ratio", "open": GRIPPER_OPEN_M, "closed": 0.0}, "required": False},
    ],
    "action": [
        {"name": "arm", "sources": [{"field": "/arm_controller/command/data", "index": [0, 1, 2]}],
         "slots": ["arm0_joint0", "arm0_joint1", "arm0_joint2"], "unit": "rad"},
    ],
    "views": [
        {"camera": "/camera/image_raw", "source": "/camera/image_raw", "role": "third_person", "modality": "rgb"},
        {"camera": "/wrist/image/compressed", "source": "/wrist/image/compressed", "role": "wrist", "modality": "rgb"},
    ],
}


def write_mapping(path: str | Path, **changes) -> Path:
    """Write the fixture robot's mapping YAML (top-level keys replaced by `changes`); returns its path."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(yaml.safe_dump({**MAPPING, **changes}, sort_keys=False))
    return p


def demo_bags() -> list[FixtureBag]:
    """What `rhinovla-convert rosbag --demo` converts: clean bags in both storages and one corrupt JPEG."""
    return [
        FixtureBag("demo_mcap", storage="mcap", seed=1),
        FixtureBag("demo_sqlite3", storage="sqlite3", seed=2, camera_encoding="bgr8"),
        FixtureBag("demo_camera_gap", storage="mcap", seed=3, camera_gap_s=(0.8, 1.2)),
        FixtureBag("demo_corrupt_jpeg", storage="mcap", seed=4, corrupt_jpeg_at=3),
    ]


def write_demo(root: str | Path) -> list[Path]:
    return write_bags(Path(root) / "bags", demo_bags())
