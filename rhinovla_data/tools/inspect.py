"""Look at a converted dataset in Rerun: views, active state/action slots, masks, task text.

    info = open_dataset("out/g1")                      # sidecar checks (errors raise RhinoVLAError)
    data = load_episode(info, 0)                       # arrays + decoded frames of one episode
    rec = episode_recording(info, data)                # a rerun.RecordingStream, nothing logged yet
    rec.save("ep0.rrd", default_blueprint=episode_blueprint(info, data))
    log_episode(rec, info, data)

One Rerun **recording per episode** (application id `rhinovla-inspect`, recording id
`{robot}/{dataset dir}/episode_{N}`), so every episode has the same entity paths and the same
blueprint; the viewer's recording list switches between episodes. Entity paths of a recording:

    views/{role}_{modality}          rgb: the episode's span of the dataset's (shared) mp4,
                                     stream-copied into a small mp4 of its own (tools/video_span.py),
                                     as a static AssetVideo + one VideoFrameReference per frame (no
                                     pixels re-logged: the .rrd holds the episode's packets once);
                                     depth: EncodedDepthImage (16-bit PNG, meter=1000, mm) every
                                     `depth_every` frames (Rerun's decoder cannot demux lerobot's
                                     12-bit HEVC depth mp4s)
    views/{role}_{modality}/label    static TextDocument with the View Registry tag `[role | modality]`
    state/{group}/{slot name}        Scalars, ACTIVE slots only (mask true in >= 1 frame), named
    action/{group}/{slot name}       by the slot label (`D14 gripper_0 closed_ratio`); masked frames
                                     are not logged, so they show as gaps
    masks/state, masks/action        static Tensor (72, T) uint8 0/1, dims (slot, frame)
    summary                          static TextDocument (markdown): robot, source, active slots
    task, subtasks                   TextLog at frame 0 / at each sub-task's start frame

Timelines: `frame` (sequence = frame_index) and `time` (duration, seconds = lerobot timestamp).

A plain LeRobot dataset without our sidecar opens too: its video features are the views, and
its `observation.state` / `action` columns are plotted per named dimension (`state/{name}`),
without slot names or masks.

`compare_action_masks` computes the pairwise Hamming distances between the union action masks
of several datasets (one per robot); `log_compare` logs it at `compare/action_mask_hamming`
and `save_heatmap_png` draws it with matplotlib.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from rhinovla_data.contract.columns import ACTION, ACTION_MASK, STATE, STATE_MASK, VECTORS, resolve
from rhinovla_data.contract.errors import RhinoVLAError
from rhinovla_data.contract.files import read_vector_columns
from rhinovla_data.contract.schema import SLOT_DIM, slot_space
from rhinovla_data.contract.sidecar import SIDECAR, read_episodes, read_sidecar

APP_ID = "rhinovla-inspect"
COMPARE_ENTITY = "compare/action_mask_hamming"


# -- dataset access ---------------------------------------------------------------------------


@dataclass(frozen=True)
class DatasetInfo:
    root: Path
    sidecar: dict[str, Any] | None  # None: a plain LeRobot dataset (no slot contract)
    info: dict[str, Any] = field(default_factory=dict)  # meta/info.json

    @property
    def is_contract(self) -> bool:
        return self.sidecar is not None

    @property
    def robot(self) -> str:
        if self.sidecar is not None:
            return str(self.sidecar.get("robot", self.root.name))
        return str(self.info.get("robot_type") or self.root.name)

    @property
    def episodes(self) -> list[dict[str, Any]]:
        if self.sidecar is not None:
            return read_episodes(self.root, self.sidecar)
        return [{"episode_index": i} for i in range(int(self.info.get("total_episodes", 0)))]

    @property
    def num_episodes(self) -> int:
        return len(self.episodes)

    @property
    def fps(self) -> float:
        return float((self.sidecar or {}).get("fps") or self.info.get("fps") or 30)

    def view_keys(self) -> list[str]:
        """Video feature keys of the views, in sidecar (else info.json) order."""
        if self.sidecar is not None:
            return list(self.sidecar.get("view_map", {}))
        return [k for k, ft in self.info.get("features", {}).items() if ft.get("dtype") == "video"]

    def view(self, key: str) -> tuple[str, str]:
        """(role, modality) of a view; a plain dataset's camera is named by its key."""
        if self.sidecar is not None:
            v = self.sidecar["view_map"][key]
            return v["role"], v["modality"]
        ft = self.info["features"][key]
        depth = bool((ft.get("info") or {}).get("is_depth_map"))
        return key.removeprefix("observation.images.").replace(".", "_"), "depth" if depth else "rgb"


