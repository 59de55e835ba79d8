"""Generators of Galbot G1 recordings in both published forms, for tests and `--demo`.

- `write_robocoin(root, episodes)`: a LeRobot v2.1 dataset in the RoboCOIN layout (SPEC
  section 4): 21-D state = torso 3 | head 2 | left arm 7 | left gripper | right arm 7 | right
  gripper, 16-D action = left arm 7 | right arm 7 | left gripper | right gripper, three cameras.
- `write_mcap(root, episode)`: a ROS 2 MCAP bag with per-part JointState topics (shuffled joint
  order per message), Float64 gripper widths, JointState commands and JPEG cameras; its topic
  names are the ones schemas/robots/galbot_g1.yaml declares (an assumption, see that file).
Signals are deterministic functions of (episode, time) so tests know the expected slot values.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from converters.lerobot_fixtures import FixtureEpisode, write_v21_dataset

FPS = 30
STROKE_M = 0.1  # the open width galbot_g1.yaml declares
CAMERAS = ("observation.images.cam_front_head_rgb", "observation.images.cam_left_wrist_rgb", "observation.images.cam_right_wrist_rgb")
TOPICS = {k: f"/galbot/{k.split('.')[-1].removesuffix('_rgb')}/compressed" for k in CAMERAS}
LEFT = tuple(f"left_arm_joint{i}" for i in range(1, 8))
RIGHT = tuple(f"right_arm_joint{i}" for i in range(1, 8))


@dataclass(frozen=True)
class GalbotEpisode:
    index: int
    n_frames: int = 20
    task: str = "Put the bottle on the shelf"


def truth(ep: GalbotEpisode, t: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Physical signals at times t (s; default the frame times): arms (T, 7) rad, grippers (T,) m."""
    t = np.arange(ep.n_frames) / FPS if t is None else t
    ph = ep.index * 0.37
    j = np.arange(7)
    left = 0.6 * np.sin(2 * np.pi * 0.4 * t[:, None] + ph + j / 7)
    right = -0.5 * np.cos(2 * np.pi * 0.3 * t[:, None] + ph + j / 5)
    lg = STROKE_M * (0.5 + 0.45 * np.sin(2 * np.pi * 0.5 * t + ph))
    rg = STROKE_M * (0.5 - 0.45 * np.cos(2 * np.pi * 0.5 * t + ph))
    torso = np.stack([0.1 + 0 * t, 0.2 + 0.01 * t, 0.0 * t], axis=1)
    head = np.stack([0.05 * np.sin(t), 0.1 + 0 * t], axis=1)
    return {"left": left, "right": right, "left_grip": lg, "right_grip": rg, "torso": torso, "head": head}


def colour(camera: int, frame: int, episode: int) -> tuple[int, int, int]:
    return (40 + 60 * camera, 30 + (9 * frame) % 180, 50 + (17 * episode) % 150)


def robocoin_arrays(ep: GalbotEpisode) -> dict[str, np.ndarray]:
    tr = truth(ep)
    state = np.concatenate([tr["torso"], tr["head"], tr["left"], tr["left_grip"][:, None], tr["right"], tr["right_grip"][:, None]], axis=1)
    action = np.concatenate([tr["left"], tr["right"], tr["left_grip"][:, None], tr["right_grip"][:, None]], axis=1)
    return {"observation.state": state, "action": action}  # (T, 21), (T, 16)


def write_robocoin(root: str | Path, episodes: list[GalbotEpisode], video_size: tuple[int, int] = (48, 64)) -> Path:
    names_s = ["torso_joint1", "torso_joint2", "torso_joint3", "head_joint1", "head_joint2", *LEFT, "left_gripper", *RIGHT, "right_gripper"]
    names_a = [*LEFT, *RIGHT, "left_gripper", "right_gripper"]
    features = {
        "observation.state": {"dtype": "float32", "shape": [21], "names": names_s},
        "action": {"dtype": "float32", "shape": [16], "names": names_a},
    }
    eps = [FixtureEpisode(index=e.index, arrays=robocoin_arrays(e), task=e.task) for e in episodes]

    def col(key, cams, episode, frame):
        return colour(list(cams).index(key), frame, episode)

    return write_v21_dataset(root, features=features, episodes=eps, cameras=CAMERAS, fps=FPS, robot_type="galbot_g1", video_size=video_size, color=col)


def write_mcap(root: str | Path, ep: GalbotEpisode, size: tuple[int, int] = (48, 64), drop_topics: tuple[str, ...] = ()) -> Path:
    """One MCAP bag directory `root/galbot_<index>` covering the episode at FPS (plus jitter-free 50 Hz joints)."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    path = Path(root) / f"galbot_{ep.index}"
    t0 = 1_700_000_000_000_000_000
    dur = ep.n_frames / FPS
    rng = np.random.default_rng(ep.index)

    def header(ns: int):
        return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=int(ns // 10**9), nanosec=int(ns % 10**9)), frame_id="base")

    out = []
    joint_t = np.arange(0, dur + 0.1, 1 / 50)
    tr = truth(ep, joint_t)
    for part, names, key in (("left_arm", LEFT, "left"), ("right_arm", RIGHT, "right")):
        for topic in (f"/galbot/{part}/joint_states", f"/galbot/{part}/joint_command"):
            for k, t in enumerate(joint_t):
                order = list(rng.permutation(len(names)))
                msg = T["sensor_msgs/msg/JointState"](header=header(t0 + int(t * 1e9)), name=[names[i] for i in order],
                                                      position=tr[key][k][order].astype(np.float64), velocity=np.zeros(0), effort=np.zeros(0))
                out.append((t0 + int(t * 1e9), topic, "sensor_msgs/msg/JointState", msg))
    for side in ("left", "right"):
        for suffix in ("width", "width_command"):
            for k, t in enumerate(joint_t):
                out.append((t0 + int(t * 1e9), f"/galbot/{side}_gripper/{suffix}", "std_msgs/msg/Float64", T["std_msgs/msg/Float64"](data=float(tr[f"{side}_grip"][k]))))
    h, w = size
    for c, key in enumerate(CAMERAS):
        for f in range(ep.n_frames + 1):
            ns = t0 + int(f * 1e9 / FPS)
            bgr = np.broadcast_to(np.array(colour(c, f, ep.index)[::-1], np.uint8), (h, w, 3)).copy()
            ok, enc = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 95])
            msg = T["sensor_msgs/msg/CompressedImage"](header=header(ns), format="jpeg", data=enc.reshape(-1))
            out.append((ns, TOPICS[key], "sensor_msgs/msg/CompressedImage", msg))
    out = [o for o in out if o[1] not in drop_topics]
    out.sort(key=lambda x: x[0])
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as wr:
        conns = {}
        for ns, topic, msgtype, msg in out:
            if topic not in conns:
                conns[topic] = wr.add_connection(topic, msgtype, typestore=ts)
            wr.write(conns[topic], ns, bytes(ts.serialize_cdr(msg, msgtype)))
    return path
