"""Look at a converted dataset in Rerun: views, active state/action slots, masks, task text.

    info = open_dataset("out/g1")                      # sidecar checks (errors raise RhinoVLAError)
    data = load_episode(info, 0)                       # arrays + decoded frames of one episode
    rec = episode_recording(info, data)                # a rerun.RecordingStream, nothing logged yet
    rec.save("ep0.rrd", default_blueprint=episode_blueprint(info, data))
    log_episode(rec, info, data)

One Rerun **recording per episode** (application id `rhinovla-inspect`, recording id
`{robot}/{dataset dir}/episode_{N}`), so every episode has the same entity paths and the same
blueprint; the viewer's recording list switches between episodes. Entity paths of a recording:

    views/{role}_{modality}          one image per frame (depth: DepthImage, meter=1000 -> mm)
    views/{role}_{modality}/label    static TextDocument with the View Registry tag `[role | modality]`
    state/{group}/{slot name}        Scalars, ACTIVE slots only (mask true in >= 1 frame), named
    action/{group}/{slot name}       by the slot label (`D14 gripper_0 closed_ratio`); masked frames
                                     are not logged, so they show as gaps
    masks/state, masks/action        static Tensor (72, T) uint8 0/1, dims (slot, frame)
    summary                          static TextDocument (markdown): robot, source, active slots
    task, subtasks                   TextLog at frame 0 / at each sub-task's start frame

Timelines: `frame` (sequence = frame_index) and `time` (duration, seconds = lerobot timestamp).

`compare_action_masks` computes the pairwise Hamming distances between the union action masks
of several datasets (one per robot); `log_compare` logs it at `compare/action_mask_hamming`
and `save_heatmap_png` draws it with matplotlib.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from rhinovla_data.contract.errors import RhinoVLAError
from rhinovla_data.contract.files import read_vector_columns
from rhinovla_data.contract.schema import SLOT_DIM, slot_space
from rhinovla_data.contract.sidecar import SIDECAR, read_sidecar

APP_ID = "rhinovla-inspect"
COMPARE_ENTITY = "compare/action_mask_hamming"


# -- dataset access ---------------------------------------------------------------------------


@dataclass(frozen=True)
class DatasetInfo:
    root: Path
    sidecar: dict[str, Any]

    @property
    def robot(self) -> str:
        return str(self.sidecar.get("robot", self.root.name))

    @property
    def episodes(self) -> list[dict[str, Any]]:
        return list(self.sidecar.get("episodes", []))

    @property
    def num_episodes(self) -> int:
        return len(self.episodes)

    @property
    def fps(self) -> float:
        return float(self.sidecar.get("fps") or 30)

    def view_keys(self) -> list[str]:
        """Video feature keys of the views, in sidecar order."""
        return list(self.sidecar.get("view_map", {}))

    def view(self, key: str) -> tuple[str, str]:
        v = self.sidecar["view_map"][key]
        return v["role"], v["modality"]


def open_dataset(root: str | Path) -> DatasetInfo:
    """Read and check the sidecar of a dataset written by rhinovla-convert."""
    root = Path(root)
    path = root / SIDECAR
    sidecar = read_sidecar(root, rule="rhinovla-inspect opens datasets written by rhinovla-convert")
    known = slot_space().version
    version = sidecar.get("slot_schema_version")
    if version != known:
        raise RhinoVLAError(f"{path}: schema version {version} not known, this toolkit knows {known}")
    return DatasetInfo(root=root, sidecar=sidecar)


def check_episode(info: DatasetInfo, index: int) -> None:
    n = info.num_episodes
    if not 0 <= index < n:
        valid = f"0..{n - 1}" if n else "none, the dataset has no episodes"
        raise RhinoVLAError(f"{info.root}: episode {index} out of range; valid episode indices: {valid}")


@dataclass
class EpisodeData:
    index: int
    source: str
    task: str
    subtasks: list[dict[str, Any]]
    warnings: list[str]
    frame_index: np.ndarray  # (T,) int64
    time_s: np.ndarray  # (T,) float64 seconds
    state: np.ndarray  # (T, 72) float32
    state_mask: np.ndarray  # (T, 72) bool
    action: np.ndarray  # (T, 72) float32
    action_mask: np.ndarray  # (T, 72) bool
    frames: dict[str, list[np.ndarray]] = field(default_factory=dict)  # view key -> T images (HWC uint8 / HW uint16 mm)

    @property
    def length(self) -> int:
        return len(self.frame_index)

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


def _to_image(value: Any, modality: str) -> np.ndarray:
    """A decoded lerobot frame (C, H, W) -> HWC uint8 (rgb) or HW uint16 millimetres (depth)."""
    a = value.numpy() if hasattr(value, "numpy") else np.asarray(value)
    if a.ndim == 3 and a.shape[0] in (1, 3, 4) and a.shape[-1] not in (1, 3, 4):
        a = np.moveaxis(a, 0, -1)
    if modality == "depth":
        a = a[..., 0] if a.ndim == 3 else a
        return np.clip(np.rint(a), 0, 65535).astype(np.uint16)
    if a.dtype != np.uint8:
        a = np.clip(np.rint(a.astype(np.float32) * 255.0), 0, 255).astype(np.uint8)
    return a


def load_episode(info: DatasetInfo, index: int, *, ds: Any = None, progress: bool = False) -> EpisodeData:
    """Numeric columns and every decoded view frame of episode `index` (one pass over its frames)."""
    check_episode(info, index)
    ds = ds if ds is not None else open_lerobot(info)
    ep = ds.meta.episodes[index]
    lo, hi = int(ep["dataset_from_index"]), int(ep["dataset_to_index"])
    cols = ["observation.state", "observation.state_mask", "action", "action_mask", "frame_index", "timestamp"]
    rows = ds.hf_dataset.select(range(lo, hi)).with_format(None)
    arr = {c: np.asarray(rows[c]) for c in cols}
    side = info.episodes[index]
    data = EpisodeData(
        index=index,
        source=str(side.get("source", "")),
        task=str(side.get("task", "")),
        subtasks=list(side.get("subtasks", [])),
        warnings=list(side.get("warnings", [])),
        frame_index=arr["frame_index"].reshape(-1).astype(np.int64),
        time_s=arr["timestamp"].reshape(-1).astype(np.float64),
        state=arr["observation.state"].astype(np.float32).reshape(-1, SLOT_DIM),
        state_mask=arr["observation.state_mask"].astype(bool).reshape(-1, SLOT_DIM),
        action=arr["action"].astype(np.float32).reshape(-1, SLOT_DIM),
        action_mask=arr["action_mask"].astype(bool).reshape(-1, SLOT_DIM),
    )
    keys = [k for k in info.view_keys() if k in ds.meta.features]
    data.frames = {k: [] for k in keys}
    for r in tqdm(range(lo, hi), desc=f"episode {index}: frames", unit="frame", disable=not progress, leave=False):
        item = ds[r]
        for k in keys:
            data.frames[k].append(_to_image(item[k], info.view(k)[1]))
    return data


# -- rerun logging ----------------------------------------------------------------------------


def view_tag(role: str, modality: str) -> str:
    return f"[{role} | {modality}]"


def view_entity(role: str, modality: str) -> str:
    return f"views/{role}_{modality}"


def slot_entity(kind: str, index: int) -> str:
    """`state/grippers/gripper_0` for kind "state" and slot 14."""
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

    views = [rrb.Spatial2DView(origin=view_entity(*info.view(k)), name=view_tag(*info.view(k))) for k in data.frames]
    series = []
    for kind, active in (("state", data.active_state()), ("action", data.active_action())):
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
        f"- views: {', '.join(view_tag(*info.view(k)) for k in data.frames) or 'none'}",
    ]
    for kind, active in (("state", data.active_state()), ("action", data.active_action())):
        idx = np.flatnonzero(active)
        lines += ["", f"## active {kind} slots ({len(idx)} of {SLOT_DIM})", ""]
        lines += [f"- {space.slots[i].label}" for i in idx] or ["- none"]
    if data.warnings:
        lines += ["", "## warnings", ""] + [f"- {w}" for w in data.warnings]
    return "\n".join(lines)


def log_episode(rec: Any, info: DatasetInfo, data: EpisodeData, *, progress: bool = False) -> None:
    """Log one episode into `rec` (see the module docstring for the entity paths)."""
    import rerun as rr

    space = slot_space()
    rec.log("summary", rr.TextDocument(summary_markdown(info, data), media_type=rr.MediaType.MARKDOWN), static=True)
    for kind, mask in (("state", data.state_mask), ("action", data.action_mask)):
        rec.log(f"masks/{kind}", rr.Tensor(mask.T.astype(np.uint8), dim_names=["slot", "frame"]), static=True)
    for k in data.frames:
        role, modality = info.view(k)
        rec.log(f"{view_entity(role, modality)}/label", rr.TextDocument(view_tag(role, modality)), static=True)

    for t in tqdm(range(data.length), desc=f"episode {data.index}: log", unit="frame", disable=not progress, leave=False):
        _set_frame(rec, data.frame_index[t], data.time_s[t])
        for k, images in data.frames.items():
            role, modality = info.view(k)
            img = images[t]
            if modality == "depth":
                rec.log(view_entity(role, modality), rr.DepthImage(img, meter=1000.0))
            else:
                rec.log(view_entity(role, modality), rr.Image(img))

    for kind, values, mask in (("state", data.state, data.state_mask), ("action", data.action, data.action_mask)):
        for d in np.flatnonzero(mask.any(axis=0)):
            rows = np.flatnonzero(mask[:, d])
            path = slot_entity(kind, int(d))
            rec.log(path, rr.SeriesLines(names=space.slots[d].label), static=True)
            rec.send_columns(
                path,
                indexes=[
                    rr.TimeColumn("frame", sequence=data.frame_index[rows]),
                    rr.TimeColumn("time", duration=data.time_s[rows]),
                ],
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
            data = load_episode(info, i, ds=ds, progress=progress)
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
                EpisodeRow(i, data.source, data.length, len(data.frames), int(data.active_state().sum()), int(data.active_action().sum()), data.task)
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
    cols = read_vector_columns(Path(root), ["action_mask"])
    m = cols["action_mask"].astype(bool)
    if m.size == 0:
        return np.zeros(SLOT_DIM, dtype=bool)
    return m.reshape(-1, SLOT_DIM).any(axis=0)


def hamming_matrix(masks: np.ndarray) -> np.ndarray:
    m = np.asarray(masks, dtype=bool)
    return (m[:, None, :] != m[None, :, :]).sum(axis=-1).astype(np.int64)


def compare_action_masks(roots: Iterable[str | Path]) -> Comparison:
    infos = [open_dataset(r) for r in roots]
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