def open_dataset(root: str | Path) -> DatasetInfo:
    """A dataset written by rhinovla-convert (sidecar checked), or any LeRobot v3.0 dataset."""
    root = Path(root)
    info_path = root / "meta" / "info.json"
    if not (root / SIDECAR).is_file():
        if not info_path.is_file():
            raise RhinoVLAError(f"{root}: neither {SIDECAR} nor meta/info.json; not a LeRobot dataset")
        return DatasetInfo(root=root, sidecar=None, info=json.loads(info_path.read_text(encoding="utf-8")))
    path = root / SIDECAR
    sidecar = read_sidecar(root, rule="rhinovla-inspect opens datasets written by rhinovla-convert")
    known = slot_space().version
    version = sidecar.get("slot_schema_version")
    if version != known:
        raise RhinoVLAError(f"{path}: schema version {version} not known, this toolkit knows {known}")
    info = json.loads(info_path.read_text(encoding="utf-8")) if info_path.is_file() else {}
    return DatasetInfo(root=root, sidecar=sidecar, info=info)


def check_episode(info: DatasetInfo, index: int) -> None:
    n = info.num_episodes
    if not 0 <= index < n:
        valid = f"0..{n - 1}" if n else "none, the dataset has no episodes"
        raise RhinoVLAError(f"{info.root}: episode {index} out of range; valid episode indices: {valid}")


@dataclass(frozen=True)
class VideoRef:
    """Where an episode's frames of one view live: a (shared, v3.0) mp4 and the episode's span in it."""

    path: Path
    from_s: float  # episode frame 0 is at this time in the file
    to_s: float


@dataclass
class EpisodeData:
    index: int
    source: str
    task: str
    subtasks: list[dict[str, Any]]
    warnings: list[str]
    frame_index: np.ndarray  # (T,) int64
    time_s: np.ndarray  # (T,) float64 seconds
    state: np.ndarray  # (T, D) float32 (D = 72 for the slot contract)
    state_mask: np.ndarray  # (T, D) bool (all true for a plain LeRobot dataset)
    action: np.ndarray  # (T, D) float32
    action_mask: np.ndarray  # (T, D) bool
    state_names: list[str] | None = None  # plain datasets: the feature's names; None: slot labels
    action_names: list[str] | None = None
    videos: dict[str, VideoRef] = field(default_factory=dict)  # rgb view key -> its mp4 span
    depth: dict[str, tuple[np.ndarray, list[np.ndarray]]] = field(default_factory=dict)  # key -> (frame rows, HW uint16 mm)

    @property
    def length(self) -> int:
        return len(self.frame_index)

    @property
    def view_keys(self) -> list[str]:
        return [*self.videos, *self.depth]

    def active_state(self) -> np.ndarray:
        return self.state_mask.any(axis=0)

    def active_action(self) -> np.ndarray:
        return self.action_mask.any(axis=0)


def open_lerobot(info: DatasetInfo):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from rhinovla_data.sources.media import video_backend

    try:
        return LeRobotDataset(f"rhinovla/{info.root.name}", root=info.root, video_backend=video_backend())
    except Exception as err:  # lerobot raises many kinds; the message is what matters
        raise RhinoVLAError(f"{info.root}: cannot be loaded by LeRobotDataset ({type(err).__name__}: {err})") from err


