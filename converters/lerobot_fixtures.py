"""Generator of LeRobot v2.1 datasets written by hand in the exact v2.1 layout, plus AgiBot G2 archives.

Generic part (reusable for any robot published as LeRobot v2.1, e.g. Galbot RoboCOIN's 21-D
state): `write_v21_dataset(root, features=..., episodes=[FixtureEpisode(...)], cameras=...)`
writes

    meta/info.json               codebase_version "v2.1", data_path / video_path templates, features
    meta/episodes.jsonl          {"episode_index", "tasks": [text], "length"} per line
    meta/tasks.jsonl             {"task_index", "task"} per line
    meta/episodes_stats.jsonl    {"episode_index", "stats": {feature: {min, max, mean, std, count}}}
    data/chunk-000/episode_000000.parquet   the vector features + timestamp, frame_index,
                                            episode_index, index, task_index
    videos/chunk-000/<video_key>/episode_000000.mp4   one per episode and camera (h264 or AV1)

without going through lerobot (lerobot 0.6 only writes v3.0). `pack_tar_gz(tree, path)` packs a
tree as a `.tar.gz` whose single top-level directory is the dataset.

AgiBot World 2026 (G2) part: `write_g2_archive(root, name, [G2Episode(...)], ...)` writes a
v2.1 tree with robot_type "g2a" whose `observation.state` / `action` are described by
`field_descriptions` (see rhinovla_data/lerobot_source.py for the accepted shapes). Knobs:
`order` / `action_order` permute the sub-field layout (so archives differ like the real ones),
`fd_style` picks where and how the descriptions are written, `names_in` where per-column names
are, `drop_subfields` leaves entries out of field_descriptions (a quirk: the columns are still
there, their description is not), `G2Episode.corrupt_video` truncates one camera's mp4.
Signals are deterministic functions of (seed, frame): `g2_truth(...)` gives the physical
values so tests can check slot placement; equal seeds give equal physics in any layout.
"""

from __future__ import annotations

import json
import shutil
import tarfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any, Literal

import av
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

V21_DATA_PATH = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
V21_VIDEO_PATH = "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"
CHUNKS_SIZE = 1000
STANDARD_COLUMNS = ("timestamp", "frame_index", "episode_index", "index", "task_index")


@dataclass
class FixtureEpisode:
    """One episode of a generic v2.1 dataset: per-feature (T, k) arrays and its task text."""

    index: int
    arrays: dict[str, np.ndarray]  # feature name -> (T, k) values (written as float32)
    task: str
    corrupt_video: str | None = None  # video key whose mp4 is truncated mid-file
    video_extra_frames: dict[str, int] = field(default_factory=dict)  # video key -> frames added (< 0: removed)

    @property
    def length(self) -> int:
        return int(next(iter(self.arrays.values())).shape[0])


def default_color(key: str, cameras: Sequence[str], episode: int, frame: int) -> tuple[int, int, int]:
    """Colour of every pixel of a generated frame (frames are uniform, so decoding is checkable)."""
    return (30 + (40 * list(cameras).index(key)) % 200, 30 + (7 * frame) % 190, 60 + (13 * episode) % 150)


def write_mp4(path: Path, colors: Sequence[tuple[int, int, int]], height: int, width: int, fps: int, codec: str = "libx264") -> None:
    """An mp4 of uniform frames, one per colour, with pts = frame index at 1/fps."""
    path.parent.mkdir(parents=True, exist_ok=True)
    options = {"preset": "12", "crf": "35"} if codec == "libsvtav1" else {"preset": "ultrafast", "crf": "18"}
    with av.open(str(path), "w") as out:
        stream = out.add_stream(codec, rate=fps, options=options)
        stream.width, stream.height, stream.pix_fmt = width, height, "yuv420p"
        stream.time_base = Fraction(1, fps)
        for i, rgb in enumerate(colors):
            img = np.empty((height, width, 3), np.uint8)
            img[:] = rgb
            vf = av.VideoFrame.from_ndarray(img, format="rgb24")
            vf.pts = i
            for packet in stream.encode(vf):
                out.mux(packet)
        for packet in stream.encode(None):
            out.mux(packet)


def _list_column(values: np.ndarray) -> pa.Array:
    values = np.asarray(values, dtype=np.float32)
    k = values.shape[1]
    return pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1), pa.float32()), k)


def _stats(values: np.ndarray) -> dict[str, Any]:
    v = np.asarray(values, dtype=np.float64).reshape(values.shape[0], -1)
    return {
        "min": v.min(0).tolist(),
        "max": v.max(0).tolist(),
        "mean": v.mean(0).tolist(),
        "std": v.std(0).tolist(),
        "count": [int(v.shape[0])],
    }


