"""The training sample of a mixture (SPEC section 5), and a collate that pads views.

    mix = load_mixture("configs/mix.yaml", builder=...)
    ds = MixtureDataset(mix)                       # flat index = sampler index
    loader = DataLoader(ds, batch_size=32, sampler=MixtureSampler(mix.sizes, mix.alpha, ...),
                        num_workers=2, collate_fn=collate)

One sample (dataset i, frame t of episode e; H = horizon, S = image_size, V = len(mix.views)):
    state        (72,) float32      normalized; masked slots exactly 0
    state_mask   (72,) bool
    actions      (H, 72) float32    normalized actions of frames t .. t+H-1 (clamped to the
                                    episode's last frame past its end); masked slots exactly 0
    action_pad   (H,) bool          step past the episode end
    loss_mask    (H, 72) bool       action_mask of that step AND not padded
    loss_weight  (H, 72) float32    w(h, d) = group weight of slot d where loss_mask, else 0
    images       {feature key: (C, S, S)}   rgb uint8 (3, S, S); depth float32 mm (1, S, S)
    view_mask    (V,) bool          which of mix.views this sample has
    view_tags    [(role, modality)] of the present views, in mix.views order
    prompt       str                view_registry().render_prompt(task, view_tags)
    instance_id  int64, dataset int64, index int64 (frame row in its dataset), task str

Reading is done without LeRobotDataset on the hot path: the parquet vector columns are read
once into numpy (shared by fork with DataLoader workers), chunks are numpy slices, and frames
are decoded with PyAV from containers kept open per worker, seeking exactly as lerobot's PyAV
decoder does (same seek, same nearest-timestamp choice, same rgb24 conversion), so the content
is identical to `LeRobotDataset(..., delta_timestamps=...)`: `sample_from_lerobot_item` turns
a LeRobotDataset item into the same sample and the tests and bench assert equality.
"""

from __future__ import annotations

import gc
import os
import weakref
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import av
import numpy as np
import torch
from torch.utils.data import Dataset

from rhinovla_data.contract.columns import VECTORS
from rhinovla_data.contract.errors import RhinoVLAError
from rhinovla_data.contract.files import read_vector_columns
from rhinovla_data.contract.norm_stats import KINDS, StatsError
from rhinovla_data.contract.schema import slot_space, view_registry
from rhinovla_data.contract.sidecar import SIDECAR
from rhinovla_data.contract.tolerance import TOLERANCE_S  # lerobot's default `tolerance_s`
from rhinovla_data.train.images import resize
from rhinovla_data.train.mixture import MixDataset, Mixture, slot_weights
from rhinovla_data.train.normalize import Normalizer

VECTOR_COLUMNS = list(VECTORS)
SCALAR_COLUMNS = ["episode_index", "frame_index", "timestamp", "task_index", "index", "instance_id"]


# -- per-dataset tables ----------------------------------------------------------------------


@dataclass
class _Table:
    """Everything of one dataset the sample needs, as numpy (fork-shared with workers)."""

    mix: MixDataset
    state: np.ndarray  # (T, 72) float32
    state_mask: np.ndarray  # (T, 72) bool
    action: np.ndarray  # (T, 72) float32
    action_mask: np.ndarray  # (T, 72) bool
    episode: np.ndarray  # (T,) int64
    timestamp: np.ndarray  # (T,) float32
    task_index: np.ndarray  # (T,) int64
    ep_from: dict[int, int]  # episode -> first row
    ep_to: dict[int, int]  # episode -> row after the last
    video: dict[tuple[int, str], tuple[str, float]]  # (episode, key) -> (mp4 path, from_timestamp)
    depth: dict[str, Any]  # depth feature key -> lerobot DepthEncoderConfig
    tasks: dict[int, str]
    normalizer: Normalizer


class DatasetReadError(RhinoVLAError):
    """A file of a mixture dataset cannot be read (truncated parquet or mp4, ...): names the dataset, file, episode."""


READ_ERRORS = (OSError, ValueError, KeyError, IndexError, TypeError)  # pyarrow's ArrowInvalid is a ValueError, PyAV's errors OSError / ValueError