def _vectors(rows: Any, info: DatasetInfo) -> dict[str, Any]:
    """State/action arrays, masks and dimension names of one episode's rows."""
    n = len(rows)
    if info.is_contract:
        names = resolve(list(VECTORS), rows.column_names)  # legacy mask names read too
        arr = {c: np.asarray(rows[col]).reshape(n, SLOT_DIM) for c, col in names.items()}
        return {"state": arr[STATE].astype(np.float32), "state_mask": arr[STATE_MASK].astype(bool),
                "action": arr[ACTION].astype(np.float32), "action_mask": arr[ACTION_MASK].astype(bool)}
    out: dict[str, Any] = {}
    for kind, key in (("state", STATE), ("action", ACTION)):
        ft = info.info["features"].get(key)
        v = np.asarray(rows[key], dtype=np.float32).reshape(n, -1) if ft is not None else np.zeros((n, 0), np.float32)
        names = ft.get("names") if ft else None
        while isinstance(names, dict) or (isinstance(names, list) and names and isinstance(names[0], list)):
            names = next(iter(names.values())) if isinstance(names, dict) else names[0]  # nested name lists
        out[kind], out[f"{kind}_mask"] = v, np.ones(v.shape, bool)
        out[f"{kind}_names"] = [str(x) for x in names] if isinstance(names, list) and len(names) == v.shape[1] else [f"{key}[{d}]" for d in range(v.shape[1])]
    return out


def _depth_frames(info: DatasetInfo, key: str, ref: VideoRef, times: np.ndarray, tolerance_s: float) -> list[np.ndarray]:
    """Depth frames (HW uint16 mm) at episode times `times`, decoded and dequantized as lerobot does."""
    from lerobot.configs import video as vcfg
    from lerobot.datasets.depth_utils import dequantize_depth
    from lerobot.datasets.video_utils import decode_video_frames

    vi = info.info["features"][key].get("info") or {}
    frames = decode_video_frames(ref.path, [ref.from_s + float(t) for t in times], tolerance_s, "pyav", is_depth=True)
    mm = dequantize_depth(
        frames, depth_min=vi.get("video.depth_min", vcfg.DEFAULT_DEPTH_MIN), depth_max=vi.get("video.depth_max", vcfg.DEFAULT_DEPTH_MAX),
        shift=vi.get("video.shift", vcfg.DEFAULT_DEPTH_SHIFT), use_log=vi.get("video.use_log", vcfg.DEFAULT_DEPTH_USE_LOG),
        output_unit="mm",
    )
    mm = mm.numpy() if hasattr(mm, "numpy") else np.asarray(mm)
    return [np.clip(np.rint(f.reshape(f.shape[-2], f.shape[-1])), 0, 65535).astype(np.uint16) for f in mm]


def load_episode(info: DatasetInfo, index: int, *, ds: Any = None, progress: bool = False, depth_every: int = 10) -> EpisodeData:
    """Numeric columns, the mp4 span of every rgb view and depth frames every `depth_every` frames."""
    check_episode(info, index)
    if depth_every < 1:
        raise RhinoVLAError(f"--depth-every must be >= 1, got {depth_every}")
    ds = ds if ds is not None else open_lerobot(info)
    ep = ds.meta.episodes[index]
    lo, hi = int(ep["dataset_from_index"]), int(ep["dataset_to_index"])
    rows = ds.hf_dataset.select(range(lo, hi)).with_format(None)
    side = info.episodes[index] if info.is_contract else {"task": (ep.get("tasks") or [""])[0]}
    data = EpisodeData(
        index=index,
        source=str(side.get("source") or ""),
        task=str(side.get("task", "")),
        subtasks=list(side.get("subtasks", [])),
        warnings=list(side.get("warnings", [])),
        frame_index=np.asarray(rows["frame_index"]).reshape(-1).astype(np.int64),
        time_s=np.asarray(rows["timestamp"]).reshape(-1).astype(np.float64),
        **_vectors(rows, info),
    )
    for k in tqdm([k for k in info.view_keys() if k in ds.meta.features], desc=f"episode {index}: views", disable=not progress, leave=False):
        ref = VideoRef(info.root / ds.meta.get_video_file_path(index, k), float(ep[f"videos/{k}/from_timestamp"]), float(ep[f"videos/{k}/to_timestamp"]))
        if info.view(k)[1] == "depth":
            picked = np.arange(0, data.length, depth_every)
            data.depth[k] = (picked, _depth_frames(info, k, ref, data.time_s[picked], ds.tolerance_s))
        else:
            data.videos[k] = ref
    return data


# -- rerun logging ----------------------------------------------------------------------------


