"""LeRobot v3.0 as lerobot 0.6 writes it, without importing lerobot.

Importing any lerobot module runs `lerobot/utils/__init__` (torch) and every `lerobot.datasets`
module runs `lerobot/datasets/__init__` (transformers, `datasets`): ~9 CPU-seconds before a
conversion's first frame, most of a small conversion's time. The file-level writer and the merge
write the format with the pieces below instead. Each is lerobot's own, restated:
tests/rhinovla_data/write/test_lerobot_format.py compares every one with lerobot's function on
generated inputs (info.json, meta/stats.json, tasks.parquet, the parquet schema with its `datasets`
metadata, video info, statistics and their aggregation), and the validator reads every output
through lerobot's LeRobotDataset. The one difference: where lerobot iterates a set (the features
of `aggregate_stats`, the encoder keys of `merge_video_feature_info_for_aggregate`), the order is
fixed here (first appearance, sorted), so the same data gives the same bytes in every process.
"""

from __future__ import annotations

import copy
import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

CODEBASE_VERSION = "v3.0"
DEFAULT_CHUNK_SIZE = 1000  # files per chunk directory
DEFAULT_DATA_FILE_SIZE_IN_MB = 100
DEFAULT_VIDEO_FILE_SIZE_IN_MB = 200
DEFAULT_DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
DEFAULT_VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
DEFAULT_EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
DEFAULT_TASKS_PATH = "meta/tasks.parquet"
INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
DEFAULT_FEATURES = {
    "timestamp": {"dtype": "float32", "shape": (1,), "names": None},
    "frame_index": {"dtype": "int64", "shape": (1,), "names": None},
    "episode_index": {"dtype": "int64", "shape": (1,), "names": None},
    "index": {"dtype": "int64", "shape": (1,), "names": None},
    "task_index": {"dtype": "int64", "shape": (1,), "names": None},
}
DEFAULT_QUANTILES = [0.01, 0.10, 0.50, 0.90, 0.99]
VIDEO_ENCODER_INFO_KEYS = frozenset(f"video.{n}" for n in ("g", "crf", "preset", "fast_decode", "extra_options", "video_backend"))


# -- dicts and JSON -------------------------------------------------------------------------------


def flatten_dict(d: dict, parent_key: str = "", sep: str = "/") -> dict:
    """{"a": {"b": 1}} -> {"a/b": 1} (lerobot.utils.utils.flatten_dict)."""
    items: list[tuple[str, Any]] = []
    for k, v in d.items():
        key = f"{parent_key}{sep}{k}" if parent_key else k
        if isinstance(v, dict):
            items.extend(flatten_dict(v, key, sep=sep).items())
        else:
            items.append((key, v))
    return dict(items)


def unflatten_dict(d: dict, sep: str = "/") -> dict:
    out: dict = {}
    for key, value in d.items():
        parts = key.split(sep)
        inner = out
        for part in parts[:-1]:
            inner = inner.setdefault(part, {})
        inner[parts[-1]] = value
    return out


def serialize_dict(stats: dict) -> dict:
    """Arrays and numpy scalars as JSON values (lerobot.datasets.utils.serialize_dict, numpy only)."""
    out = {}
    for key, value in flatten_dict(stats).items():
        if isinstance(value, np.ndarray):
            out[key] = value.tolist()
        elif isinstance(value, list) and isinstance(value[0], (int, float, list)):
            out[key] = value
        elif isinstance(value, np.generic):
            out[key] = value.item()
        elif isinstance(value, (int, float)):
            out[key] = value
        else:
            raise NotImplementedError(f"The value '{value}' of type '{type(value)}' is not supported.")
    return unflatten_dict(out)