def _unreadable(d: MixDataset, err: BaseException) -> DatasetReadError:
    """The named error for a data or metadata file of `d` that failed to read, naming the file that fails."""
    import pyarrow.parquet as pq

    files = sorted((d.root / "data").glob("chunk-*/file-*.parquet")) + sorted((d.root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    for f in files:
        try:
            pq.read_table(f)
        except READ_ERRORS as why:
            return DatasetReadError(f"mixture dataset {d.name!r}: {f}: unreadable parquet ({why}) (rule: every file of a training "
                                    "dataset reads; rhinovla-validate names the damage, reconvert or restore the file)")
    return DatasetReadError(f"mixture dataset {d.name!r} ({d.root}): cannot be read ({type(err).__name__}: {err})")


def _load_table(d: MixDataset, mode: str) -> _Table:
    try:
        return _read_table(d, mode)
    except (StatsError, DatasetReadError):
        raise
    except READ_ERRORS as err:
        raise _unreadable(d, err) from err


def _read_table(d: MixDataset, mode: str) -> _Table:
    import pyarrow.parquet as pq
    from lerobot.configs.video import DepthEncoderConfig
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

    cols = read_vector_columns(d.root, VECTOR_COLUMNS)
    scal = {c: [] for c in SCALAR_COLUMNS}
    for f in sorted((d.root / "data").glob("chunk-*/file-*.parquet")):
        t = pq.read_table(f, columns=SCALAR_COLUMNS)
        for c in SCALAR_COLUMNS:
            scal[c].append(t.column(c).to_numpy())
    s = {c: np.concatenate(v) for c, v in scal.items()}
    n = len(s["index"])
    if n == 0:
        raise StatsError(f"{d.root}/data: 0 frames (rule: a mixture dataset must not be empty)")
    if not (s["index"] == np.arange(n)).all():
        raise StatsError(f"{d.root}/data: rows are not in `index` order 0..{n - 1} (rule: a LeRobot v3.0 dataset written in order)")
    sidecar_file = d.root / SIDECAR
    stats = d.norm_stats
    for kind, (_, mcol) in KINDS.items():
        have = cols[mcol].astype(bool).sum(axis=0).tolist()
        want = stats[kind]["count"]
        if have != want:
            bad = [i for i, (a, b) in enumerate(zip(have, want, strict=False)) if a != b] or ["length"]
            raise StatsError(
                f"{sidecar_file}: norm_stats.{d.instance_id}.{kind}.count disagrees with the data at slots {bad[:8]} "
                "(rule: stats must match the data; stale sidecar, recompute with rhinovla-stats)"
            )
    meta = LeRobotDatasetMetadata(f"rhinovla/{d.name}", root=d.root)
    ep_from, ep_to, video = {}, {}, {}
    for ep in meta.episodes:
        e = int(ep["episode_index"])
        ep_from[e], ep_to[e] = int(ep["dataset_from_index"]), int(ep["dataset_to_index"])
        for key in meta.video_keys:
            video[e, key] = (str(d.root / meta.get_video_file_path(e, key)), float(ep[f"videos/{key}/from_timestamp"]))
    depth = {k: DepthEncoderConfig.from_video_info(meta.features[k].get("info")) for k in meta.depth_keys if k in meta.video_keys}
    tasks = {int(row.task_index): str(name) for name, row in meta.tasks.iterrows()}
    return _Table(
        mix=d,
        state=cols["observation.state"].astype(np.float32),
        state_mask=cols["mask.state"].astype(bool),
        action=cols["action"].astype(np.float32),
        action_mask=cols["mask.action"].astype(bool),
        episode=s["episode_index"].astype(np.int64),
        timestamp=s["timestamp"].astype(np.float32),
        task_index=s["task_index"].astype(np.int64),
        ep_from=ep_from,
        ep_to=ep_to,
        video=video,
        depth=depth,
        tasks=tasks,
        normalizer=Normalizer.from_stats(stats, mode, where=f"{sidecar_file}: norm_stats.{d.instance_id}"),
    )


# -- frame decoding --------------------------------------------------------------------------


_READERS: weakref.WeakSet[FrameReader] = weakref.WeakSet()


def _before_fork() -> None:
    for r in list(_READERS):
        r.close()
    # Decoder contexts awaiting the cycle collector (ours, or lerobot's PyAV reads in this process)
    # hold dav1d threads; freed in a forked child they join threads that do not exist there and
    # hang forever. Free them here, in the process that owns the threads.
    gc.collect()


# A forked DataLoader worker must not inherit live decoders. Close ours and free every dead one
# just before a fork (the parent reopens on its next read; a few ms).
os.register_at_fork(before=_before_fork)


class FrameReader:
    """Decodes single frames by timestamp with PyAV, keeping up to `max_open` containers open.

    The choice of frame is lerobot's PyAV decoder's: seek to the keyframe at or before the
    timestamp (1-tick margin), decode forward to it, take the nearest decoded frame, and
    refuse if it is further than `tolerance_s`. Containers are per process: all are closed
    before a fork, so each DataLoader worker opens its own.
    """

    def __init__(self, max_open: int = 64, tolerance_s: float = TOLERANCE_S):
        self.max_open, self.tolerance_s = max_open, tolerance_s
        self._open: OrderedDict[str, Any] = OrderedDict()
        _READERS.add(self)

    def __getstate__(self) -> dict[str, Any]:  # spawned workers get an empty reader
        return {"max_open": self.max_open, "tolerance_s": self.tolerance_s}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__(state["max_open"], state["tolerance_s"])

    def _container(self, path: str):
        c = self._open.get(path)
        if c is None:
            c = av.open(path)
            # one decoding thread: frames are small and DataLoader workers already run in parallel
            c.streams.video[0].codec_context.thread_count = 1
            self._open[path] = c
            while len(self._open) > self.max_open:
                self._open.popitem(last=False)[1].close()
        else:
            self._open.move_to_end(path)
        return c

    def frame(self, path: str, ts: float, depth: bool) -> np.ndarray:
        """(H, W, 3) uint8 rgb, or (H, W) uint16 12-bit depth codes, of the frame nearest `ts` (s)."""
        container = self._container(path)
        stream = container.streams.video[0]
        container.seek(round(ts / stream.time_base) - 1, backward=True, any_frame=False, stream=stream)
        best, best_dist = None, None
        for fr in container.decode(stream):
            if fr.pts is None:
                continue
            cur = float(fr.pts * stream.time_base)
            dist = abs(cur - ts)
            if best_dist is None or dist < best_dist:
                best, best_dist = fr, dist
            if cur >= ts:
                break
        if best is None:
            raise ValueError(f"{path}: no frame decodable at {ts:.4f} s")
        if best_dist >= self.tolerance_s:
            raise ValueError(f"{path}: nearest frame to {ts:.4f} s is {best_dist:.4f} s away (tolerance {self.tolerance_s} s)")
        return best.to_ndarray(format="gray12le") if depth else best.to_ndarray(format="rgb24")

    def forget(self, path: str) -> None:
        """Close the container of `path` (after a failed read; the next read reopens it)."""
        c = self._open.pop(path, None)
        if c is not None:
            c.close()

    def close(self) -> None:
        while self._open:
            self._open.popitem()[1].close()


def _dequantize(codes: np.ndarray, cfg) -> np.ndarray:
    """12-bit depth codes (H, W) -> (H, W, 1) float32 mm, with lerobot's own inverse."""
    from lerobot.datasets.depth_utils import dequantize_depth

    t = dequantize_depth(
        torch.from_numpy(codes.astype(np.int32))[None], depth_min=cfg.depth_min, depth_max=cfg.depth_max,
        shift=cfg.shift, use_log=cfg.use_log, output_unit="mm",
    )
    return t.numpy().reshape(codes.shape[0], codes.shape[1], 1).astype(np.float32)


# -- the sample ------------------------------------------------------------------------------


@dataclass(frozen=True)
class RawSample:
    """What both readers (ours and LeRobotDataset) produce before the shared post-processing."""

    state: np.ndarray  # (72,) float32, slot units
    state_mask: np.ndarray  # (72,) bool
    actions: np.ndarray  # (H, 72) float32
    action_mask: np.ndarray  # (H, 72) bool
    pad: np.ndarray  # (H,) bool
    frames: dict[str, np.ndarray]  # key -> (h, w, 3) uint8 | (h, w, 1) float32 mm
    task: str
    instance_id: int
    index: int


class SampleBuilder:
    """Shared post-processing: normalize, loss mask/weights, resize, view mask, prompt."""

    def __init__(self, views: tuple[str, ...], image_size: int, loss_weights: dict[str, float]):
        self.views, self.image_size = tuple(views), int(image_size)
        self.weights = slot_weights(loss_weights)
        reg = view_registry()
        self.tags = {k: reg.parse_feature_key(k) for k in self.views}

    def build(self, raw: RawSample, normalizer: Normalizer, dataset: int) -> dict[str, Any]:
        loss_mask = raw.action_mask & ~raw.pad[:, None]  # (H, 72)
        images, present = {}, []
        for k in self.views:
            if k in raw.frames:
                img = resize(raw.frames[k], self.image_size, depth=raw.frames[k].dtype != np.uint8)
                images[k] = torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1)))  # (C, S, S)
                present.append(k)
        tags = [self.tags[k] for k in present]
        return {
            "state": torch.from_numpy(normalizer.normalize("state", raw.state, raw.state_mask).astype(np.float32)),
            "state_mask": torch.from_numpy(raw.state_mask.copy()),
            "actions": torch.from_numpy(normalizer.normalize("action", raw.actions, raw.action_mask).astype(np.float32)),
            "action_pad": torch.from_numpy(raw.pad.copy()),
            "loss_mask": torch.from_numpy(loss_mask),
            "loss_weight": torch.from_numpy(np.where(loss_mask, self.weights, np.float32(0.0)).astype(np.float32)),
            "images": images,
            "view_mask": torch.tensor([k in images for k in self.views], dtype=torch.bool),
            "view_tags": tags,
            "prompt": view_registry().render_prompt(raw.task, tags),
            "task": raw.task,
            "instance_id": torch.tensor(raw.instance_id, dtype=torch.int64),
            "dataset": torch.tensor(dataset, dtype=torch.int64),
            "index": torch.tensor(raw.index, dtype=torch.int64),
        }