def png16(img: np.ndarray) -> bytes:
    """A uint16 HW depth image (mm) as a lossless 16-bit PNG (a third of the raw bytes or less)."""
    import cv2

    ok, buf = cv2.imencode(".png", np.ascontiguousarray(img, dtype=np.uint16))
    if not ok:
        raise RhinoVLAError(f"depth frame {img.shape} could not be PNG-encoded")
    return buf.tobytes()


def view_tag(role: str, modality: str) -> str:
    return f"[{role} | {modality}]"


def view_entity(role: str, modality: str) -> str:
    return f"views/{role}_{modality}"


def slot_entity(kind: str, index: int, names: list[str] | None = None) -> str:
    """`state/grippers/gripper_0` for kind "state" and slot 14; `state/{name}` for a plain dataset."""
    if names is not None:
        return f"{kind}/{names[index]}"
    s = slot_space().slots[index]
    return f"{kind}/{s.group}/{s.name}"


def active_groups(active: np.ndarray) -> list[str]:
    space = slot_space()
    return [g for g in space.groups if any(active[i] for i in space.group_indices(g))]


def episode_recording(info: DatasetInfo, data: EpisodeData):
    import rerun as rr

    return rr.RecordingStream(APP_ID, recording_id=f"{info.robot}/{info.root.name}/episode_{data.index}")


def episode_blueprint(info: DatasetInfo, data: EpisodeData):
    """Views in a grid (left), state/action time series per active group as tabs (middle),
    mask tensors, task/sub-task log and the summary (right)."""
    import rerun.blueprint as rrb

    views = [rrb.Spatial2DView(origin=view_entity(*info.view(k)), name=view_tag(*info.view(k))) for k in data.view_keys]
    series = []
    for kind, active in (("state", data.active_state()), ("action", data.active_action())):
        if not info.is_contract:  # no slot groups: one plot of every dimension
            if active.size:
                series.append(rrb.TimeSeriesView(origin=kind, name=kind))
            continue
        tabs = [rrb.TimeSeriesView(origin=f"{kind}/{g}", name=f"{kind} {g}") for g in active_groups(active)]
        if tabs:
            series.append(rrb.Tabs(*tabs, name=kind))
    masks = [_tensor_view(f"masks/{kind}", f"{kind} mask (slot x frame)") for kind in ("state", "action")]
    right = rrb.Vertical(
        *masks,
        rrb.TextLogView(origin="/", contents=["/task", "/subtasks"], name="task / sub-tasks"),
        rrb.TextDocumentView(origin="summary", name="summary"),
    )
    left = rrb.Grid(*views, name="views") if views else rrb.TextDocumentView(origin="summary", name="no views")
    middle = rrb.Vertical(*series, name="state / action") if series else rrb.TextDocumentView(origin="summary")
    return rrb.Blueprint(rrb.Horizontal(left, middle, right, column_shares=[2, 2, 1]), collapse_panels=False)


def _tensor_view(origin: str, name: str):
    import rerun.blueprint as rrb

    if hasattr(rrb, "TensorSliceSelection"):  # frames along the width, slots along the height
        return rrb.TensorView(origin=origin, name=name, slice_selection=rrb.TensorSliceSelection(width=1, height=0))
    return rrb.TensorView(origin=origin, name=name)


def _set_frame(rec: Any, frame: int, seconds: float) -> None:
    rec.set_time("frame", sequence=int(frame))
    rec.set_time("time", duration=float(seconds))


def summary_markdown(info: DatasetInfo, data: EpisodeData) -> str:
    space = slot_space()
    lines = [
        f"# {info.robot} - episode {data.index}",
        "",
        f"- dataset: `{info.root}`",
        f"- source: `{data.source}`",
        f"- frames: {data.length}",
        f"- task: {data.task}",
        f"- views: {', '.join(view_tag(*info.view(k)) for k in data.view_keys) or 'none'}",
    ]
    if not info.is_contract:
        lines += ["", "a plain LeRobot dataset (no meta/rhinovla.json): no slot names or masks"]
    for kind, active, names in (("state", data.active_state(), data.state_names), ("action", data.active_action(), data.action_names)):
        idx = np.flatnonzero(active)
        if names is not None:
            lines += ["", f"## {kind} ({len(idx)} dimensions)", ""] + ([f"- {names[i]}" for i in idx] or ["- none"])
            continue
        lines += ["", f"## active {kind} slots ({len(idx)} of {SLOT_DIM})", ""]
        lines += [f"- {space.slots[i].label}" for i in idx] or ["- none"]
    if data.warnings:
        lines += ["", "## warnings", ""] + [f"- {w}" for w in data.warnings]
    return "\n".join(lines)


