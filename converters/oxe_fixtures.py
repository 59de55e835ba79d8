"""Generator of Open X-Embodiment RLDS shards (and LeRobot ports) with each dataset's key layout.

    root = write_rlds(tmp / "toto", "toto", [OxeEpisode(seed=1), OxeEpisode(seed=2)])
    # -> tmp/toto/1.0.0/{features.json, dataset_info.json, toto-train.tfrecord-00000-of-00001}
    t = truth("toto", OxeEpisode(seed=1))        # the raw per-step values written, and the
                                                 # gripper closed ratios they stand for

Shards are real TFRecord files (rhinovla_data.tfrecord.encode_example / write_tfrecord, valid
CRCs) holding one tf.train.Example per episode with the TFDS flattening (`steps/observation/
state` = all T steps back to back, `steps/is_first`, `episode_metadata/...`), next to a TFDS
`features.json` describing them. Images are real JPEG (or PNG) bytes of a colour gradient
whose base colour encodes (camera, episode seed, frame), so tests can check decoding.

`LAYOUTS` holds each dataset's step keys, shapes and gripper conventions as used by the public
OXE loaders (Octo / OpenVLA); each `schemas/robots/oxe_<name>.yaml` says how far that layout
is verified. Only the bridge layout is checked against a real features.json (the shipped debug
shard). Knobs for bad input: `OxeEpisode.corrupt_frame` (a camera frame that is not an image),
`blank_camera` (all-black placeholder frames), `task_from_step` (the instruction is empty before
that step), `no_task`; `corrupt_record(shard, k)` breaks record k's data CRC, `truncate_shard`
cuts a shard mid-record.

`write_lerobot_port(root, name, episodes)` writes the same values as a LeRobot v2.1 dataset
with hub-port naming (`observation.<key>`, `action`, `observation.images.<camera>`), through
converters.lerobot_fixtures.write_v21_dataset.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from rhinovla_data.tfrecord import encode_example, iter_records, write_tfrecord

IMAGE_SIZE = (24, 32)  # H, W of generated camera frames


@dataclass(frozen=True)
class Feature:
    kind: str  # "tensor" | "image" | "text"
    shape: tuple[int, ...] = ()
    dtype: str = "float32"
    fmt: str = "jpeg"


def _t(*shape: int, dtype: str = "float32") -> Feature:
    return Feature("tensor", tuple(shape), dtype)


IMG = Feature("image", (*IMAGE_SIZE, 3), "uint8", "jpeg")
PNG = Feature("image", (*IMAGE_SIZE, 3), "uint8", "png")
TEXT = Feature("text")
BOOL = _t(dtype="bool")
SCALAR = _t()

COMMON = {"is_first": BOOL, "is_last": BOOL, "is_terminal": BOOL, "reward": SCALAR, "discount": SCALAR}
# Gripper conventions of generated raw columns, from the gripper closed ratio g in [0, 1]:
#   open_ratio: 1 - g          closed_ratio: g
#   pm1_closed: +1 closed / -1 open (binary)      binary_open: 1 open / 0 closed
#   binary_closed: 1 closed / 0 open              bool_open: True = open
GRIPPER_KINDS = ("open_ratio", "closed_ratio", "pm1_closed", "binary_open", "binary_closed", "bool_open")


@dataclass(frozen=True)
class Layout:
    name: str
    tfds_name: str
    steps: dict[str, Feature]  # key relative to steps/ -> feature
    grippers: dict[tuple[str, int], str]  # (step key, column) -> convention (GRIPPER_KINDS)
    task_key: str = "language_instruction"

    @property
    def cameras(self) -> list[str]:
        return [k for k, f in self.steps.items() if f.kind == "image"]


def _layout(name: str, tfds_name: str, steps: dict[str, Feature], grippers=None, task_key: str = "language_instruction") -> Layout:
    all_steps = {**COMMON, **steps, task_key: TEXT}
    return Layout(name, tfds_name, all_steps, dict(grippers or {}), task_key)


_OXE_ACTION = {"action/world_vector": _t(3), "action/rotation_delta": _t(3), "action/terminate_episode": SCALAR}
LAYOUTS: dict[str, Layout] = {
    lay.name: lay
    for lay in (
        _layout(
            "toto", "toto",
            {"observation/state": _t(7), "observation/image": IMG, **_OXE_ACTION, "action/open_gripper": BOOL},
            {("action/open_gripper", 0): "bool_open"},
            task_key="observation/natural_language_instruction",
        ),
        _layout(
            "berkeley_autolab_ur5", "berkeley_autolab_ur5",
            {"observation/robot_state": _t(15), "observation/image": IMG, "observation/hand_image": IMG,
             **_OXE_ACTION, "action/gripper_closedness_action": SCALAR},
            task_key="observation/natural_language_instruction",
        ),
        *(
            _layout(
                n, t,
                {"observation/state": _t(24), "observation/image": IMG, "observation/wrist_image": IMG, "action": _t(7)},
                {("action", 6): "pm1_closed"},
            )
            for n, t in (("austin_buds", "austin_buds_dataset_converted_externally_to_rlds"), ("utaustin_mutex", "utaustin_mutex"))
        ),
        _layout(
            "iamlab_cmu_pickup_insert", "iamlab_cmu_pickup_insert_converted_externally_to_rlds",
            {"observation/state": _t(20), "observation/image": IMG, "observation/wrist_image": IMG, "action": _t(8)},
            {("action", 7): "binary_open"},
        ),
        _layout(
            "kaist_nonprehensile", "kaist_nonprehensile_converted_externally_to_rlds",
            {"observation/state": _t(21), "observation/image": IMG, "action": _t(20)},
        ),
        _layout(
            "stanford_hydra", "stanford_hydra_dataset_converted_externally_to_rlds",
            {"observation/state": _t(27), "observation/image": IMG, "observation/wrist_image": IMG, "action": _t(7)},
            {("action", 6): "binary_closed"},
        ),
        _layout(
            "berkeley_fanuc", "berkeley_fanuc_manipulation",
            {"observation/state": _t(13), "observation/end_effector_state": _t(7), "observation/image": IMG,
             "observation/wrist_image": IMG, "action": _t(6)},
        ),
        _layout(
            "viola", "viola",
            {"observation/joint_states": _t(7), "observation/gripper_states": _t(2), "observation/ee_states": _t(16),
             "observation/agentview_rgb": IMG, "observation/eye_in_hand_rgb": IMG, **_OXE_ACTION,
             "action/gripper_closedness_action": SCALAR},
            {("action/gripper_closedness_action", 0): "pm1_closed"},
            task_key="observation/natural_language_instruction",
        ),
        _layout(
            "berkeley_rpt", "berkeley_rpt_converted_externally_to_rlds",
            {"observation/joint_pos": _t(7), "observation/gripper": _t(1), "observation/hand_image": PNG, "action": _t(8)},
        ),
        _layout(
            "fmb", "fmb",
            {"observation/joint_pos": _t(7), "observation/joint_vel": _t(7), "observation/eef_pose": _t(7),
             "observation/state_gripper_pose": SCALAR, "observation/image_side_1": IMG, "observation/image_side_2": IMG,
             "observation/image_wrist_1": IMG, "action": _t(7)},
        ),
        _layout(
            "droid", "droid",
            {"observation/joint_position": _t(7), "observation/gripper_position": _t(1), "observation/cartesian_position": _t(6),
             "observation/exterior_image_1_left": IMG, "observation/exterior_image_2_left": IMG,
             "observation/wrist_image_left": IMG, "action": _t(7), "action_dict/joint_position": _t(7),
             "action_dict/gripper_position": _t(1), "action_dict/joint_velocity": _t(7),
             "language_instruction_2": TEXT, "language_instruction_3": TEXT},
            {("observation/gripper_position", 0): "closed_ratio", ("action_dict/gripper_position", 0): "closed_ratio",
             ("action", 6): "closed_ratio"},
        ),
        _layout(
            "jaco_play", "jaco_play",
            {"observation/joint_pos": _t(8), "observation/end_effector_cartesian_pos": _t(7), "observation/image": IMG,
             "observation/image_wrist": IMG, "action/world_vector": _t(3), "action/gripper_closedness_action": _t(1),
             "action/terminate_episode": _t(3, dtype="int32")},
            task_key="observation/natural_language_instruction",
        ),
        _layout(
            "roboset", "roboset",
            {"observation/state": _t(8), "observation/image_left": IMG, "observation/image_right": IMG,
             "observation/image_top": IMG, "observation/image_wrist": IMG, "action": _t(8)},
            {("action", 7): "pm1_closed"},
        ),
        _layout(
            "bridge", "bridge_dataset",
            {"observation/state": _t(7), "observation/image_0": IMG, "observation/image_1": IMG,
             "observation/image_2": IMG, "observation/image_3": IMG, "action": _t(7), "language_embedding": _t(512)},
            {("observation/state", 6): "open_ratio", ("action", 6): "open_ratio"},
        ),
    )
}


@dataclass(frozen=True)
class OxeEpisode:
    seed: int = 0
    n_steps: int = 6
    task: str = "put the carrot on the plate"
    task_from_step: int = 0  # steps before this one carry an empty instruction
    no_task: bool = False
    corrupt_frame: tuple[str, int] | None = None  # (camera key, step) whose bytes are not an image
    blank_camera: str | None = None  # camera key whose frames are all black placeholders


def demo_episodes(name: str) -> list[OxeEpisode]:
    return [
        OxeEpisode(seed=1, n_steps=8, task="put the carrot on the plate"),
        OxeEpisode(seed=2, n_steps=10, task="flip the pot upright", task_from_step=2),
        OxeEpisode(seed=3, n_steps=6, corrupt_frame=(LAYOUTS[name].cameras[0], 3)),
    ]


# -- values ---------------------------------------------------------------------------------


def gripper_closed(ep: OxeEpisode) -> np.ndarray:
    """The physical gripper closed ratio (T,): open, closing over the middle third, closed."""
    n = ep.n_steps
    t = np.arange(n) / max(n - 1, 1)
    return np.clip((t - 0.33) * 3.0, 0.0, 1.0)


def gripper_raw(kind: str, g: np.ndarray) -> np.ndarray:
    """Raw values of convention `kind` for closed ratios g."""
    gb = (g > 0.5).astype(np.float64)
    return {
        "open_ratio": 1.0 - g,
        "closed_ratio": g,
        "pm1_closed": 2.0 * gb - 1.0,
        "binary_open": 1.0 - gb,
        "binary_closed": gb,
        "bool_open": 1.0 - gb,
    }[kind]


def gripper_truth(kind: str, g: np.ndarray) -> np.ndarray:
    """The closed ratio a converter should recover from `gripper_raw(kind, g)`."""
    return g if kind in ("open_ratio", "closed_ratio") else (g > 0.5).astype(np.float64)


def _tensor(key: str, feat: Feature, ep: OxeEpisode) -> np.ndarray:
    n = ep.n_steps
    k = int(np.prod(feat.shape)) if feat.shape else 1
    salt = sum(map(ord, key)) % 97
    t = np.arange(n)[:, None]
    j = np.arange(k)[None, :]
    v = 0.8 * np.sin(0.35 * t + 0.9 * j + 0.37 * ep.seed + 0.11 * salt)
    if feat.dtype == "bool":
        v = (v > 0).astype(np.float64)
    elif feat.dtype.startswith("int"):
        v = np.round(v * 3)
    return v.reshape(n, *feat.shape) if feat.shape else v.reshape(n)


def step_values(name: str, ep: OxeEpisode) -> dict[str, np.ndarray]:
    """Every numeric step key's (T, *shape) values as written (float64; bools as 0/1)."""
    lay = LAYOUTS[name]
    g = gripper_closed(ep)
    out: dict[str, np.ndarray] = {}
    for key, feat in lay.steps.items():
        if feat.kind != "tensor" or key in COMMON:
            continue
        v = _tensor(key, feat, ep).astype(np.float64)
        for (gkey, col), kind in lay.grippers.items():
            if gkey == key:
                if v.ndim == 1:
                    v = gripper_raw(kind, g)
                else:
                    v[:, col] = gripper_raw(kind, g)
        out[key] = v.astype(np.float32).astype(np.float64)
    return out