class MixtureDataset(Dataset):
    """Map-style dataset over all frames of a mixture; flat index = offsets[i] + frame row."""

    def __init__(self, mix: Mixture, *, max_open_videos: int = 64):
        self.mix = mix
        self.horizon = mix.horizon
        self.tables = [_load_table(d, mix.normalization) for d in mix.datasets]
        self.offsets = np.concatenate([[0], np.cumsum([len(t.state) for t in self.tables])]).astype(np.int64)
        self.builder = SampleBuilder(mix.views, mix.image_size, mix.loss_weights)
        self.reader = FrameReader(max_open_videos)

    def __len__(self) -> int:
        return int(self.offsets[-1])

    def locate(self, flat: int) -> tuple[int, int]:
        if not 0 <= flat < len(self):
            raise IndexError(f"index {flat} out of range for a mixture of {len(self)} samples")
        i = int(np.searchsorted(self.offsets, flat, side="right") - 1)
        return i, int(flat - self.offsets[i])

    def raw(self, flat: int) -> tuple[int, RawSample]:
        i, row = self.locate(flat)
        t = self.tables[i]
        ep = int(t.episode[row])
        start, end = t.ep_from[ep], t.ep_to[ep]
        steps = row + np.arange(self.horizon)
        rows = np.clip(steps, start, end - 1)
        frames = {}
        for key in self.mix.views:
            if (ep, key) not in t.video:
                continue  # missing_view: drop (load_mixture refused it under `error`)
            path, from_ts = t.video[ep, key]
            ts = from_ts + float(t.timestamp[row])
            is_depth = key in t.depth
            try:
                img = self.reader.frame(path, ts, is_depth)
            except READ_ERRORS as err:
                self.reader.forget(path)
                raise DatasetReadError(
                    f"mixture dataset {t.mix.name!r}: {path}: episode {ep}, view {key}, frame at {ts:.4f} s cannot be decoded "
                    f"({type(err).__name__}: {err}) (rule: every frame of a training dataset decodes; rhinovla-validate --full "
                    "finds such files)"
                ) from err
            frames[key] = _dequantize(img, t.depth[key]) if is_depth else img
        return i, RawSample(
            state=t.state[row],
            state_mask=t.state_mask[row],
            actions=t.action[rows],
            action_mask=t.action_mask[rows],
            pad=steps >= end,
            frames=frames,
            task=t.tasks[int(t.task_index[row])],
            instance_id=t.mix.instance_id,
            index=row,
        )

    def __getitem__(self, flat: int) -> dict[str, Any]:
        i, raw = self.raw(int(flat))
        return self.builder.build(raw, self.tables[i].normalizer, i)