def log_episode(rec: Any, info: DatasetInfo, data: EpisodeData, *, progress: bool = False) -> None:
    """Log one episode into `rec` (see the module docstring for the entity paths)."""
    import rerun as rr

    from rhinovla_data.tools.video_span import episode_span  # PyAV

    space = slot_space()
    rec.log("summary", rr.TextDocument(summary_markdown(info, data), media_type=rr.MediaType.MARKDOWN), static=True)
    if info.is_contract:
        for kind, mask in (("state", data.state_mask), ("action", data.action_mask)):
            rec.log(f"masks/{kind}", rr.Tensor(mask.T.astype(np.uint8), dim_names=["slot", "frame"]), static=True)
    for k in data.view_keys:
        role, modality = info.view(k)
        rec.log(f"{view_entity(role, modality)}/label", rr.TextDocument(view_tag(role, modality)), static=True)
    indexes = [rr.TimeColumn("frame", sequence=data.frame_index), rr.TimeColumn("time", duration=data.time_s)]

    for k, ref in data.videos.items():  # the episode's span of the dataset's mp4, stream-copied, referenced frame by frame
        entity = view_entity(*info.view(k))
        seg = episode_span(ref.path, ref.from_s, ref.to_s)
        asset = rr.AssetVideo(contents=seg.data, media_type="video/mp4")
        rec.log(entity, asset, static=True)
        pts = np.sort(asset.read_frame_timestamps_nanos())  # the copy's frame times, as Rerun reads them
        # episode frame j is the copy's (lead + j)-th frame in display order; a span shorter than
        # the episode (a damaged file) repeats its last frame
        frames = pts[np.minimum(seg.lead + np.arange(data.length), len(pts) - 1)] if len(pts) else np.zeros(data.length, np.int64)
        rec.send_columns(entity, indexes=indexes, columns=rr.VideoFrameReference.columns_nanos(frames))
    for k, (picked, frames) in data.depth.items():
        entity = view_entity(*info.view(k))
        for t, img in tqdm(list(zip(picked, frames, strict=True)), desc=f"episode {data.index}: depth", unit="frame", disable=not progress, leave=False):
            _set_frame(rec, data.frame_index[t], data.time_s[t])
            rec.log(entity, rr.EncodedDepthImage(png16(img), media_type="image/png", meter=1000.0))

    for kind, values, mask, names in (("state", data.state, data.state_mask, data.state_names),
                                      ("action", data.action, data.action_mask, data.action_names)):
        for d in np.flatnonzero(mask.any(axis=0)):
            rows = np.flatnonzero(mask[:, d])
            path = slot_entity(kind, int(d), names)
            rec.log(path, rr.SeriesLines(names=names[d] if names is not None else space.slots[d].label), static=True)
            rec.send_columns(
                path,
                indexes=[rr.TimeColumn("frame", sequence=data.frame_index[rows]), rr.TimeColumn("time", duration=data.time_s[rows])],
                columns=rr.Scalars.columns(scalars=values[rows, d].astype(np.float64)),
            )

    if data.length:
        _set_frame(rec, data.frame_index[0], data.time_s[0])
        rec.log("task", rr.TextLog(data.task or "(no task text)", level="INFO"))
    by_frame = {int(f): t for t, f in enumerate(data.frame_index)}
    for s in data.subtasks:
        start = int(s.get("start_frame", 0))
        t = by_frame.get(start)
        seconds = data.time_s[t] if t is not None else start / info.fps
        _set_frame(rec, start, seconds)
        skill = f"[{s['skill']}] " if s.get("skill") else ""
        rec.log("subtasks", rr.TextLog(f"{skill}{s.get('text', '')} (frames {start}-{s.get('end_frame', '?')})", level="INFO"))


# -- sinks ----------------------------------------------------------------------------------


def rerun_version() -> str:
    import rerun as rr

    return str(getattr(rr, "__version__", "unknown"))