def truth(name: str, ep: OxeEpisode) -> dict[str, object]:
    """{"values": step_values, "gripper": {(key, col): closed ratio (T,)}, "task": expected task text}."""
    lay = LAYOUTS[name]
    g = gripper_closed(ep)
    return {
        "values": step_values(name, ep),
        "gripper": {kc: gripper_truth(kind, g) for kc, kind in lay.grippers.items()},
        "task": "" if ep.no_task else ep.task,
    }


def frame_color(camera_index: int, seed: int, step: int) -> tuple[int, int, int]:
    """Base RGB colour of a generated frame (the top-left pixel; the gradient adds to it)."""
    return (40 + 50 * camera_index % 160, 30 + (11 * step + 5 * seed) % 150, 90 + 17 * seed % 100)


def frame_rgb(camera_index: int, seed: int, step: int) -> np.ndarray:
    h, w = IMAGE_SIZE
    r, g, b = frame_color(camera_index, seed, step)
    img = np.empty((h, w, 3), dtype=np.uint8)
    img[..., 0] = r + np.arange(w)[None, :] * 2
    img[..., 1] = g + np.arange(h)[:, None] * 2
    img[..., 2] = b
    return img


def encode_rgb(img: np.ndarray, fmt: str = "jpeg") -> bytes:
    ok, buf = cv2.imencode(".png" if fmt == "png" else ".jpg", cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 95] if fmt != "png" else [])
    assert ok
    return buf.tobytes()


