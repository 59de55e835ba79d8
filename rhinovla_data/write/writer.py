"""The LeRobot v3.0 writer of the slot contract (SPEC section 3), through the lerobot package.

    with SlotDatasetWriter(out_dir, mapping) as w:
        for ep in episodes:
            try:
                w.write(ep)
            except EpisodeError as err:
                w.quarantine(err)
    summary = w.summary

Per-frame features (the contract): `observation.state` (72,) float32, `action` (72,) float32,
`mask.state` / `mask.action` (72,) bool, `instance_id` int64,
`observation.images.{role}_{modality}` videos (rgb: (H, W, 3) uint8; depth: (H, W, 1) uint16 mm).
Sidecar `meta/rhinovla.json` and `meta/quarantine.json` are written at the end.

Output is atomic: everything is written into a hidden sibling directory and renamed onto
OUT_DIR only when complete, so a killed run never leaves a half dataset under OUT_DIR, and
`overwrite=True` replaces an existing OUT_DIR only once the new one is finished.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import shutil
import threading
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from rhinovla_data.contract.atomic import staging_dir, swap_into_place
from rhinovla_data.contract.manifest import write_manifest
from rhinovla_data.contract.columns import ACTION, ACTION_MASK, DEPTH_UNIT, INSTANCE_ID, STATE, STATE_MASK
from rhinovla_data.contract.errors import EpisodeError, RhinoVLAError
from rhinovla_data.contract.mapping import RobotMapping, ViewSpec, get_robot_mapping, mapping_from_text, robot_mappings
from rhinovla_data.contract.schema import SLOT_DIM, file_sha256, slot_space, view_registry
from rhinovla_data.contract.sidecar import (
    EPISODES,
    QUARANTINE,
    SIDECAR,
    SIDECAR_FORMAT,
    Quarantined,
    SidecarError,
    read_episodes,
    read_quarantine,
    write_episodes,
    write_quarantine,
    write_sidecar_doc,
)
from rhinovla_data.sources.frames import Checked, FrameSourceError, Probe, Resized, VideoFile
from rhinovla_data.sources.media import depth_encoder, quiet_media_logs, rgb_encoder, video_backend
from rhinovla_data.write import language
from rhinovla_data.write.encoding import ConversionEncoder, RemuxError, StreamSignature, check_remuxable, mark_stream_copied
from rhinovla_data.write.episode import SlotEpisode, View
from rhinovla_data.write.language import read_subtasks
from rhinovla_data.check.stats import dataset_norm_stats, sidecar_stats, write_masked_lerobot_stats
from rhinovla_data.write.summary import WriteSummary
from rhinovla_data.check.validate import require_valid

log = logging.getLogger(__name__)

EXPECTED_DTYPE = {"rgb": ("uint8", 3), "depth": ("uint16", 1), "rgbd": ("uint16", 4)}


WRITERS = ("file", "lerobot")  # SlotDatasetWriter engines (--writer)
SKIP_NOOP_IMAGE_EMBEDDING = True  # False runs lerobot's own path (tests compare both)


@contextlib.contextmanager
def _no_noop_image_embedding():
    """Skip lerobot's per-row `embed_images` pass when no feature is an image.

    lerobot runs `dataset.map(embed_table_storage)` row by row on every episode before writing
    its parquet; with no `image` features it changes nothing but costs ~half of a whole
    episode write. Our datasets store cameras as videos, so the pass is skipped; the parquet
    bytes are identical (tests/rhinovla_data/write/test_shards.py compares them with lerobot's own path).
    """
    import datasets
    import lerobot.datasets.dataset_writer as dw

    if not SKIP_NOOP_IMAGE_EMBEDDING:
        yield
        return
    original = dw.embed_images

    def embed_if_images(dataset):
        has_images = any(isinstance(f, datasets.Image) for f in dataset.features.values())
        return original(dataset) if has_images else dataset

    dw.embed_images = embed_if_images
    try:
        yield
    finally:
        dw.embed_images = original


@contextlib.contextmanager
def _masked_episode_stats():
    """lerobot's save_episode with state / action episode statistics mask-aware, as the
    file-level writer computes them (write/episode_stats.py `mask_aware`)."""
    import lerobot.datasets.dataset_writer as dw

    from rhinovla_data.write.episode_stats import mask_aware

    original = dw.compute_episode_stats

    def masked(episode_data, features, *args, **kwargs):
        return mask_aware(original(episode_data, features, *args, **kwargs), episode_data)

    dw.compute_episode_stats = masked
    try:
        yield
    finally:
        dw.compute_episode_stats = original


def provenance(mapping: RobotMapping) -> dict[str, Any]:
    """The `info` of the instance_id feature: which robot mapping and slot schema wrote the dataset.

    Besides the robot, file name and sha256: the file's absolute path and its whole text (a robot
    YAML is a few KB), so `rebuild_sidecar` needs neither the file nor a shipped robot of that name
    (a user's own YAML, or a shipped one changed since), and the text's sha256 proves it is the one."""
    path = Path(mapping.path)
    out = {
        "rhinovla.robot": mapping.robot,
        "rhinovla.instance_id": mapping.instance_id,
        "rhinovla.mapping_file": path.name,
        "rhinovla.mapping_sha256": mapping.sha256,
        "rhinovla.slot_schema_version": slot_space().version,
    }
    if path.is_file():
        out["rhinovla.mapping_path"] = str(path.absolute())
        out["rhinovla.mapping_yaml"] = path.read_bytes().decode("utf-8")  # the exact bytes: sha256 of its UTF-8 is mapping_sha256
    return out


def recorded_mapping(info_path: Path, prov: dict[str, Any], robot: str | None = None) -> RobotMapping:
    """The robot mapping that wrote a dataset, from info.json's provenance `prov` (see `provenance`).

    `robot` (a shipped name or a YAML path, from --robot) must have the recorded sha256. Without
    it: the recorded YAML text (its sha256 checked), else, for datasets converted before the text
    was recorded, a shipped robot or the recorded path, if its sha256 still matches. Anything else
    raises RhinoVLAError naming the fix."""
    want, name, file = prov.get("rhinovla.mapping_sha256"), prov.get("rhinovla.robot"), prov.get("rhinovla.mapping_file")
    where = f"{info_path}: features.{INSTANCE_ID}.info"
    if robot:
        try:
            mapping = get_robot_mapping(robot)
        except KeyError as err:
            raise RhinoVLAError(f"--robot {robot}: {err.args[0]}") from err
        if want and mapping.sha256 != want:
            raise RhinoVLAError(
                f"{where}: written with {file} sha256 {want[:12]}..., but {mapping.path} has {mapping.sha256[:12]}... (rule: statistics "
                f"and view map come from the mapping that wrote the data; pass --robot with that file"
                + (", or no --robot: info.json records its text)" if prov.get("rhinovla.mapping_yaml") else ")"))
        return mapping
    if not name:
        raise RhinoVLAError(f"{where} records no robot mapping (datasets converted before it was recorded); pass --robot NAME|FILE.yaml")
    text, path = prov.get("rhinovla.mapping_yaml"), prov.get("rhinovla.mapping_path")
    if isinstance(text, str):
        import hashlib

        got = hashlib.sha256(text.encode("utf-8")).hexdigest()
        if want and got != want:
            raise RhinoVLAError(f"{where}.rhinovla.mapping_yaml: sha256 {got[:12]}... != rhinovla.mapping_sha256 {want[:12]}... "
                                f"(the recorded mapping was edited); pass --robot with the file that converted the dataset")
        if path and Path(path).is_file() and file_sha256(Path(path)) != want:
            log.warning("%s changed since the dataset was converted; rebuilding with the mapping recorded in %s", path, info_path)
        return mapping_from_text(text, path or str(file or f"{name}.yaml"))
    candidates = [c for c in (path,) if c and Path(c).is_file()]
    shipped = robot_mappings().get(name)
    if shipped is not None:
        candidates.insert(0, shipped.path)
    for c in candidates:
        if not want or file_sha256(Path(c)) == want:
            return get_robot_mapping(str(c)) if c != getattr(shipped, "path", None) else shipped
    sha = f" sha256 {want[:12]}..." if want else ""
    if shipped is not None:
        why = f"schemas/robots/{Path(shipped.path).name} changed since the dataset was converted"
    else:
        why = f"{name!r} is not a shipped robot (a user's own mapping file)"
    raise RhinoVLAError(f"{where} records robot {name!r} ({file}{sha}) but not the mapping's text (converted before it was "
                        f"recorded), and {why}: pass --robot /path/to/{file or name + '.yaml'} (the file that converted it)")


def contract_features(mapping: RobotMapping, probes: dict[str, Probe]) -> dict[str, dict]:
    """LeRobot feature spec of a dataset for this robot; `probes` gives each view's frame size."""
    names = [s.name for s in slot_space().slots]
    feats: dict[str, dict] = {
        STATE: {"dtype": "float32", "shape": (SLOT_DIM,), "names": names},
        STATE_MASK: {"dtype": "bool", "shape": (SLOT_DIM,), "names": names},
        ACTION: {"dtype": "float32", "shape": (SLOT_DIM,), "names": names},
        ACTION_MASK: {"dtype": "bool", "shape": (SLOT_DIM,), "names": names},
        # what must survive lerobot's edit tools (they keep features, fps and robot_type, drop our
        # sidecar): enough to rebuild meta/rhinovla.json with `rhinovla-stats DIR --rebuild`
        INSTANCE_ID: {"dtype": "int64", "shape": (1,), "names": None, "info": provenance(mapping)},
    }
    for view in mapping.views:
        p = probes[view.key]
        ft: dict[str, Any] = {"dtype": "video", "shape": (p.height, p.width, p.channels), "names": ["height", "width", "channels"]}
        if view.modality == "depth":
            ft["info"] = {"is_depth_map": True, "depth_unit": DEPTH_UNIT}  # uint16 frames in millimetres
        feats[view.key] = ft
    return feats


def write_sidecar(
    root: Path, mapping: RobotMapping, episodes: Iterable[dict[str, Any]] | int, quarantined: int, lerobot_stats: dict | None = None,
    norm_stats: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Write `meta/rhinovla.json` and its episodes file (streamed from `episodes`, in episode order)
    for a finalized dataset at `root`; returns the sidecar document.

    Active slots and the masked statistics are computed from the written data, so the sidecar
    always describes exactly what is on disk; the same pass makes lerobot's own meta/stats.json
    mask-aware for state and action (SPEC section 3). `lerobot_stats`: lerobot's stats.json
    document when the writer has not written it (it is written once, here). A parallel merge
    passes `norm_stats` (check.stats.dataset_norm_stats of the data, computed by its workers: the
    same numbers) and `episodes` as the number of entries it already wrote into the episodes file.
    """
    space, registry = slot_space(), view_registry()
    info = json.loads((Path(root) / "meta" / "info.json").read_text())
    full = norm_stats if norm_stats is not None else dataset_norm_stats(Path(root))
    write_masked_lerobot_stats(Path(root), full, base=lerobot_stats)
    stats = sidecar_stats(full)
    n_episodes = episodes if isinstance(episodes, int) else write_episodes(root, episodes)
    doc = {
        "format": SIDECAR_FORMAT,
        "slot_schema_version": space.version,
        "slot_schema_sha256": space.sha256,
        "view_registry_version": registry.version,
        "robot": mapping.robot,
        "instance_id": mapping.instance_id,
        "converter": mapping.converter,
        "fps": mapping.fps,
        "view_map": {
            v.key: {"camera": v.camera, "source": v.source, "role": v.role, "modality": v.modality}
            for v in mapping.views
            if v.key in info["features"]
        },
        "prompt_template": {"header": registry.header, "view_line": registry.view_line, "image_token": registry.image_token},
        "mapping": {"file": Path(mapping.path).name, "sha256": mapping.sha256, "document": mapping.document},
        "active_state_slots": [d for d, c in enumerate(stats["state"]["count"]) if c],
        "active_action_slots": [d for d, c in enumerate(stats["action"]["count"]) if c],
        "norm_stats": {str(mapping.instance_id): stats},
        "episodes_file": EPISODES,
        "episode_count": n_episodes,
        "quarantined": quarantined,
    }
    write_sidecar_doc(root, doc)
    return doc


def rebuild_sidecar(root: str | Path, robot: str | None = None) -> dict[str, Any]:
    """Rebuild meta/rhinovla.json from the data and the provenance recorded in meta/info.json.

    For datasets that lerobot's edit tools (delete episodes, split, merge) rewrote: they keep
    info.json's features but drop our sidecar. The robot mapping is the one recorded in
    `features.instance_id.info` (`recorded_mapping`; `robot`, a name or YAML path, must match its sha256).
    Per-episode entries of an existing sidecar with the same episode count are kept; otherwise
    source ids are gone with the edit and are recorded as unknown.
    """
    import pyarrow.parquet as pq

    root = Path(root)
    info_path = root / "meta" / "info.json"
    info = json.loads(info_path.read_text(encoding="utf-8"))
    prov = (info["features"].get(INSTANCE_ID) or {}).get("info") or {}
    mapping = recorded_mapping(info_path, prov, robot)
    rows = []
    for f in sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet")):
        rows += pq.read_table(f, columns=["episode_index", "length", "tasks"]).to_pylist()
    rows.sort(key=lambda r: r["episode_index"])
    old = (root / SIDECAR).is_file() and json.loads((root / SIDECAR).read_text(encoding="utf-8"))
    try:
        kept = read_episodes(root, old) if old else []
    except SidecarError:
        kept = []
    if kept and len(kept) == len(rows):
        episodes = kept
    else:
        subtasks = read_subtasks(root, int(info["fps"]), {r["episode_index"]: int(r["length"]) for r in rows})
        episodes = [
            {"episode_index": r["episode_index"], "source": None, "length": int(r["length"]), "task": (r["tasks"] or [""])[0],
             "subtasks": subtasks.get(r["episode_index"], []),
             "warnings": ["source id unknown: the sidecar was rebuilt after a lerobot edit"], "fields": {}}
            for r in rows
        ]
    if old:
        quarantined = old.get("quarantined", 0)
    else:  # the sidecar is gone; a quarantine list kept beside it still counts
        quarantined = len(read_quarantine(root)) if (root / QUARANTINE).is_file() else 0
    return write_sidecar(root, mapping, episodes, quarantined)


class SlotDatasetWriter:
    def __init__(
        self,
        out_dir: str | Path,
        mapping: RobotMapping,
        *,
        overwrite: bool = False,
        repo_id: str | None = None,
        reencode: bool = False,
        engine: str = "file",
    ):
        """reencode: decode and re-encode every view even when its source mp4 could be stream-copied.
        engine: one of WRITERS; "file" writes every file of the dataset once (write/file_writer.py),
        "lerobot" saves each episode through lerobot's LeRobotDataset.save_episode."""
        if engine not in WRITERS:
            raise RhinoVLAError(f"unknown writer {engine!r}; known: {', '.join(WRITERS)}")
        self.out_dir = Path(out_dir).absolute()
        self.reencode = reencode
        self.engine = engine
        self._signatures: dict[str, StreamSignature] = {}  # view -> stream of its copied episodes
        self._copied_views: set[str] = set()
        self.mapping = mapping
        self.overwrite = overwrite
        self.repo_id = repo_id or f"rhinovla/{mapping.robot}"
        self._tmp = staging_dir(self.out_dir)
        self._ds = None  # LeRobotDataset or FileLevelDataset, created on the first valid episode (frame sizes come from it)
        self._features: dict[str, dict] | None = None
        self._episodes: list[dict[str, Any]] = []
        self._anticipation = threading.Lock()  # `anticipate` runs on the load thread
        self._copyable: frozenset[str] | None = None  # the views copied so far or planned: what a coming episode may copy
        self._writing: SlotEpisode | None = None
        # before the dataset exists: the first episode's copy checks start as soon as it is loaded
        self._encoder = ConversionEncoder(mapping.fps, depth_encoder=depth_encoder())
        self.summary = WriteSummary(out_dir=str(self.out_dir), robot=mapping.robot)
        self._t0 = 0.0

    # -- lifecycle -------------------------------------------------------------------------
    def __enter__(self) -> SlotDatasetWriter:
        if self.out_dir.exists() and not self.overwrite:
            raise RhinoVLAError(f"{self.out_dir}: output exists; refusing to write over it (pass --overwrite to replace it)")
        try:
            self.out_dir.parent.mkdir(parents=True, exist_ok=True)
            probe = staging_dir(self.out_dir, "write-test")
            probe.touch()
            probe.unlink()
        except OSError as err:
            raise RhinoVLAError(f"{self.out_dir.parent}: cannot write output here ({err.strerror})") from err
        quiet_media_logs()
        self._t0 = time.perf_counter()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self._finish()
            return
        if hasattr(self._ds, "abort"):  # the file-level writer's open data and video files
            with contextlib.suppress(Exception):  # the error that stopped the run is what the user must see
                self._ds.abort()
        shutil.rmtree(self._tmp, ignore_errors=True)

    # -- episodes --------------------------------------------------------------------------
    def quarantine(self, err: EpisodeError) -> None:
        self.summary.quarantined.append(Quarantined(err.episode, err.file, err.reasons))
        log.debug("quarantined %s", err)

    def _check_views(self, ep: SlotEpisode) -> dict[str, Probe]:
        """Probe every view of the episode (frame count, dtype, size) before anything is written.

        A view whose frame size differs from the dataset's (the view's declared `size`, else the
        first episode's) is resized to it with a warning (`ep.views` gets the resized source).
        """
        reasons, probes = [], {}
        have = {v.spec.key for v in ep.views}
        for spec in self.mapping.views:
            if spec.key not in have:
                why = "optional view missing in this episode (it is in others)" if not spec.required else "source missing"
                reasons.append(f"view {spec.key} (camera {spec.camera}): {why}")
        for k, view in enumerate(ep.views):
            try:
                p = view.source.probe()
            except FrameSourceError as err:
                reasons.append(str(err))
                continue
            want_dtype, want_ch = EXPECTED_DTYPE[view.spec.modality]
            if (p.dtype, p.channels) != (want_dtype, want_ch):
                reasons.append(
                    f"{view.source.path}: {p.channels}-channel {p.dtype} frames, a {view.spec.modality} view needs {want_ch}-channel {want_dtype}"
                )
            if p.n_frames != ep.n_frames:
                reasons.append(
                    f"{view.source.path}: frame count mismatch: video has {p.n_frames} frames, proprio has {ep.n_frames}"
                )
            if p.fps is not None and abs(p.fps - self.mapping.fps) > 0.01 * self.mapping.fps:
                reasons.append(
                    f"{view.source.path}: video runs at {p.fps:g} fps, the dataset is {self.mapping.fps} fps (rule: a view's frames "
                    "are the episode's frames; re-encoding would re-time them)"
                )
            if not isinstance(view.source, VideoFile):  # (a VideoFile checks its own frames; it may be stream-copied)
                view = ep.views[k] = View(view.spec, Checked(view.source, p))  # every frame as probed, or refused
            target = self._view_size(view.spec, p)
            if (p.height, p.width) != target:
                ep.views[k] = View(view.spec, Resized(view.source, *target))
                ep.warnings.append(
                    f"{view.source.path}: frame size {p.height}x{p.width} differs from the dataset's {target[0]}x{target[1]} "
                    f"for view {view.spec.key} ({'declared size' if view.spec.size and not view.spec.size_pinned else 'first episode'}): resized (re-encoded)"
                )
                p = dataclasses.replace(p, height=target[0], width=target[1])
            probes[view.spec.key] = p
        if reasons:
            raise EpisodeError(ep.source_id, reasons, file=ep.source_file)
        return probes

    def _view_size(self, spec: ViewSpec, probe: Probe) -> tuple[int, int]:
        """(height, width) of a view in this dataset: declared, else fixed by the first episode."""
        if spec.size:
            return spec.size
        if self._features is not None:
            h, w, _ = self._features[spec.key]["shape"]
            return int(h), int(w)
        return probe.height, probe.width

    def _dataset(self, probes: dict[str, Probe]):
        if self._ds is None and self.engine == "file":  # lerobot's format without importing lerobot (write/lerobot_format.py)
            from rhinovla_data.write.file_writer import FileLevelDataset

            self._features = contract_features(self.mapping, probes)
            encoders = {k: depth_encoder() if ft.get("info", {}).get("is_depth_map") else rgb_encoder()
                        for k, ft in self._features.items() if ft["dtype"] == "video"}
            types = language.arrow_types()
            self._ds = FileLevelDataset(
                self._tmp, self.repo_id, self.mapping.fps, self._features, self.mapping.robot, encoders,
                frame_columns={n: (ft, types[n]) for n, ft in language.FEATURES.items()},  # written with the data, not after
            )
            self._encoder.copy_in_place = True  # copied views are muxed from their source, once per dataset file
        if self._ds is None:
            from lerobot.datasets.lerobot_dataset import LeRobotDataset

            self._features = contract_features(self.mapping, probes)
            self._ds = LeRobotDataset.create(
                self.repo_id,
                fps=self.mapping.fps,
                features=self._features,
                root=self._tmp,
                robot_type=self.mapping.robot,
                use_videos=True,
                depth_encoder=depth_encoder().to_lerobot(),
                video_backend=video_backend(),
            )
            # lerobot's writer runs its streaming path with our encoder: no dropped frames, stream copy
            self._ds.writer._streaming_encoder = self._encoder
        return self._ds

    def _plan_copies(self, ep: SlotEpisode) -> dict[str, str]:
        """Views of this episode whose source mp4 is copied as is (the rest are encoded).

        A view with a declared `size` is always encoded: its episodes may come at other sizes
        (resized), and one dataset view cannot hold both copied and encoded streams. A view whose
        first episode was copied can only take copies: an episode of it that must be re-encoded
        (resized, cut) is quarantined, naming the fix.
        """
        if self.reencode:
            return {}
        plan = {}
        for view in ep.views:
            key = view.spec.key
            if not view.spec.copyable or view.spec.modality != "rgb":
                continue
            if not isinstance(view.source, VideoFile):
                if key in self._copied_views:
                    raise EpisodeError(ep.source_id, [
                        f"{view.source.path}: view {key} of this dataset holds stream-copied video, and this episode's frames must "
                        f"be re-encoded ({type(getattr(view.source, 'inner', view.source) if isinstance(view.source, Checked) else view.source).__name__.lower()}); they cannot join it (fix: declare `size:` for the view "
                        f"in {Path(self.mapping.path).name}, or convert with --reencode)"], file=ep.source_file)
                continue
            if self._ds is not None and self._ds.meta.total_episodes > 0 and key not in self._copied_views:
                continue  # the dataset's first episode encoded this view; keep encoding it
            try:
                sig = check_remuxable(view.source.path, self.mapping.fps, ep.n_frames, self._signatures.get(key))
            except RemuxError as err:
                if key in self._copied_views:  # the shared mp4 holds copied streams: they must match
                    raise EpisodeError(ep.source_id, [str(err)], file=ep.source_file) from err
                continue
            plan[key] = view.source.path
            self._signatures.setdefault(key, sig)
        return plan

    def anticipate(self, ep: SlotEpisode) -> None:
        """A coming episode (just loaded, any thread): start the decoding checks of the mp4s it may
        copy (the views this dataset copies; before the first plan, every view that may be copied),
        so they run while the episodes before it are saved. Speculative: `write` plans the copies
        for real and uses the checks of the views it copies (the others finish unread)."""
        if self.reencode or ep.n_frames == 0:
            return
        with self._anticipation:
            copyable = self._copyable
        sources = {v.spec.key: v.source.path for v in ep.views
                   if v.spec.modality == "rgb" and isinstance(v.source, VideoFile)
                   and (v.spec.key in copyable if copyable is not None else v.spec.copyable)}
        if sources:
            self._encoder.anticipate(ep.source_id, sources, ep.n_frames)

    def _planned(self, copies: dict[str, str]) -> None:
        """This episode's copies are planned: the views an episode after it may copy are known."""
        with self._anticipation:
            self._copyable = frozenset(self._copied_views | set(copies))

    def write(self, ep: SlotEpisode) -> int:
        """Append one episode; returns its episode_index. Raises EpisodeError (nothing written) on bad views."""
        if ep.n_frames == 0:
            raise EpisodeError(ep.source_id, ["episode has 0 frames"], file=ep.source_file)
        probes = self._check_views(ep)
        ds = self._dataset(probes)
        copies = self._plan_copies(ep)
        a = ep.arrays
        n = ep.n_frames
        video_keys = list(ds.meta.video_keys)
        buf = ds.writer._create_episode_buffer() if self.engine == "lerobot" else {}
        buf.update(
            {
                "size": n,
                "task": [ep.task] * n,
                "frame_index": list(range(n)),
                "timestamp": [i / ds.meta.fps for i in range(n)],
                STATE: a.state,
                STATE_MASK: a.state_mask,
                ACTION: a.action,
                ACTION_MASK: a.action_mask,
                INSTANCE_ID: np.full((n, 1), self.mapping.instance_id, dtype=np.int64),
                **{k: [None] * n for k in video_keys},
            }
        )
        self._encoder.remux_next(copies, n, ep.source_id)
        self._writing = ep
        self._planned(copies)
        self._encoder.start_episode(video_keys=video_keys, temp_dir=self._tmp, depth_video_keys=list(ds.meta.depth_keys))
        try:
            # frames of all encoded views in lockstep, so every view's encoder thread stays busy
            iters = {v.spec.key: iter(v.source.frames()) for v in ep.views if v.spec.key not in copies}
            for i in range(n):
                for key, it in iters.items():
                    img = next(it, None)
                    if img is None:
                        raise FrameSourceError(f"view {key}: source ended at frame {i} of {n}")
                    self._encoder.feed_frame(key, img)
            for key, it in iters.items():
                if next(it, None) is not None:
                    raise FrameSourceError(f"view {key}: source has more than {n} frames")
            columns = {k: buf[k] for k in (STATE, STATE_MASK, ACTION, ACTION_MASK, INSTANCE_ID)}
            prepared = None
            if self.engine != "lerobot":  # the file-level writer: its columns and their stats, while the copies are checked
                columns.update(language.episode_columns([s.as_dict() for s in ep.subtasks], n, ds.meta.fps))
                prepared = ds.prepare(n, buf["task"], columns)
            problems = self._encoder.verify_copies()  # every copied frame decodes, before anything is saved
            if problems:
                raise FrameSourceError("; ".join(problems))
            if self.engine == "lerobot":
                with _no_noop_image_embedding(), _masked_episode_stats():
                    ds.save_episode(episode_data=buf)
            else:
                finished = self._encoder.finish_episode()
                videos = {k: (path, stats, k not in copies, self._encoder.demuxed.get(k)) for k, (path, stats) in finished.items()}
                ds.add_episode(n, buf["task"], columns, videos, prepared=prepared)
        except FrameSourceError as err:
            self._encoder.cancel_episode()
            raise EpisodeError(ep.source_id, [str(err)], file=ep.source_file) from err
        self._copied_views |= set(copies)
        index = len(self._episodes)
        self._episodes.append(
            {
                "episode_index": index,
                "source": ep.source_id,
                "length": ep.n_frames,
                "task": ep.task,
                "subtasks": [s.as_dict() for s in ep.subtasks],
                "warnings": ep.warnings + a.warnings,
                "fields": a.sources,
                **({"checks": a.checks} if a.checks else {}),
                **({"metadata": ep.metadata} if ep.metadata else {}),
            }
        )
        self.summary.episodes += 1
        self.summary.frames += ep.n_frames
        self.summary.warnings += len(ep.warnings) + len(a.warnings)
        return index

    # -- finish ----------------------------------------------------------------------------
    def _finish(self) -> None:
        s = self.summary
        if self._ds is not None and not self._episodes:  # it began episodes and quarantined every one
            if hasattr(self._ds, "abort"):
                self._ds.abort()
            self._ds = None
            shutil.rmtree(self._tmp, ignore_errors=True)  # a dataset of no episode is not written
            self._tmp.mkdir(parents=True)
        if self._ds is not None:
            base = norm = None
            if self.engine == "lerobot":
                self._ds.finalize()
                if self._copied_views:
                    mark_stream_copied(self._tmp / "meta" / "info.json", sorted(self._copied_views))
            else:  # info.json and stats.json written once
                self._ds.finalize(copied=sorted(self._copied_views), write_stats=False)
                base, norm = self._ds.stats_document(), self._ds.norm_stats()
            sidecar = write_sidecar(self._tmp, self.mapping, self._episodes, len(s.quarantined), lerobot_stats=base, norm_stats=norm)
            s.active_state_slots = sidecar["active_state_slots"]
            s.active_action_slots = sidecar["active_action_slots"]
        write_quarantine(self._tmp, s.quarantined)
        write_manifest(self._tmp)  # last: every file's size and sha256 as finished (a shard's too: --resume checks it)
        if self._ds is None and self.out_dir.exists():
            # Nothing converted: never replace an existing dataset with an empty one.
            log.error("no episode converted; %s left unchanged", self.out_dir)
            shutil.rmtree(self._tmp, ignore_errors=True)
            s.seconds = time.perf_counter() - self._t0
            return
        s.validation = require_valid(self._tmp, self.out_dir)  # an existing OUT_DIR is replaced only by a valid dataset
        swap_into_place(self._tmp, self.out_dir)  # with overwrite: the old one goes only now
        s.seconds = time.perf_counter() - self._t0