def merge_rrd(parts: list[Path], out: Path) -> None:
    """Merge several .rrd files (one recording each) into one file holding all recordings.

    Uses the `rerun` CLI shipped inside the rerun-sdk wheel (`rerun rrd merge`); plain byte
    concatenation does not make a valid .rrd in current versions.
    """
    cmd = [sys.executable, "-m", "rerun_cli", "rrd", "merge", *map(str, parts), "-o", str(out)]
    out.unlink(missing_ok=True)
    res = subprocess.run(cmd, check=False, capture_output=True, text=True)
    if res.returncode != 0 or not out.exists():
        raise RhinoVLAError(f"could not merge {len(parts)} recordings into {out}: {res.stderr.strip()[-500:]}")


@dataclass
class EpisodeRow:
    episode: int
    source: str
    frames: int
    views: int
    state_slots: int
    action_slots: int
    task: str


def inspect_dataset(
    root: str | Path,
    episodes: Iterable[int] | None = None,
    *,
    save: str | Path | None = None,
    spawn: bool = False,
    serve: bool = False,
    grpc_port: int | None = None,
    progress: bool = False,
    depth_every: int = 10,
) -> tuple[list[EpisodeRow], list[Any], str | None]:
    """Log episodes of a dataset, one recording each, to a .rrd file, a spawned viewer or a gRPC server.

    Returns (summary rows, the recording streams (keep them alive while serving), server URL or None).
    With `save` and several episodes, the recordings are merged into one .rrd file.
    """
    if sum(bool(x) for x in (save, spawn, serve)) != 1:
        raise RhinoVLAError("choose exactly one of save, spawn, serve")
    info = open_dataset(root)
    chosen = list(episodes) if episodes is not None else list(range(info.num_episodes))
    if not chosen:
        raise RhinoVLAError(f"{info.root}: no episodes to inspect")
    for i in chosen:
        check_episode(info, i)
    ds = open_lerobot(info)
    rows: list[EpisodeRow] = []
    recs: list[Any] = []
    url: str | None = None
    save = Path(save) if save else None
    tmpdir = tempfile.TemporaryDirectory(prefix="rhinovla-inspect-") if save and len(chosen) > 1 else None
    parts: list[Path] = []
    try:
        for i in chosen:
            data = load_episode(info, i, ds=ds, progress=progress, depth_every=depth_every)
            rec = episode_recording(info, data)
            bp = episode_blueprint(info, data)
            if save:
                part = save if tmpdir is None else Path(tmpdir.name) / f"episode_{i}.rrd"
                part.parent.mkdir(parents=True, exist_ok=True)
                rec.save(part, default_blueprint=bp)
                parts.append(part)
            elif spawn:
                rec.spawn(default_blueprint=bp)
            elif url is None:
                url = rec.serve_grpc(grpc_port=grpc_port, default_blueprint=bp)
            else:  # later episodes go through the first episode's server
                rec.connect_grpc(url, default_blueprint=bp)
            log_episode(rec, info, data, progress=progress)
            rec.flush()
            if save:
                rec.disconnect()
            recs.append(rec)
            rows.append(
                EpisodeRow(i, data.source, data.length, len(data.view_keys), int(data.active_state().sum()), int(data.active_action().sum()), data.task)
            )
        if tmpdir is not None and save:
            merge_rrd(parts, save)
    finally:
        if tmpdir is not None:
            tmpdir.cleanup()
    return rows, recs, url


# -- compare --------------------------------------------------------------------------------


@dataclass
class Comparison:
    names: list[str]  # one label per dataset (the sidecar robot name, made unique)
    roots: list[Path]
    masks: np.ndarray  # (R, 72) bool union action masks
    hamming: np.ndarray  # (R, R) int64


def union_action_mask(root: str | Path) -> np.ndarray:
    cols = read_vector_columns(Path(root), ["mask.action"])
    m = cols["mask.action"].astype(bool)
    if m.size == 0:
        return np.zeros(SLOT_DIM, dtype=bool)
    return m.reshape(-1, SLOT_DIM).any(axis=0)


def hamming_matrix(masks: np.ndarray) -> np.ndarray:
    m = np.asarray(masks, dtype=bool)
    return (m[:, None, :] != m[None, :, :]).sum(axis=-1).astype(np.int64)