def write_json(data: Any, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", encoding="utf-8") as f:
        json.dump(data, f, indent=4, ensure_ascii=False)


# -- info.json --------------------------------------------------------------------------------------


@dataclass
class Info:
    """meta/info.json: lerobot's DatasetInfo (the same fields, in the same order)."""

    codebase_version: str
    fps: int
    features: dict[str, dict]
    total_episodes: int = 0
    total_frames: int = 0
    total_tasks: int = 0
    chunks_size: int = DEFAULT_CHUNK_SIZE
    data_files_size_in_mb: float = DEFAULT_DATA_FILE_SIZE_IN_MB
    video_files_size_in_mb: float = DEFAULT_VIDEO_FILE_SIZE_IN_MB
    data_path: str = DEFAULT_DATA_PATH
    video_path: str | None = DEFAULT_VIDEO_PATH
    robot_type: str | None = None
    splits: dict[str, str] = field(default_factory=dict)
    tools: list[dict] | None = None

    def __post_init__(self) -> None:
        for ft in self.features.values():
            if isinstance(ft.get("shape"), list):
                ft["shape"] = tuple(ft["shape"])
        for name in ("fps", "chunks_size", "data_files_size_in_mb", "video_files_size_in_mb"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        for ft in d["features"].values():
            if isinstance(ft.get("shape"), tuple):
                ft["shape"] = list(ft["shape"])
        if d.get("tools") is None:
            d.pop("tools", None)
        return d


def write_info(info: Info, root: Path) -> None:
    write_json(info.to_dict(), Path(root) / INFO_PATH)


class DatasetMeta:
    """What the writers need of lerobot's LeRobotDatasetMetadata: `create` (the new dataset's
    directory and info.json), the features' keys, the layout settings and `update_video_info`."""

    def __init__(self, root: Path, info: Info):
        self.root, self.info = Path(root), info

    @classmethod
    def create(cls, root: Path, fps: int, features: dict, robot_type: str | None = None, chunks_size: int | None = None,
               data_files_size_in_mb: float | None = None, video_files_size_in_mb: float | None = None, write: bool = True) -> DatasetMeta:
        """lerobot's create: the directory and its info.json (`write=False`: for a writer that writes
        info.json once, when it finalizes)."""
        root = Path(root)
        root.mkdir(parents=True, exist_ok=False)
        features = {**copy.deepcopy(features), **copy.deepcopy(DEFAULT_FEATURES)}
        bad = {name: ft for name, ft in features.items() if "/" in name}
        if bad:
            raise ValueError(f"Feature names should not contain '/'. Found '/' in '{bad}'.")
        info = Info(CODEBASE_VERSION, fps, features, robot_type=robot_type, chunks_size=chunks_size or DEFAULT_CHUNK_SIZE,
                    data_files_size_in_mb=data_files_size_in_mb or DEFAULT_DATA_FILE_SIZE_IN_MB,
                    video_files_size_in_mb=video_files_size_in_mb or DEFAULT_VIDEO_FILE_SIZE_IN_MB)
        if write:
            write_info(info, root)
        return cls(root, info)

    @property
    def features(self) -> dict[str, dict]:
        return self.info.features

    @property
    def video_keys(self) -> list[str]:
        return [k for k, ft in self.features.items() if ft["dtype"] == "video"]

    @property
    def depth_keys(self) -> list[str]:
        def is_depth(ft: dict) -> bool:
            info, video = ft.get("info") or {}, ft.get("video_info") or {}
            return bool(info.get("is_depth_map") or info.get("video.is_depth_map") or video.get("video.is_depth_map"))

        return [k for k, ft in self.features.items() if is_depth(ft)]

    fps = property(lambda self: self.info.fps)
    total_episodes = property(lambda self: self.info.total_episodes)
    total_frames = property(lambda self: self.info.total_frames)
    chunks_size = property(lambda self: self.info.chunks_size)
    data_path = property(lambda self: self.info.data_path)
    video_path = property(lambda self: self.info.video_path)
    data_files_size_in_mb = property(lambda self: self.info.data_files_size_in_mb)
    video_files_size_in_mb = property(lambda self: self.info.video_files_size_in_mb)

    def update_video_info(self, key: str, video_encoder: Any = None) -> None:
        """The key's `info` from its first mp4 (and the encoder's settings), over what it had."""
        existing = self.features[key].get("info") or {}
        path = self.root / self.video_path.format(video_key=key, chunk_index=0, file_index=0)
        merged = {**existing, **video_info(path, video_encoder)}
        if "video.is_depth_map" in merged:
            merged.setdefault("is_depth_map", merged.pop("video.is_depth_map"))
        self.features[key]["info"] = merged


# -- videos ---------------------------------------------------------------------------------------


def video_info(path: Path, video_encoder: Any = None) -> dict:
    """lerobot's get_video_info: the stream's `video.*` (and `audio.*`) keys, then the encoder's
    settings for the keys not read from the stream, and `is_depth_map` (the file opened once;
    lerobot opens it again for the audio keys)."""
    import av

    info: dict[str, Any] = {}
    with av.open(str(path), "r") as c:
        if not c.streams.video:
            return {}
        s = c.streams.video[0]
        info["video.height"] = s.height
        info["video.width"] = s.width
        info["video.codec"] = s.codec.canonical_name
        info["video.pix_fmt"] = s.pix_fmt
        info["video.fps"] = int(s.base_rate)
        info["video.channels"] = len(av.VideoFormat(s.pix_fmt).components)
        info.update(_audio_info(c))
    if video_encoder is not None:
        for name, value in dataclasses.asdict(video_encoder).items():
            if name != "vcodec":  # read from the stream
                info.setdefault(f"video.{name}", value)
    info["is_depth_map"] = bool(getattr(video_encoder, "is_depth", False))
    return info


def _audio_info(c) -> dict:
    if not c.streams.audio:
        return {"has_audio": False}
    a = c.streams.audio[0]
    return {"audio.channels": a.channels, "audio.codec": a.codec.canonical_name, "audio.bit_rate": a.bit_rate,
            "audio.sample_rate": a.sample_rate, "audio.bit_depth": a.format.bits, "audio.channel_layout": a.layout.name, "has_audio": True}


def video_duration_s(path: Path) -> float:
    """lerobot's get_video_duration_in_s."""
    import av

    with av.open(str(path)) as c:
        s = c.streams.video[0]
        if s.duration is not None:
            return float(s.duration * s.time_base)
        return float(c.duration / av.time_base)


# -- parquet ----------------------------------------------------------------------------------------


def write_tasks(tasks: list[str], root: Path) -> None:
    """meta/tasks.parquet as lerobot's write_tasks writes its DataFrame (task_index column, index "task")."""
    import pandas as pd

    path = Path(root) / DEFAULT_TASKS_PATH
    path.parent.mkdir(parents=True, exist_ok=True)
    pd.DataFrame({"task_index": list(range(len(tasks)))}, index=pd.Index(list(tasks), name="task")).to_parquet(path)


def parquet_size_mb(path: Path) -> float:
    """lerobot's get_parquet_file_size_in_mb: the uncompressed size of every column chunk."""
    import pyarrow.parquet as pq

    meta = pq.read_metadata(path)
    total = sum(meta.row_group(g).column(c).total_uncompressed_size for g in range(meta.num_row_groups) for c in range(meta.num_columns))
    return total / (1024**2)


_ARROW_OF = {"bool": "bool_", "float16": "float16", "float32": "float32", "float64": "float64", "int8": "int8", "int16": "int16",
             "int32": "int32", "int64": "int64", "uint8": "uint8", "uint16": "uint16", "uint32": "uint32", "uint64": "uint64",
             "string": "string"}
_DATASETS_OF = {"bool": "bool", "halffloat": "float16", "float": "float32", "double": "float64", "string": "string", "large_string": "large_string",
                "null": "null", **{f"{s}int{b}": f"{s}int{b}" for s in ("", "u") for b in (8, 16, 32, 64)}}


def hf_schema(features: dict[str, dict]):
    """The parquet schema lerobot's writer uses (`get_hf_features_from_features(features).arrow_schema`):
    a column per non-video feature, its `datasets` features in the `huggingface` schema metadata.
    Scalars (shape (1,)) and vectors (1-D) only; anything else is left to lerobot (None)."""
    import pyarrow as pa

    fields, hf = [], {}
    for key, ft in features.items():
        if ft["dtype"] == "video":
            continue
        shape = tuple(ft["shape"])
        if ft["dtype"] not in _ARROW_OF or len(shape) != 1:
            return None
        value = getattr(pa, _ARROW_OF[ft["dtype"]])()
        if shape == (1,):
            fields.append(pa.field(key, value))
            hf[key] = {"dtype": ft["dtype"], "_type": "Value"}
        else:
            fields.append(pa.field(key, pa.list_(value, shape[0])))
            hf[key] = {"feature": {"dtype": ft["dtype"], "_type": "Value"}, "length": shape[0], "_type": "List"}
    return pa.schema(fields, metadata={"huggingface": json.dumps({"info": {"features": hf}})})


def hf_feature(typ) -> dict:
    """`datasets.Features.from_arrow_schema(...).to_dict()` of one arrow type: values, structs, lists."""
    import pyarrow as pa

    if pa.types.is_struct(typ):
        return {typ.field(i).name: hf_feature(typ.field(i).type) for i in range(typ.num_fields)}
    if pa.types.is_fixed_size_list(typ):
        return {"feature": hf_feature(typ.value_type), "length": typ.list_size, "_type": "List"}
    if pa.types.is_list(typ):
        return {"feature": hf_feature(typ.value_type), "_type": "List"}
    name = str(typ)
    if name not in _DATASETS_OF:
        raise NotImplementedError(f"arrow type {typ} has no datasets feature here")
    return {"dtype": _DATASETS_OF[name], "_type": "Value"}


# -- statistics ---------------------------------------------------------------------------------------


def write_stats(stats: dict, root: Path) -> None:
    write_json(serialize_dict(stats), Path(root) / STATS_PATH)


def load_stats(root: Path) -> dict[str, dict[str, np.ndarray]] | None:
    """lerobot's load_stats: meta/stats.json with every value an at-least-1-D array (None when absent)."""
    path = Path(root) / STATS_PATH
    if not path.exists():
        return None
    stats = json.loads(path.read_text(encoding="utf-8"))
    return unflatten_dict({k: np.atleast_1d(np.array(v)) for k, v in flatten_dict(stats).items()})


def aggregate_stats(stats_list: list[dict[str, dict]]) -> dict[str, dict[str, np.ndarray]]:
    """lerobot's aggregate_stats (counts-weighted means, parallel variance, weighted quantiles, min,
    max), the features in order of first appearance."""
    for stats in stats_list:
        for key, ft in stats.items():
            for name, value in ft.items():
                _check_stat(value, name, key)
    keys = list(dict.fromkeys(k for stats in stats_list for k in stats))
    return {k: _aggregate_feature([s[k] for s in stats_list if k in s]) for k in keys}


def _check_stat(value: Any, name: str, key: str) -> None:
    if not isinstance(value, np.ndarray):
        raise ValueError(f"Stats must be composed of numpy array, but key '{name}' of feature '{key}' is of type '{type(value)}' instead.")
    if value.ndim == 0:
        raise ValueError("Number of dimensions must be at least 1, and is 0 instead.")
    if name == "count" and value.shape != (1,):
        raise ValueError(f"Shape of 'count' must be (1), but is {value.shape} instead.")
    if "image" in key and name != "count" and value.shape not in ((3, 1, 1), (1, 1, 1)):
        raise ValueError(f"Shape of quantile '{name}' must be (3,1,1) or (1,1,1) but is {value.shape} instead.")


def _aggregate_feature(stats: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    means = np.stack([s["mean"] for s in stats])
    variances = np.stack([s["std"] ** 2 for s in stats])
    counts = np.stack([s["count"] for s in stats])
    total = counts.sum(axis=0)
    while counts.ndim < means.ndim:
        counts = np.expand_dims(counts, axis=-1)
    mean = (means * counts).sum(axis=0) / total
    variance = ((variances + (means - mean) ** 2) * counts).sum(axis=0) / total
    out = {
        "min": np.min(np.stack([s["min"] for s in stats]), axis=0),
        "max": np.max(np.stack([s["max"] for s in stats]), axis=0),
        "mean": mean,
        "std": np.sqrt(variance),
        "count": total,
    }
    for q in [k for k in stats[0] if k.startswith("q") and k[1:].isdigit()]:
        if all(q in s for s in stats):
            out[q] = (np.stack([s[q] for s in stats]) * counts).sum(axis=0) / total
    return out


def auto_downsample_height_width(img: np.ndarray, target_size: int = 150, max_size_threshold: int = 300) -> np.ndarray:
    """lerobot's: a (C, H, W) image strided down to ~target_size on its longer side when that is >= 300."""
    _, height, width = img.shape
    if max(width, height) < max_size_threshold:
        return img
    factor = int(width / target_size) if width > height else int(height / target_size)
    return img[:, ::factor, ::factor]


class RunningQuantileStats:
    """lerobot's RunningQuantileStats: running mean / mean of squares, min, max, and quantiles from a
    5000-bin histogram per dimension over [min, max] (re-binned when the range grows)."""

    def __init__(self, quantile_list: list[float] | None = None, num_quantile_bins: int = 5000):
        self._count = 0
        self._mean = self._mean_of_squares = self._min = self._max = None
        self._histograms: list[np.ndarray] | None = None
        self._bin_edges: list[np.ndarray] | None = None
        self._bins = num_quantile_bins
        self._quantiles = quantile_list if quantile_list is not None else DEFAULT_QUANTILES
        self._keys = [f"q{int(q * 100):02d}" for q in self._quantiles]

    def update(self, batch: np.ndarray) -> None:
        batch = batch.reshape(-1, batch.shape[-1])
        batch = batch.astype(np.result_type(batch.dtype, np.float32), copy=False)
        n, dim = batch.shape
        if self._count == 0:
            self._mean = np.mean(batch, axis=0)
            self._mean_of_squares = np.mean(batch**2, axis=0)
            self._min = np.min(batch, axis=0)
            self._max = np.max(batch, axis=0)
            self._histograms = [np.zeros(self._bins) for _ in range(dim)]
            self._bin_edges = [np.linspace(self._min[i] - 1e-10, self._max[i] + 1e-10, self._bins + 1) for i in range(dim)]
        else:
            if dim != self._mean.size:
                raise ValueError("The length of new vectors does not match the initialized vector length.")
            new_max, new_min = np.max(batch, axis=0), np.min(batch, axis=0)
            changed = np.any(new_max > self._max) or np.any(new_min < self._min)
            self._max = np.maximum(self._max, new_max)
            self._min = np.minimum(self._min, new_min)
            if changed:
                self._rebin()
        self._count += n
        self._mean += (np.mean(batch, axis=0) - self._mean) * (n / self._count)
        self._mean_of_squares += (np.mean(batch**2, axis=0) - self._mean_of_squares) * (n / self._count)
        for i in range(dim):
            self._histograms[i] += np.histogram(batch[:, i], bins=self._bin_edges[i])[0]

    def _rebin(self) -> None:
        for i in range(len(self._histograms)):
            old_edges, old_hist = self._bin_edges[i], self._histograms[i]
            padding = (self._max[i] - self._min[i]) * 1e-10
            edges = np.linspace(self._min[i] - padding, self._max[i] + padding, self._bins + 1)
            centers = (old_edges[:-1] + old_edges[1:]) / 2
            hist = np.zeros(self._bins)
            for center, count in zip(centers, old_hist, strict=False):
                if count > 0:
                    b = max(0, min(np.searchsorted(edges, center) - 1, self._bins - 1))
                    hist[b] += count
            self._histograms[i], self._bin_edges[i] = hist, edges

    def get_statistics(self) -> dict[str, np.ndarray]:
        if self._count < 2:
            raise ValueError("Cannot compute statistics for less than 2 vectors.")
        stats = {
            "min": self._min.copy(), "max": self._max.copy(), "mean": self._mean.copy(),
            "std": np.sqrt(np.maximum(0, self._mean_of_squares - self._mean**2)), "count": np.array([self._count]),
        }
        for key, q in zip(self._keys, self._quantiles, strict=True):
            stats[key] = np.array([self._quantile(h, e, q * self._count) for h, e in zip(self._histograms, self._bin_edges, strict=True)])
        return stats

    @staticmethod
    def _quantile(hist: np.ndarray, edges: np.ndarray, target: float) -> float:
        cumsum = np.cumsum(hist)
        idx = np.searchsorted(cumsum, target)
        if idx == 0:
            return edges[0]
        if idx >= len(cumsum):
            return edges[-1]
        before = cumsum[idx - 1]
        inside = cumsum[idx] - before
        if inside == 0:
            return edges[idx]
        return edges[idx] + (target - before) / inside * (edges[idx + 1] - edges[idx])


def basic_stats(values: np.ndarray) -> dict[str, np.ndarray]:
    """lerobot's get_feature_stats of a column of fewer than 2 rows (its `_compute_basic_stats`):
    min, max, mean, std, count, and every quantile set to the mean. (N,) columns give (1,) stats."""
    reshaped = values.reshape(-1, 1) if values.ndim == 1 else values
    stats = {"min": np.min(reshaped, axis=0), "max": np.max(reshaped, axis=0), "mean": np.mean(reshaped, axis=0),
             "std": np.std(reshaped, axis=0), "count": np.array([values.shape[0]])}
    for q in DEFAULT_QUANTILES:
        stats[f"q{int(q * 100):02d}"] = stats["mean"].copy()
    if values.ndim == 1:
        stats = {k: v if k == "count" else v.reshape(1) for k, v in stats.items()}
    return stats


# -- merging ------------------------------------------------------------------------------------------


def features_equal_for_merge(a: dict[str, dict], b: dict[str, dict]) -> bool:
    """lerobot's features_equal_for_merge: equal features, video encoder settings aside."""

    def without_encoder(ft: dict) -> dict:
        out = dict(ft)
        if isinstance(out.get("info"), dict):
            out["info"] = {k: v for k, v in out["info"].items() if k not in VIDEO_ENCODER_INFO_KEYS}
        return out

    if set(a) != set(b):
        return False
    for key in a:
        if a[key].get("dtype") != b[key].get("dtype"):
            return False
        if a[key].get("dtype") != "video":
            if a[key] != b[key]:
                return False
        elif without_encoder(a[key]) != without_encoder(b[key]):
            return False
    return True


def merge_video_feature_info(features: list[dict[str, dict]]) -> dict[str, dict]:
    """lerobot's merge_video_feature_info_for_aggregate over the sources' features: an encoder key
    kept where every source agrees, else null ({} for video.extra_options); video.video_backend "pyav"."""
    merged = copy.deepcopy(features[0])
    for key in [k for k, ft in merged.items() if ft.get("dtype") == "video"]:
        infos = [f.get(key, {}).get("info") or {} for f in features]
        encoder = {}
        for name in sorted(VIDEO_ENCODER_INFO_KEYS):
            values = [i.get(name) for i in infos]
            same = all(v == values[0] for v in values[1:])
            encoder[name] = values[0] if same else ({} if name == "video.extra_options" else None)
        merged[key]["info"] = {**infos[0], **encoder, "video.video_backend": "pyav"}
    return merged


def next_indices(chunk: int, file: int, chunks_size: int) -> tuple[int, int]:
    """lerobot's `update_chunk_file_indices`: the next (chunk, file)."""
    return (chunk + 1, 0) if file == chunks_size - 1 else (chunk, file + 1)