def write_v21_dataset(
    root: str | Path,
    *,
    features: dict[str, dict[str, Any]],
    episodes: Sequence[FixtureEpisode],
    cameras: Sequence[str] = (),
    fps: int = 30,
    robot_type: str | None = None,
    video_size: tuple[int, int] = (48, 64),
    codec: str = "libx264",
    color: Callable[[str, Sequence[str], int, int], tuple[int, int, int]] = default_color,
    info_extra: dict[str, Any] | None = None,
) -> Path:
    """Write a LeRobot v2.1 dataset. `features` holds the vector features (dtype/shape/names and
    any extra keys such as field_descriptions); video and standard columns are added here."""
    root = Path(root)
    (root / "meta").mkdir(parents=True, exist_ok=True)
    h, w = video_size
    task_index: dict[str, int] = {}
    for ep in episodes:
        task_index.setdefault(ep.task, len(task_index))
    all_features: dict[str, Any] = {k: dict(v) for k, v in features.items()}
    for key in cameras:
        all_features[key] = {
            "dtype": "video",
            "shape": [h, w, 3],
            "names": ["height", "width", "channels"],
            "info": {
                "video.fps": float(fps),
                "video.height": h,
                "video.width": w,
                "video.channels": 3,
                "video.codec": "av1" if codec == "libsvtav1" else "h264",
                "video.pix_fmt": "yuv420p",
                "video.is_depth_map": False,
                "has_audio": False,
            },
        }
    all_features["timestamp"] = {"dtype": "float32", "shape": [1], "names": None}
    for name in STANDARD_COLUMNS[1:]:
        all_features[name] = {"dtype": "int64", "shape": [1], "names": None}
    total_frames = sum(ep.length for ep in episodes)
    info = {
        "codebase_version": "v2.1",
        "robot_type": robot_type,
        "total_episodes": len(episodes),
        "total_frames": total_frames,
        "total_tasks": len(task_index),
        "total_videos": len(episodes) * len(cameras),
        "total_chunks": max(1, -(-len(episodes) // CHUNKS_SIZE)),
        "chunks_size": CHUNKS_SIZE,
        "fps": fps,
        "splits": {"train": f"0:{len(episodes)}"},
        "data_path": V21_DATA_PATH,
        "video_path": V21_VIDEO_PATH if cameras else None,
        "features": all_features,
        **(info_extra or {}),
    }
    (root / "meta" / "info.json").write_text(json.dumps(info, indent=4))
    (root / "meta" / "tasks.jsonl").write_text("".join(json.dumps({"task_index": i, "task": t}) + "\n" for t, i in task_index.items()))
    ep_lines, stat_lines = [], []
    global_index = 0
    for ep in episodes:
        n = ep.length
        chunk = ep.index // CHUNKS_SIZE
        cols: dict[str, pa.Array] = {}
        for name in features:
            arr = np.asarray(ep.arrays[name])
            if arr.shape != (n, int(np.prod(features[name]["shape"]))):
                raise ValueError(f"episode {ep.index}: {name} has shape {arr.shape}, feature says {features[name]['shape']}")
            cols[name] = _list_column(arr)
        cols["timestamp"] = pa.array((np.arange(n) / fps).astype(np.float32))
        cols["frame_index"] = pa.array(np.arange(n, dtype=np.int64))
        cols["episode_index"] = pa.array(np.full(n, ep.index, dtype=np.int64))
        cols["index"] = pa.array(np.arange(global_index, global_index + n, dtype=np.int64))
        cols["task_index"] = pa.array(np.full(n, task_index[ep.task], dtype=np.int64))
        path = root / V21_DATA_PATH.format(episode_chunk=chunk, episode_index=ep.index)
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.table(cols), path)
        for key in cameras:
            m = n + ep.video_extra_frames.get(key, 0)
            vpath = root / V21_VIDEO_PATH.format(episode_chunk=chunk, video_key=key, episode_index=ep.index)
            write_mp4(vpath, [color(key, cameras, ep.index, i) for i in range(m)], h, w, fps, codec)
            if ep.corrupt_video == key:
                data = vpath.read_bytes()
                vpath.write_bytes(data[: len(data) * 2 // 5])
        ep_lines.append(json.dumps({"episode_index": ep.index, "tasks": [ep.task], "length": n}) + "\n")
        stats = {name: _stats(ep.arrays[name]) for name in features}
        stats["timestamp"] = _stats(np.arange(n)[:, None] / fps)
        stat_lines.append(json.dumps({"episode_index": ep.index, "stats": stats}) + "\n")
        global_index += n
    (root / "meta" / "episodes.jsonl").write_text("".join(ep_lines))
    (root / "meta" / "episodes_stats.jsonl").write_text("".join(stat_lines))
    return root


def pack_tar_gz(tree: str | Path, path: str | Path, arcname: str | None = None) -> Path:
    """Pack a dataset tree as `path` (.tar.gz) with one top-level directory `arcname`."""
    tree, path = Path(tree), Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with tarfile.open(path, "w:gz", compresslevel=1) as tar:
        tar.add(tree, arcname=arcname or tree.name)
    return path


# -- AgiBot World 2026 (AgiBot G2) -----------------------------------------------------

G2_ROBOT_TYPE = "g2a"
G2_FPS = 30
G2_GRIPPER_CLOSED = -0.91  # G2 gripper state: 0 = open, -0.91 = closed (opposite sign to G1)
G2_CAMERAS = (
    "observation.images.head_color",
    "observation.images.hand_left_color",
    "observation.images.hand_right_color",
    "observation.images.back_left_fisheye_color",
    "observation.images.back_right_fisheye_color",
)
# sub-field name -> per-column names, in the canonical (unpermuted) order.
G2_SUBFIELDS: dict[str, tuple[str, ...]] = {
    "left_arm": tuple(f"left_arm_joint{j}" for j in range(1, 8)),
    "right_arm": tuple(f"right_arm_joint{j}" for j in range(1, 8)),
    "left_effector": ("left_gripper",),
    "right_effector": ("right_gripper",),
    "waist": ("waist_lift", "waist_torso_pitch", "waist_roll", "waist_pitch", "waist_yaw"),
    "head": ("head_yaw", "head_pitch", "head_roll"),
}
G2_ORDER = tuple(G2_SUBFIELDS)


@dataclass(frozen=True)
class G2Episode:
    index: int
    seed: int | None = None  # physics seed (defaults to the index); equal seeds = equal signals
    n_frames: int = 12
    gripper_state: Literal["same_as_action", "inverted"] = "same_as_action"
    corrupt_video: str | None = None  # video key truncated mid-file
    video_extra_frames: tuple[tuple[str, int], ...] = ()
    task: str = "Pick up the bottle and place it on the tray"

    @property
    def phys(self) -> int:
        return self.index if self.seed is None else self.seed


def g2_truth(ep: G2Episode) -> dict[str, np.ndarray]:
    """Physical signals by sub-field (canonical column order of G2_SUBFIELDS), state and action.

    arms rad; grippers closed ratio (0 open, 1 closed); waist (lift m, torso pitch, roll, pitch,
    yaw rad); head (yaw, pitch, roll rad). The action is the state one frame ahead.
    """
    n, phase = ep.n_frames, (ep.phys % 97) / 97.0
    t = np.arange(n, dtype=np.float64) / G2_FPS
    j = np.arange(14)
    joints = 0.8 * np.sin(2 * np.pi * (0.3 * t[:, None] + phase + j / 14.0)) + 0.05 * (j - 7)
    grip = 0.5 - 0.5 * np.cos(2 * np.pi * (0.4 * t[:, None] + phase + np.array([0.0, 0.25])))
    w = np.arange(5)
    waist = 0.1 * np.sin(2 * np.pi * (0.1 * t[:, None] + phase + w / 5.0))
    waist[:, 0] += 0.3  # lift in metres
    h = np.arange(3)
    head = 0.2 * np.sin(2 * np.pi * (0.2 * t[:, None] + phase + h / 3.0))
    state = {
        "left_arm": joints[:, :7],
        "right_arm": joints[:, 7:],
        "gripper_closed": grip,
        "waist": waist,
        "head": head,
    }
    ahead = lambda x: np.concatenate([x[1:], x[-1:]], axis=0)  # noqa: E731
    return {**state, **{f"action_{k}": ahead(v) for k, v in state.items()}}


def _g2_raw(ep: G2Episode, kind: str) -> dict[str, np.ndarray]:
    tr = g2_truth(ep)
    p = "" if kind == "state" else "action_"
    closed = tr[f"{p}gripper_closed"]
    if kind == "state":
        g = closed if ep.gripper_state == "same_as_action" else 1.0 - closed
        grip = G2_GRIPPER_CLOSED * g  # 0 = open, -0.91 = closed
    else:
        grip = closed  # commands: 0 = open, 1 = closed
    return {
        "left_arm": tr[f"{p}left_arm"],
        "right_arm": tr[f"{p}right_arm"],
        "left_effector": grip[:, :1],
        "right_effector": grip[:, 1:],
        "waist": tr[f"{p}waist"],
        "head": tr[f"{p}head"],
    }


def _layout(order: Sequence[str]) -> tuple[dict[str, list[int]], list[str]]:
    """Column positions of each sub-field when laid out in `order`, and the per-column names."""
    pos, names, at = {}, [], 0
    for sf in order:
        k = len(G2_SUBFIELDS[sf])
        pos[sf] = list(range(at, at + k))
        names += list(G2_SUBFIELDS[sf])
        at += k
    return pos, names


def _descriptions(pos: dict[str, list[int]], style: str, names_in: str, drop: set[str]) -> Any:
    entries = []
    for sf, idx in pos.items():
        if sf in drop:
            continue
        if style.endswith("start_end"):
            e: dict[str, Any] = {"start": idx[0], "end": idx[-1] + 1}
        else:
            e = {"indices": idx}
        if names_in == "field_descriptions":
            e["names"] = list(G2_SUBFIELDS[sf])
        e["description"] = f"{sf.replace('_', ' ')} ({len(idx)} values)"
        entries.append((sf, e))
    if style.startswith("list"):
        return [{"name": sf, **e} for sf, e in entries]
    return dict(entries)


def write_g2_archive(
    root: str | Path,
    name: str,
    episodes: Sequence[G2Episode],
    *,
    order: Sequence[str] = G2_ORDER,
    action_order: Sequence[str] | None = None,
    fd_style: Literal["dict", "dict_start_end", "list", "list_start_end"] = "dict",
    fd_place: Literal["feature", "top_level"] = "feature",
    names_in: Literal["features", "features_motors", "field_descriptions", "none"] = "features",
    drop_subfields: Sequence[tuple[str, str]] = (),  # (field, sub-field) left out of field_descriptions
    cameras: Sequence[str] = G2_CAMERAS,
    video_size: tuple[int, int] = (48, 64),
    codec: str = "libx264",
    pack: bool = False,
) -> Path:
    """Write one AgiBot World 2026 style archive at root/name (or root/name.tar.gz with pack)."""
    root = Path(root)
    action_order = list(action_order or order)
    features: dict[str, dict[str, Any]] = {}
    top_fd: dict[str, Any] = {}
    layouts = {}
    for fname, kind, ordr in (("observation.state", "state", order), ("action", "action", action_order)):
        if sorted(ordr) != sorted(G2_ORDER):
            raise ValueError(f"order must be a permutation of {G2_ORDER}, got {ordr}")
        pos, col_names = _layout(ordr)
        layouts[fname] = (kind, pos)
        ft: dict[str, Any] = {"dtype": "float32", "shape": [len(col_names)]}
        if names_in == "features":
            ft["names"] = col_names
        elif names_in == "features_motors":
            ft["names"] = {"motors": col_names}
        else:
            ft["names"] = None
        fd = _descriptions(pos, fd_style, names_in, {sf for f, sf in drop_subfields if f == fname})
        if fd_place == "feature":
            ft["field_descriptions"] = fd
        else:
            top_fd[fname] = fd
        features[fname] = ft
    fixture_eps = []
    for ep in episodes:
        arrays = {}
        for fname, (kind, pos) in layouts.items():
            raw = _g2_raw(ep, kind)
            width = sum(len(v) for v in pos.values())
            arr = np.zeros((ep.n_frames, width), np.float32)
            for sf, idx in pos.items():
                arr[:, idx] = raw[sf]
            arrays[fname] = arr
        fixture_eps.append(FixtureEpisode(ep.index, arrays, ep.task, ep.corrupt_video, dict(ep.video_extra_frames)))
    tree = root / (f".{name}.tree" if pack else name)
    write_v21_dataset(
        tree,
        features=features,
        episodes=fixture_eps,
        cameras=cameras,
        fps=G2_FPS,
        robot_type=G2_ROBOT_TYPE,
        video_size=video_size,
        codec=codec,
        info_extra={"field_descriptions": top_fd} if top_fd else None,
    )
    if not pack:
        return tree
    out = pack_tar_gz(tree, root / f"{name}.tar.gz", arcname=name)
    shutil.rmtree(tree)
    return out


def g2_expected_rgb(cameras: Sequence[str], key: str, episode: int, frame: int) -> tuple[int, int, int]:
    return default_color(key, cameras, episode, frame)