def compare_action_masks(roots: Iterable[str | Path]) -> Comparison:
    infos = [open_dataset(r) for r in roots]
    for i in infos:
        if not i.is_contract:
            raise RhinoVLAError(f"{i.root}: --compare compares slot masks; it needs datasets written by rhinovla-convert ({SIDECAR})")
    names: list[str] = []
    for info in infos:
        name = info.robot
        if name in names or sum(i.robot == info.robot for i in infos) > 1:
            name = f"{info.robot} ({info.root.name})"
        names.append(name)
    masks = np.stack([union_action_mask(i.root) for i in infos]) if infos else np.zeros((0, SLOT_DIM), bool)
    return Comparison(names=names, roots=[i.root for i in infos], masks=masks, hamming=hamming_matrix(masks))


def log_compare(rec: Any, cmp: Comparison) -> None:
    import rerun as rr

    rec.log(COMPARE_ENTITY, rr.Tensor(cmp.hamming, dim_names=["robot", "robot_other"]), static=True)
    space = slot_space()
    lines = ["# action-mask Hamming distance", "", "| # | robot | dataset | active action slots |", "|---|---|---|---|"]
    for i, (n, r, m) in enumerate(zip(cmp.names, cmp.roots, cmp.masks, strict=True)):
        lines.append(f"| {i} | {n} | `{r}` | {int(m.sum())} |")
    for a in range(len(cmp.names)):
        for b in range(a + 1, len(cmp.names)):
            diff = np.flatnonzero(cmp.masks[a] != cmp.masks[b])
            lines += ["", f"## {cmp.names[a]} vs {cmp.names[b]}: {len(diff)} slots differ", ""]
            lines += [f"- {space.slots[d].label}" for d in diff] or ["- none"]
    rec.log("compare/robots", rr.TextDocument("\n".join(lines), media_type=rr.MediaType.MARKDOWN), static=True)


def compare_blueprint():
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.TensorView(origin=COMPARE_ENTITY, name="action-mask Hamming distance"),
            rrb.TextDocumentView(origin="compare/robots", name="robots"),
        ),
        collapse_panels=False,
    )


def save_heatmap_png(cmp: Comparison, path: str | Path) -> Path:
    """Heat map of the Hamming matrix: robot names on both axes, the distance in every cell."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    n = len(cmp.names)
    size = max(4.0, 1.2 * n + 2.5)
    fig, ax = plt.subplots(figsize=(size + 1.5, size))
    im = ax.imshow(cmp.hamming, cmap="viridis", vmin=0, vmax=max(1, int(cmp.hamming.max(initial=0))))
    ax.set_xticks(range(n), labels=cmp.names, rotation=30, ha="right")
    ax.set_yticks(range(n), labels=cmp.names)
    peak = cmp.hamming.max(initial=0)
    for a in range(n):
        for b in range(n):
            v = int(cmp.hamming[a, b])
            ax.text(b, a, str(v), ha="center", va="center", color="black" if v > peak / 2 else "white", fontsize=12)
    ax.set_title("action-mask Hamming distance")
    fig.colorbar(im, ax=ax, label="differing action slots")
    fig.tight_layout()
    fig.savefig(path, format="png", dpi=100)
    plt.close(fig)
    return path


def compare_datasets(
    roots: Iterable[str | Path],
    *,
    png: str | Path | None = None,
    save: str | Path | None = None,
    spawn: bool = False,
    serve: bool = False,
    grpc_port: int | None = None,
) -> tuple[Comparison, Any, str | None]:
    """Compare action masks; log to Rerun (when a sink is given) and/or save the PNG heat map."""
    cmp = compare_action_masks(roots)
    if png:
        save_heatmap_png(cmp, png)
    rec, url = None, None
    if save or spawn or serve:
        import rerun as rr

        rec = rr.RecordingStream(APP_ID, recording_id="compare")
        bp = compare_blueprint()
        if save:
            Path(save).parent.mkdir(parents=True, exist_ok=True)
            rec.save(save, default_blueprint=bp)
        elif spawn:
            rec.spawn(default_blueprint=bp)
        else:
            url = rec.serve_grpc(grpc_port=grpc_port, default_blueprint=bp)
        log_compare(rec, cmp)
        rec.flush()
        if save:
            rec.disconnect()
    return cmp, rec, url
