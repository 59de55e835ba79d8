"""Generator of raw AgiBot World Beta trees (SPEC section 4), used by the tests and by `--demo`.

It writes exactly the on-disk layout of the real release, including its known quirks, so the
converter is exercised on the format and not on a simplification of it:

    task_info/task_<task_id>.json                              JSON list, one object per episode
    observations/<task_id>/<episode_id>/videos/<camera>.mp4    AV1 (libsvtav1), 30 fps
    observations/<task_id>/<episode_id>/depth/head_depth_<frame:06d>.png   uint16, millimetres
    proprio_stats/<task_id>/<episode_id>/proprio_stats.h5      datasets at the file root
    parameters/<task_id>/<episode_id>/parameters/camera/<camera>_{intrinsic,extrinsic}_params.json

Signals are deterministic functions of (episode_id, frame) so tests can compute the expected
slot values (`truth(...)`) and the expected pixel colours (`expected_rgb(...)`, `expected_depth_mm(...)`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import cv2
import h5py
import numpy as np

from converters.lerobot_fixtures import write_mp4
from rhinovla_data.media import quiet_media_logs

FPS = 30
COLOR_CAMERAS = ("head_color", "hand_left_color", "hand_right_color")
FISHEYE_CAMERAS = (
    "head_center_fisheye_color",
    "head_left_fisheye_color",
    "head_right_fisheye_color",
    "back_left_fisheye_color",
    "back_right_fisheye_color",
)
GRIPPER_MM = 120.0  # full stroke of the G1 gripper position signal in recordings


@dataclass(frozen=True)
class RawEpisode:
    """One raw episode to generate. Defaults give a clean gripper episode; flags add quirks."""

    episode_id: int
    task_id: int = 327
    n_frames: int = 24
    height: int = 480
    width: int = 640
    effector: Literal["gripper", "gripper_split", "dexhand"] = "gripper"
    gripper_state: Literal["same_as_action", "inverted"] = "same_as_action"
    sparse_actions: bool = False  # action/<part>/position only at action/<part>/index frames
    empty_end_index: bool = True  # action/end/index is an empty (0,) dataset, as in real files
    empty_datasets: tuple[str, ...] = ()  # keys written as (0,) datasets
    drop_keys: tuple[str, ...] = ()  # HDF5 keys left out
    action_extra_rows: int = 0  # action/joint/position longer than the state (a real quirk)
    video_extra_frames: dict[str, int] = field(default_factory=dict)  # camera -> frames added (or removed if < 0)
    corrupt_video: str | None = None  # camera whose mp4 is truncated mid-file
    depth: bool = True
    fisheye: bool = False
    in_task_info: bool = True
    task_name: str = "Pick up the snack and put it in the basket"
    init_scene_text: str = "The robot stands in front of a supermarket shelf."
    subtasks: tuple[tuple[int, int, str, str], ...] | None = None  # (start, end_exclusive, text, skill)


def small_episode(episode_id: int, **quirks) -> RawEpisode:
    """A test-sized episode (12 frames of 48x64 video); keyword arguments set quirks."""
    return RawEpisode(episode_id=episode_id, **{"n_frames": 12, "height": 48, "width": 64, **quirks})


# -- ground truth -------------------------------------------------------------------------


def _t(n: int) -> np.ndarray:
    return np.arange(n, dtype=np.float64) / FPS


def truth(ep: RawEpisode) -> dict[str, np.ndarray]:
    """The physical signals of an episode at full rate, in SI / slot units.

    joints (N, 14) rad; gripper_closed (N, 2) closed ratio; hand (N, 12) rad; head (N, 2) yaw, pitch
    rad; waist (N, 2) pitch rad, lift m; base_cmd (N, 2) vx m/s, yaw rate rad/s. Actions are the
    state one frame ahead (the next target), the last frame repeating.
    """
    n, phase = ep.n_frames, (ep.episode_id % 97) / 97.0
    t = _t(n)
    j = np.arange(14)
    joints = 0.8 * np.sin(2 * np.pi * (0.3 * t[:, None] + phase + j / 14.0)) + 0.05 * (j - 7)
    grip = 0.5 - 0.5 * np.cos(2 * np.pi * (0.4 * t[:, None] + phase + np.array([0.0, 0.25])))
    hand = 0.7 + 0.6 * np.sin(2 * np.pi * (0.25 * t[:, None] + phase + np.arange(12) / 12.0))
    head = np.stack([0.3 * np.sin(2 * np.pi * 0.2 * t + phase), 0.2 + 0.1 * np.cos(2 * np.pi * 0.2 * t)], axis=1)
    waist = np.stack([0.1 + 0.05 * np.sin(2 * np.pi * 0.1 * t), 0.25 + 0.02 * np.cos(2 * np.pi * 0.1 * t)], axis=1)
    base = np.stack([0.2 * np.sin(2 * np.pi * 0.1 * t), 0.1 * np.cos(2 * np.pi * 0.15 * t)], axis=1)
    ahead = lambda x: np.concatenate([x[1:], x[-1:]], axis=0)  # noqa: E731
    return {
        "joints": joints,
        "gripper_closed": grip,
        "hand": hand,
        "head": head,
        "waist": waist,
        "base_cmd": base,
        "action_joints": ahead(joints),
        "action_gripper": ahead(grip),
        "action_hand": ahead(hand),
        "action_head": ahead(head),
        "action_waist": ahead(waist),
    }


def sparse_index(n: int) -> np.ndarray:
    """Frames at which commands were sent in a sparse-action episode: every 3rd frame from frame 2."""
    return np.arange(2, n, 3)


def expected_rgb(ep: RawEpisode | int, camera: str, frame: int) -> tuple[int, int, int]:
    """Colour of every pixel of a generated colour frame (the frames are uniform)."""
    eid = ep.episode_id if isinstance(ep, RawEpisode) else ep
    cams = COLOR_CAMERAS + FISHEYE_CAMERAS
    return (30 + (40 * cams.index(camera)) % 200, 30 + (7 * frame) % 190, 60 + (13 * eid) % 150)


def expected_depth_mm(ep: RawEpisode | int, frame: int) -> int:
    eid = ep.episode_id if isinstance(ep, RawEpisode) else ep
    return 600 + 15 * frame + (eid % 7) * 100


# -- writers ------------------------------------------------------------------------------


def _write_mp4(path: Path, frames_rgb: list[tuple[int, int, int]], height: int, width: int) -> None:
    """AV1 (libsvtav1), as the real release's camera files."""
    write_mp4(path, frames_rgb, height, width, FPS, codec="libsvtav1")