def _example(lay: Layout, ep: OxeEpisode, index: int) -> bytes:
    n = ep.n_steps
    feats: dict[str, object] = {}
    for key, feat in lay.steps.items():
        full = f"steps/{key}"
        if key == "is_first":
            feats[full] = np.arange(n) == 0
        elif key in ("is_last", "is_terminal"):
            feats[full] = np.arange(n) == n - 1
        elif key == "reward":
            feats[full] = (np.arange(n) == n - 1).astype(np.float32)
        elif key == "discount":
            feats[full] = np.ones(n, dtype=np.float32)
    values = step_values(lay.name, ep)
    for key, v in values.items():
        feat = lay.steps[key]
        feats[f"steps/{key}"] = v.astype(np.int64) if feat.dtype in ("bool",) or feat.dtype.startswith("int") else v.astype(np.float32)
    for ci, cam in enumerate(lay.cameras):
        fmt = lay.steps[cam].fmt
        frames = []
        for i in range(n):
            if ep.blank_camera == cam:
                frames.append(encode_rgb(np.zeros((*IMAGE_SIZE, 3), np.uint8), fmt))
            elif ep.corrupt_frame == (cam, i):
                frames.append(b"\xff\xd8\xff\xe0 this is not a JPEG")
            else:
                frames.append(encode_rgb(frame_rgb(ci, ep.seed, i), fmt))
        feats[f"steps/{cam}"] = frames
    for key, feat in lay.steps.items():
        if feat.kind == "text":
            if key == lay.task_key and not ep.no_task:
                feats[f"steps/{key}"] = ["" if i < ep.task_from_step else ep.task for i in range(n)]
            else:
                feats[f"steps/{key}"] = [""] * n
    feats["episode_metadata/file_path"] = f"/data/{lay.name}/episode_{index}.npy"
    feats["episode_metadata/episode_id"] = index
    return encode_example(feats)