# -- the same sample from plain LeRobotDataset (baseline and equivalence checks) -------------


def lerobot_datasets(mix: Mixture) -> list:
    """One LeRobotDataset per mixture dataset, with delta_timestamps giving the action chunk."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from rhinovla_data.sources.media import video_backend

    out = []
    for d in mix.datasets:
        fps = int(d.sidecar.get("fps") or 30)
        deltas = [h / fps for h in range(mix.horizon)]
        out.append(
            LeRobotDataset(
                f"rhinovla/{d.name}", root=d.root, video_backend=video_backend(),
                delta_timestamps={"action": deltas, "mask.action": deltas},
            )
        )
    return out


def raw_from_lerobot_item(item: dict[str, Any], views: tuple[str, ...], depth_keys: set[str], instance_id: int) -> RawSample:
    frames = {}
    for k in views:
        if k not in item:
            continue
        x = item[k]
        if k in depth_keys:  # float32 mm (1, H, W)
            frames[k] = x.numpy().transpose(1, 2, 0).astype(np.float32)
        else:  # float32 in [0, 1] (3, H, W), exactly u8 / 255
            frames[k] = (x * 255).round().to(torch.uint8).numpy().transpose(1, 2, 0)
    return RawSample(
        state=item["observation.state"].numpy().astype(np.float32),
        state_mask=item["mask.state"].numpy().astype(bool),
        actions=item["action"].numpy().astype(np.float32),
        action_mask=item["mask.action"].numpy().astype(bool),
        pad=item["action_is_pad"].numpy().astype(bool),
        frames=frames,
        task=item["task"],
        instance_id=instance_id,
        index=int(item["index"]),
    )


class LeRobotMixtureDataset(Dataset):
    """The baseline: the same samples through plain LeRobotDataset.__getitem__ + the shared post-processing."""

    def __init__(self, mix: Mixture):
        self.mix = mix
        self.datasets = lerobot_datasets(mix)
        self.offsets = np.concatenate([[0], np.cumsum([len(d) for d in self.datasets])]).astype(np.int64)
        self.builder = SampleBuilder(mix.views, mix.image_size, mix.loss_weights)
        self.normalizers = [
            Normalizer.from_stats(d.norm_stats, mix.normalization, where=f"{d.root / SIDECAR}: norm_stats") for d in mix.datasets
        ]

    def __len__(self) -> int:
        return int(self.offsets[-1])

    def __getitem__(self, flat: int) -> dict[str, Any]:
        i = int(np.searchsorted(self.offsets, int(flat), side="right") - 1)
        ds = self.datasets[i]
        item = ds[int(flat - self.offsets[i])]
        raw = raw_from_lerobot_item(item, self.mix.views, set(ds.meta.depth_keys), self.mix.datasets[i].instance_id)
        return self.builder.build(raw, self.normalizers[i], i)


# -- collate ---------------------------------------------------------------------------------


def collate(samples: list[dict[str, Any]]) -> dict[str, Any]:
    """Stack samples; views absent from a sample become zeros with view_mask False.

    Returns tensors with a leading batch dim B; `images` is {feature key: (B, C, S, S)} for every
    key any sample has, `view_mask` (B, V); `prompt`, `task`, `view_tags` are lists of length B.
    """
    if not samples:
        raise ValueError("collate: empty batch")
    out: dict[str, Any] = {}
    for k in ("state", "state_mask", "actions", "action_pad", "loss_mask", "loss_weight", "view_mask", "instance_id", "dataset", "index"):
        out[k] = torch.stack([s[k] for s in samples])
    keys = list(dict.fromkeys(k for s in samples for k in s["images"]))
    images = {}
    for k in keys:
        like = next(s["images"][k] for s in samples if k in s["images"])
        images[k] = torch.stack([s["images"][k] if k in s["images"] else torch.zeros_like(like) for s in samples])
    out["images"] = images
    for k in ("prompt", "task", "view_tags"):
        out[k] = [s[k] for s in samples]
    return out


def batches_equal(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    """Keys whose content differs between two collated batches (empty when identical)."""
    diff = []
    for k in a:
        if k == "images":
            if a[k].keys() != b[k].keys() or any(not torch.equal(a[k][v], b[k][v]) for v in a[k]):
                diff.append(k)
        elif isinstance(a[k], torch.Tensor):
            if not torch.equal(a[k], b[k]):
                diff.append(k)
        elif a[k] != b[k]:
            diff.append(k)
    return diff


__all__ = [
    "DatasetReadError",
    "FrameReader",
    "LeRobotMixtureDataset",
    "MixtureDataset",
    "RawSample",
    "SampleBuilder",
    "batches_equal",
    "collate",
    "lerobot_datasets",
    "slot_weights",
]