def _h5_put(f: h5py.File, key: str, value: np.ndarray, ep: RawEpisode) -> None:
    if key in ep.drop_keys:
        return
    if key in ep.empty_datasets:
        value = np.zeros((0,), dtype=np.float64)
    f.create_dataset(key, data=value)


def _write_proprio(path: Path, ep: RawEpisode) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    n, tr = ep.n_frames, truth(ep)
    with h5py.File(path, "w") as f:
        _h5_put(f, "timestamp", (1_700_000_000_000_000_000 + np.arange(n) * (10**9 // FPS)).astype(np.int64), ep)
        _h5_put(f, "state/joint/position", tr["joints"], ep)
        if ep.effector == "dexhand":
            _h5_put(f, "state/effector/position", tr["hand"], ep)
        else:
            closed = tr["gripper_closed"]
            mm = GRIPPER_MM * (closed if ep.gripper_state == "same_as_action" else 1.0 - closed)
            if ep.effector == "gripper":
                _h5_put(f, "state/effector/position", mm, ep)
            else:
                _h5_put(f, "state/left_effector/position", mm[:, :1], ep)
                _h5_put(f, "state/right_effector/position", mm[:, 1:], ep)
        _h5_put(f, "state/head/position", tr["head"], ep)
        _h5_put(f, "state/waist/position", tr["waist"], ep)
        _h5_put(f, "state/end/position", np.zeros((n, 2, 3)) + 0.4, ep)
        _h5_put(f, "state/end/orientation", np.tile([0.0, 0.0, 0.0, 1.0], (n, 2, 1)), ep)
        _h5_put(f, "state/robot/position", np.zeros((n, 3)), ep)
        _h5_put(f, "state/robot/orientation", np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)), ep)

        def action(part: str, values: np.ndarray) -> None:
            if ep.sparse_actions:
                idx = sparse_index(n)
                _h5_put(f, f"action/{part}/position" if part != "robot" else "action/robot/velocity", values[idx], ep)
                _h5_put(f, f"action/{part}/index", idx.astype(np.int64), ep)
            else:
                _h5_put(f, f"action/{part}/position" if part != "robot" else "action/robot/velocity", values, ep)
                _h5_put(f, f"action/{part}/index", np.arange(n, dtype=np.int64), ep)

        joints = tr["action_joints"]
        if ep.action_extra_rows:
            joints = np.concatenate([joints, np.repeat(joints[-1:], ep.action_extra_rows, axis=0)])
            _h5_put(f, "action/joint/position", joints, ep)
            _h5_put(f, "action/joint/index", np.arange(len(joints), dtype=np.int64), ep)
        else:
            action("joint", joints)
        if ep.effector == "dexhand":
            action("effector", tr["action_hand"])
        elif ep.effector == "gripper":
            action("effector", tr["action_gripper"])
        else:
            action("left_effector", tr["action_gripper"][:, :1])
            action("right_effector", tr["action_gripper"][:, 1:])
        action("head", tr["action_head"])
        action("waist", tr["action_waist"])
        action("robot", tr["base_cmd"])
        _h5_put(f, "action/end/position", np.zeros((n, 2, 3)) + 0.4, ep)
        _h5_put(f, "action/end/orientation", np.tile([0.0, 0.0, 0.0, 1.0], (n, 2, 1)), ep)
        if ep.empty_end_index:
            f.create_dataset("action/end/index", data=np.zeros((0,), dtype=np.int64))
        else:
            _h5_put(f, "action/end/index", np.arange(n, dtype=np.int64), ep)


def _default_subtasks(ep: RawEpisode) -> tuple[tuple[int, int, str, str], ...]:
    mid = ep.n_frames // 2
    return ((0, mid, "Grasp the snack on the shelf", "Pick"), (mid, ep.n_frames, "Place the snack into the basket", "Place"))


def write_episode(root: Path, ep: RawEpisode) -> None:
    """Write one episode's observations, proprio and parameters (not its task_info entry)."""
    obs = root / "observations" / str(ep.task_id) / str(ep.episode_id)
    cams = COLOR_CAMERAS + (FISHEYE_CAMERAS if ep.fisheye else ())
    for cam in cams:
        n = ep.n_frames + ep.video_extra_frames.get(cam, 0)
        path = obs / "videos" / f"{cam}.mp4"
        _write_mp4(path, [expected_rgb(ep, cam, i) for i in range(n)], ep.height, ep.width)
        if ep.corrupt_video == cam:
            data = path.read_bytes()
            path.write_bytes(data[: len(data) * 2 // 5])
    if ep.depth:
        (obs / "depth").mkdir(parents=True, exist_ok=True)
        for i in range(ep.n_frames):
            img = np.full((ep.height, ep.width), expected_depth_mm(ep, i), np.uint16)
            cv2.imwrite(str(obs / "depth" / f"head_depth_{i:06d}.png"), img)
    _write_proprio(root / "proprio_stats" / str(ep.task_id) / str(ep.episode_id) / "proprio_stats.h5", ep)
    cam_dir = root / "parameters" / str(ep.task_id) / str(ep.episode_id) / "parameters" / "camera"
    cam_dir.mkdir(parents=True, exist_ok=True)
    for cam in ("head", "hand_left", "hand_right"):
        fx = 0.95 * ep.width
        (cam_dir / f"{cam}_intrinsic_params.json").write_text(
            json.dumps({"intrinsic": {"fx": fx, "fy": fx, "ppx": ep.width / 2, "ppy": ep.height / 2}})
        )
        (cam_dir / f"{cam}_extrinsic_params_aligned.json").write_text(
            json.dumps({"extrinsic": {"rotation_matrix": np.eye(3).tolist(), "translation_vector": [0.0, 0.0, 0.0]}})
        )


def write_raw_tree(root: str | Path, episodes: list[RawEpisode]) -> Path:
    """Write a raw AgiBot World Beta tree with these episodes; returns the root."""
    quiet_media_logs()
    root = Path(root)
    by_task: dict[int, list[dict]] = {}
    for ep in episodes:
        write_episode(root, ep)
        entries = by_task.setdefault(ep.task_id, [])
        if ep.in_task_info:
            subtasks = ep.subtasks if ep.subtasks is not None else _default_subtasks(ep)
            entries.append(
                {
                    "episode_id": ep.episode_id,
                    "task_id": ep.task_id,
                    "task_name": ep.task_name,
                    "init_scene_text": ep.init_scene_text,
                    "label_info": {
                        "action_config": [
                            {"start_frame": s, "end_frame": e, "action_text": text, "skill": skill}
                            for s, e, text, skill in subtasks
                        ]
                    },
                }
            )
    (root / "task_info").mkdir(parents=True, exist_ok=True)
    for task_id, entries in by_task.items():
        (root / "task_info" / f"task_{task_id}.json").write_text(json.dumps(entries, indent=1))
    return root


def demo_episodes(robot: str = "agibot_g1") -> list[RawEpisode]:
    """The built-in demo: a few clean episodes plus each quirk the converter must survive."""
    eff = "dexhand" if robot == "agibot_g1_dexhand" else "gripper"
    base = dict(n_frames=45, height=240, width=320, effector=eff)
    eps = [
        RawEpisode(episode_id=648642, **base),
        RawEpisode(episode_id=648643, sparse_actions=True, **base),
        RawEpisode(episode_id=648644, empty_datasets=("action/head/position", "action/head/index"), **base),
        RawEpisode(episode_id=648645, task_id=351, task_name="Fold the towel", init_scene_text="A towel lies on the table.", **base),
    ]
    if eff == "gripper":
        eps.append(RawEpisode(episode_id=648646, **{**base, "effector": "gripper_split"}))
    eps.append(RawEpisode(episode_id=648647, corrupt_video="hand_left_color", **base))  # quarantined
    return eps