# -- TFDS features.json ---------------------------------------------------------------------


def _feature_json(feat: Feature) -> dict:
    if feat.kind == "image":
        return {
            "pythonClassName": "tensorflow_datasets.core.features.image_feature.Image",
            "image": {"shape": {"dimensions": [str(d) for d in feat.shape]}, "dtype": "uint8", "encodingFormat": feat.fmt},
        }
    if feat.kind == "text":
        return {"pythonClassName": "tensorflow_datasets.core.features.text_feature.Text", "text": {}}
    cls = "scalar.Scalar" if not feat.shape else "tensor_feature.Tensor"
    return {
        "pythonClassName": f"tensorflow_datasets.core.features.{cls}",
        "tensor": {"shape": ({"dimensions": [str(d) for d in feat.shape]} if feat.shape else {}), "dtype": feat.dtype, "encoding": "none"},
    }


def _nest(flat: dict[str, dict]) -> dict:
    tree: dict = {}
    for key, spec in flat.items():
        parts = key.split("/")
        node = tree
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = spec

    def wrap(node: dict) -> dict:
        feats = {k: (wrap(v) if "pythonClassName" not in v else v) for k, v in node.items()}
        return {"pythonClassName": "tensorflow_datasets.core.features.features_dict.FeaturesDict", "featuresDict": {"features": feats}}

    return wrap(tree)


def features_json(name: str) -> dict:
    lay = LAYOUTS[name]
    steps = _nest({k: _feature_json(f) for k, f in lay.steps.items()})
    meta = _nest({"file_path": _feature_json(TEXT), "episode_id": _feature_json(_t(dtype="int32"))})
    return {
        "pythonClassName": "tensorflow_datasets.core.features.features_dict.FeaturesDict",
        "featuresDict": {
            "features": {
                "steps": {
                    "pythonClassName": "tensorflow_datasets.core.features.dataset_feature.Dataset",
                    "sequence": {"feature": steps, "length": "-1"},
                },
                "episode_metadata": meta,
            }
        },
    }


def write_rlds(
    root: str | Path,
    name: str,
    episodes: list[OxeEpisode],
    *,
    shards: int = 1,
    split: str = "train",
    version: str = "1.0.0",
) -> Path:
    """Write a TFDS version directory `root/<version>` with `episodes` spread over `shards` shards."""
    lay = LAYOUTS[name]
    vdir = Path(root) / version
    vdir.mkdir(parents=True, exist_ok=True)
    (vdir / "features.json").write_text(json.dumps(features_json(name), indent=2))
    per = [list(range(i, len(episodes), shards)) for i in range(shards)]
    per = [sorted(p) for p in per]
    lengths = []
    for s, idx in enumerate(per):
        path = vdir / f"{lay.tfds_name}-{split}.tfrecord-{s:05d}-of-{shards:05d}"
        lengths.append(write_tfrecord(path, (_example(lay, episodes[i], i) for i in idx)))
    info = {"name": lay.tfds_name, "version": version, "fileFormat": "tfrecord",
            "splits": [{"name": split, "shardLengths": [str(n) for n in lengths],
                        "filepathTemplate": "{DATASET}-{SPLIT}.{FILEFORMAT}-{SHARD_X_OF_Y}"}]}
    (vdir / "dataset_info.json").write_text(json.dumps(info, indent=2))
    return vdir


def shard_episodes(episodes: list[OxeEpisode], shards: int) -> list[list[int]]:
    """Which episode indices `write_rlds` put in each shard (in record order)."""
    return [list(range(i, len(episodes), shards)) for i in range(shards)]


def record_offsets(shard: str | Path) -> list[int]:
    offsets, pos = [], 0
    for rec in iter_records(shard):
        offsets.append(pos)
        pos += len(rec) + 16
    return offsets


def corrupt_record(shard: str | Path, record: int) -> None:
    """Flip one data byte of record `record`: its data CRC no longer matches (framing intact)."""
    off = record_offsets(shard)[record]
    data = bytearray(Path(shard).read_bytes())
    data[off + 12 + 5] ^= 0xFF
    Path(shard).write_bytes(bytes(data))


def truncate_shard(shard: str | Path, record: int) -> None:
    """Cut the shard in the middle of record `record`."""
    off = record_offsets(shard)[record]
    data = Path(shard).read_bytes()
    Path(shard).write_bytes(data[: off + 20])


# -- LeRobot ports ----------------------------------------------------------------------------


def lerobot_key(step_key: str) -> str:
    if step_key.startswith("observation/"):
        return "observation." + step_key[len("observation/"):].replace("/", ".")
    return step_key.replace("/", ".")


def write_lerobot_port(root: str | Path, name: str, episodes: list[OxeEpisode], fps: int = 10) -> Path:
    """The same episodes as a LeRobot v2.1 dataset with hub-port naming (observation.<key>, action,
    observation.images.<camera>); frames are uniform colours (converters.lerobot_fixtures)."""
    from converters.lerobot_fixtures import FixtureEpisode, write_v21_dataset

    lay = LAYOUTS[name]
    features, arrays_per_ep = {}, []
    for i, ep in enumerate(episodes):
        vals = step_values(name, ep)
        arrays = {}
        for key, v in vals.items():
            if key == "language_embedding":
                continue
            arrays[lerobot_key(key)] = v.reshape(ep.n_steps, -1)
        arrays_per_ep.append(FixtureEpisode(i, arrays, ep.task))
    for key, v in arrays_per_ep[0].arrays.items():
        features[key] = {"dtype": "float32", "shape": [v.shape[1]], "names": None}
    cameras = ["observation.images." + c.rsplit("/", 1)[-1] for c in lay.cameras]
    return write_v21_dataset(root, features=features, episodes=arrays_per_ep, cameras=cameras, fps=fps, robot_type=name)
