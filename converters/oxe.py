"""Open X-Embodiment (OXE) joint-space subsets -> LeRobot v3.0 in the 72-D slot contract.

    rhinovla-convert oxe SRC --dataset NAME --out OUT

Two source formats, the same per-dataset mapping (`schemas/robots/oxe_<NAME>.yaml`):

* RLDS / TFDS TFRecord shards, read WITHOUT TensorFlow (rhinovla_data.sources.tfrecord). SRC is a TFDS
  version directory (`.../bridge_dataset/1.0.0` holding `features.json` and
  `<name>-<split>.tfrecord-NNNNN-of-MMMMM` shards), the dataset directory above one version
  directory, or a single shard (its `features.json` is looked for next to it). One record = one
  episode (a tf.train.Example whose per-step features are flattened as `steps/observation/<key>`,
  `steps/action`, ...); mapping fields name those keys (`steps/observation/state`,
  `steps/action/gripper_closedness_action`, `episode_metadata/...`).
* LeRobot datasets (v2.1 / v3.0, the hub ports of the same data), read with
  rhinovla_data.sources.lerobot.LeRobotSource. A mapping field is looked up under its own name
  first, then translated: `steps/observation/<k>` -> `observation.<k>`, `steps/<k>` -> `<k>`
  (so `steps/action` -> `action`); a view's `steps/observation/<k>` -> `observation.images.<k>`.
  The source's fps is used (a warning notes when it differs from the mapping's declared fps).

Per episode:
- task text: the first non-empty step of `steps/language_instruction`, else
  `steps/observation/natural_language_instruction` (the OXE-standardized datasets), else
  `steps/language_instruction_2` / `_3` (DROID); for LeRobot sources the episode's task. No
  task text quarantines the episode.
- cameras: JPEG / PNG bytes per step, decoded with cv2.imdecode (BGR -> RGB) by
  rhinovla_data.sources.images.EncodedImages after each image's header is checked (a declared
  size over the cap, other than features.json declares, or other than the first frame's: a
  decompression bomb is never decoded); a frame that does not decode, or is refused, quarantines
  the episode with the camera, frame and reason. A mapped camera
  whose sampled frames (first, middle, last) are all one flat colour is a placeholder (RLDS
  datasets store dummy images for absent cameras, e.g. BridgeData V2 `has_image_N = False`):
  the episode is quarantined (`blank_views="quarantine"`, the default) rather than written with
  black frames under a camera role; `blank_views="keep"` writes them anyway.
- a TFRecord shard with a damaged record (bad length / data CRC, truncation): that record and
  every record after it in the shard are quarantined with the reason (TFRecord has no resync
  marker, and a shard that is damaged once is not trusted after the damage); other shards convert.

The mapping is data: joint slices, gripper conventions and units are declared (and commented
with their provenance) in the YAML files. The readers are rhinovla_data.sources.tfrecord (the
shard scan: `tfrecord.scan`) and rhinovla_data.sources.lerobot; this module is mapping and glue.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from converters.registry import Invocation
from rhinovla_data.contract.errors import EpisodeError, RhinoVLAError
from rhinovla_data.contract.mapping import RobotMapping, get_robot_mapping, layout_problems
from rhinovla_data.contract.problems import check_selection
from rhinovla_data.sources.frames import FrameSourceError
from rhinovla_data.sources.images import EncodedImages
from rhinovla_data.sources.tfrecord import TFRecordError, flatten_features_json, parse_example, rlds_episode
from rhinovla_data.sources.tfrecord.scan import RecordRef, discover_rlds, features_of, find_rlds, read_record
from rhinovla_data.write.assemble import assemble
from rhinovla_data.write.lerobot_ingest import RESAMPLE_HELP, recorded_rows
from rhinovla_data.write.episode import SlotEpisode, View
from rhinovla_data.write.shards import RunOptions, convert_sharded
from rhinovla_data.write.summary import WriteSummary

log = logging.getLogger(__name__)

# --dataset NAME -> schemas/robots/oxe_<NAME>.yaml
DATASETS = (
    "austin_buds",
    "berkeley_autolab_ur5",
    "berkeley_fanuc",
    "berkeley_rpt",
    "bridge",
    "droid",
    "fmb",
    "iamlab_cmu_pickup_insert",
    "jaco_play",
    "kaist_nonprehensile",
    "roboset",
    "stanford_hydra",
    "toto",
    "utaustin_mutex",
    "viola",
)
ROBOTS = tuple(f"oxe_{d}" for d in DATASETS)
NAME = "oxe"
HELP = "Open X-Embodiment joint-space subsets: RLDS TFRecord shards (no TensorFlow) or their LeRobot ports"
SRC_HELP = "SRC (a TFDS version directory, a shard or a LeRobot dataset)"
TASK_FIELDS = (
    "language_instruction",
    "observation/natural_language_instruction",
    "language_instruction_2",
    "language_instruction_3",
)
BLANK_VIEWS = ("quarantine", "keep")


def dataset_mapping(dataset: str, robot: str | None = None) -> RobotMapping:
    """The mapping of an OXE dataset name (or an explicit mapping YAML). Unknown names list the known ones."""
    if robot:
        return get_robot_mapping(robot, NAME)
    if dataset not in DATASETS:
        raise RhinoVLAError(f"unknown OXE dataset {dataset!r}; known datasets: {', '.join(DATASETS)}")
    return get_robot_mapping(f"oxe_{dataset}")


def _describe(ref: Any) -> str:
    return ref.source_id


# -- RLDS episodes ------------------------------------------------------------------------


def _numeric(v: Any) -> np.ndarray | None:
    if isinstance(v, np.ndarray) and v.dtype.kind in "biuf":
        return v.astype(np.float64) if v.dtype.kind == "b" else v
    if isinstance(v, np.generic) and np.asarray(v).dtype.kind in "biuf":
        return np.asarray(v, dtype=np.float64).reshape(1)
    return None


def _first_text(values: Any) -> str:
    if isinstance(values, str):
        values = [values]
    if not isinstance(values, list):
        return ""
    for v in values:
        if isinstance(v, bytes):
            v = v.decode("utf-8", errors="replace")
        if isinstance(v, str) and v.strip():
            return " ".join(v.split())
    return ""


def _views(mapping: RobotMapping, images_of, n: int, where: str, blank_views: str, problems: list[str],
           declared: dict[str, tuple[int, int]] | None = None) -> list[View]:
    views = []
    for spec in mapping.views:
        images, label = images_of(spec.source)
        if images is None:
            problems.append(f"view {spec.key} (camera {spec.camera}): {label}")
            continue
        if len(images) != n:
            problems.append(f"view {spec.key}: {label} has {len(images)} images for {n} steps")
            continue
        src = EncodedImages(f"{where}:{label}", tuple(images), (declared or {}).get(spec.source))
        if blank_views == "quarantine" and n:
            try:
                blank = src.is_blank()
            except FrameSourceError as err:
                problems.append(str(err))
                continue
            if blank:
                problems.append(
                    f"view {spec.key} (camera {spec.camera}): {label} holds blank placeholder frames (one flat colour); "
                    "the dataset has no such camera in this episode (use --blank-views keep to write them anyway)"
                )
                continue
        views.append(View(spec, src))
    return views


@functools.lru_cache(maxsize=8)
def _image_sizes(features: str | None) -> dict[str, tuple[int, int]]:
    """(height, width) of every image feature features.json declares with a size (`steps/observation/image_0` -> (64, 64))."""
    flat = flatten_features_json(features_of(features)) if features else {}
    return {k: (int(f["shape"][0]), int(f["shape"][1])) for k, f in flat.items()
            if f["kind"] == "image" and f["shape"] and len(f["shape"]) >= 2 and all(int(d) > 0 for d in f["shape"][:2])}


def load_rlds_episode(features: str | None, ref: RecordRef, mapping: RobotMapping, blank_views: str = "quarantine") -> SlotEpisode:
    """Read one RLDS record into slot space. Raises EpisodeError listing every problem found."""
    sid = ref.source_id
    try:
        ep = rlds_episode(parse_example(read_record(ref)), features_of(features))
    except TFRecordError as err:
        raise EpisodeError(sid, [str(err)], file=ref.shard) from err
    except EpisodeError as err:
        raise EpisodeError(sid, err.reasons, file=ref.shard) from err
    steps, meta, n = ep["steps"], ep["episode_metadata"], int(ep["num_steps"])
    problems: list[str] = []
    if n == 0:
        raise EpisodeError(sid, ["episode has 0 steps"], file=ref.shard)

    def get(field: str) -> np.ndarray | None:
        if field.startswith("steps/"):
            return _numeric(steps.get(field[len("steps/"):]))
        if field.startswith("episode_metadata/"):
            return _numeric(meta.get(field[len("episode_metadata/"):]))
        return None

    arrays, slot_problems = assemble(mapping, get, n)
    problems += slot_problems
    task = ""
    for key in TASK_FIELDS:
        task = _first_text(steps.get(key))
        if task:
            break
    if not task:
        problems.append(f"no task text: {', '.join('steps/' + k for k in TASK_FIELDS)} absent or empty in every step")

    def images_of(source: str):
        key = source[len("steps/"):] if source.startswith("steps/") else source
        v = steps.get(key)
        if v is None:
            return None, f"no feature {source!r} in the record (has: {', '.join('steps/' + k for k in sorted(steps) if k.startswith('observation/'))})"
        if not isinstance(v, list) or not all(isinstance(x, (bytes, bytearray)) for x in v):
            return None, f"feature {source!r} is not encoded images"
        return v, source

    views = _views(mapping, images_of, n, f"{ref.shard}#record{ref.record}", blank_views, problems, _image_sizes(features))
    if problems:
        raise EpisodeError(sid, problems, file=ref.shard)
    metadata = {"shard": Path(ref.shard).name, "record": ref.record}
    for k in ("episode_id", "file_path"):
        if k in meta:
            v = meta[k]
            metadata[k] = v.item() if isinstance(v, np.generic) else v
    return SlotEpisode(source_id=sid, source_file=ref.shard, arrays=arrays, task=task, views=views, metadata=metadata)


# -- LeRobot sources ----------------------------------------------------------------------


def lerobot_field(field: str) -> str:
    """`steps/observation/state` -> `observation.state`, `steps/action` -> `action` (LeRobot port naming)."""
    if field.startswith("steps/observation/"):
        return "observation." + field[len("steps/observation/"):].replace("/", ".")
    if field.startswith("steps/"):
        return field[len("steps/"):].replace("/", ".")
    return field


def lerobot_camera(source: str) -> str:
    """`steps/observation/image` -> `observation.images.image` (a LeRobot key is kept as is)."""
    if source.startswith("observation.images."):
        return source
    return "observation.images." + source.rsplit("/", 1)[-1]


@dataclass(frozen=True)
class LeRobotRef:
    index: int
    source_id: str


def load_lerobot_episode(
    src, mapping: RobotMapping, ref: LeRobotRef, warnings: tuple[str, ...] = (), resample: bool = False,
) -> SlotEpisode:
    """One episode of a LeRobot port. Rows recorded off the declared fps grid are written one per
    frame with a warning giving the measured rate, or with `resample` put on the grid by nearest
    recorded row, the views following the same rows (rhinovla_data.write.lerobot_ingest.recorded_rows)."""
    from rhinovla_data.sources.frames import FramePick
    from rhinovla_data.sources.lerobot import LeRobotSourceError

    ep = src.episode(ref.index)
    data_file = src.describe(src.data_file(ep))
    try:
        cols = src.episode_columns(ep)
    except LeRobotSourceError as err:
        raise EpisodeError(ref.source_id, [str(err)], file=data_file) from err
    n = int(ep.length)
    rows = next((int(c.shape[0]) for c in cols.values()), 0)
    problems: list[str] = []
    if rows != n or n == 0:
        raise EpisodeError(ref.source_id, [f"{data_file}: {rows} rows but the episode metadata gives length {n}"], file=data_file)
    notes = list(warnings)
    picked, timing = recorded_rows(src, ep, cols, None, resample, data_file, notes, problems) if n > 1 else (None, None)
    if picked is not None:
        cols = {k: v[picked] for k, v in cols.items()}
        n = int(picked.size)

    def resolve(field: str) -> str:
        return field if field in cols else lerobot_field(field)

    def get(field: str) -> np.ndarray | None:
        v = cols.get(resolve(field))
        return _numeric(v) if v is not None else None

    def names(field: str, subfield: str | None) -> list[str] | None:
        return src.column_names(resolve(field))

    arrays, slot_problems = assemble(mapping, get, n, names=names)
    if slot_problems:
        have = ", ".join(k for k in src.features if src.features[k].get("dtype") not in ("video", "image"))
        slot_problems.append(f"(LeRobot source {src.info_path}: steps/observation/<k> is read as observation.<k>; features: {have})")
    problems += slot_problems
    task = ""
    ti = cols.get("task_index")
    if ti is not None and ti.size:
        task = " ".join(str(src.tasks.get(int(ti.reshape(-1)[0]), "")).split())
    if not task:
        task = _first_text(list(ep.tasks))
    if not task:
        problems.append(f"{src.info_path}: episode {ep.index} has no task text")
    views = []
    for spec in mapping.views:
        key = spec.source if spec.source in src.view_keys else lerobot_camera(spec.source)
        if key not in src.view_keys:  # video features and `dtype: image` columns
            problems.append(f"view {spec.key} (camera {spec.camera}): no video or image feature {key!r} (has: {', '.join(src.view_keys) or 'none'})")
            continue
        if not src.has_video(ep, key):
            what = "column not found" if key in src.image_keys else "file not found"
            problems.append(f"{src.view_location(ep, key)}: {what}: {key} of episode {ep.index}")
            continue
        try:
            frames = src.video(ep, key)
        except (LeRobotSourceError, FrameSourceError) as err:
            problems.append(str(err))
            continue
        views.append(View(spec, frames if picked is None else FramePick(frames, tuple(int(i) for i in picked))))
    if problems:
        raise EpisodeError(ref.source_id, problems, file=data_file)
    metadata = src.episode_metadata(ep)
    if timing is not None:
        metadata["recorded_timing"] = timing
    return SlotEpisode(ref.source_id, data_file, arrays, task, views, metadata=metadata, warnings=notes)


def is_lerobot(src: str | Path) -> bool:
    p = Path(src)
    if p.is_file():
        return p.name.lower().endswith((".tar.gz", ".tgz", ".tar"))
    return (p / "meta" / "info.json").is_file()


# -- conversion ---------------------------------------------------------------------------


def _select(refs: list, episodes: list[int] | None, max_episodes: int | None, where: str) -> list:
    if max_episodes is not None and (isinstance(max_episodes, bool) or max_episodes < 1):
        raise RhinoVLAError(f"--max-episodes: expected a whole number >= 1, got {max_episodes!r}")
    if episodes:
        check_selection(where, "--episodes", episodes, range(len(refs)))
        wanted = set(episodes)
        refs = [r for i, r in enumerate(refs) if i in wanted]
    if max_episodes is not None:
        refs = refs[:max_episodes]
    return refs


def convert(
    src: str | Path, out_dir: str | Path, dataset: str, options: RunOptions = RunOptions(),
    *, mapping: str | None = None, split: str | None = None, episodes: list[int] | None = None,
    max_episodes: int | None = None, blank_views: str = "quarantine", resample: bool = False,
) -> WriteSummary:
    """Convert an OXE dataset (RLDS shards or a LeRobot port) into one LeRobot v3.0 dataset.

    `dataset` names the mapping `oxe_<dataset>` (or pass `mapping`, a mapping YAML path). A schema
    error or an unknown dataset raises before anything is written. `episodes` keeps those
    positions in source order (shards in name order, records in file order); `max_episodes`
    the first N. Damaged records and bad episodes are quarantined (summary + meta/quarantine.json).
    RLDS sources run sharded (`options.workers`, `options.executor`, `options.resume`).
    A LeRobot port's rows recorded off its declared fps are written with a warning giving the
    measured rate, or with `resample` put on the declared grid by nearest row; RLDS steps carry
    no recorded times, so `resample` is refused for them.
    """
    if blank_views not in BLANK_VIEWS:
        raise RhinoVLAError(f"blank_views must be one of {', '.join(BLANK_VIEWS)}, got {blank_views!r}")
    robot_mapping = dataset_mapping(dataset, mapping)
    if not Path(src).exists():
        raise RhinoVLAError(f"{src}: does not exist")
    if is_lerobot(src):
        options.require_in_process("a LeRobot source converts in one process (--workers/--executor apply to RLDS shards)")
        return _convert_lerobot(src, out_dir, robot_mapping, episodes, max_episodes, options, resample)
    if resample:
        raise RhinoVLAError(f"{src}: --resample applies to LeRobot ports only (RLDS steps carry no recorded times)")
    source = find_rlds(src, split)
    if source.features is None:
        log.warning("%s: no features.json next to the shard; shapes and dtypes are inferred", source.shards[0])
    else:
        declared = {k: int(np.prod(f["shape"])) for k, f in flatten_features_json(features_of(source.features)).items() if f["shape"] is not None}
        unfit = layout_problems(robot_mapping, declared)
        if unfit:
            raise RhinoVLAError(f"{Path(robot_mapping.path).name} does not fit {source.features}, so nothing was written: " + "; ".join(unfit))
    refs, errors = discover_rlds(source)
    refs = _select(refs, episodes, max_episodes, str(src))
    load = functools.partial(_load_rlds, source.features, blank_views)
    return convert_sharded(refs, load, robot_mapping, out_dir, options, describe=_describe, pre_quarantined=errors)


def _load_rlds(features: str | None, blank_views: str, ref: RecordRef, mapping: RobotMapping) -> SlotEpisode:
    return load_rlds_episode(features, ref, mapping, blank_views)


def _convert_lerobot(src, out_dir, mapping: RobotMapping, episodes, max_episodes, options: RunOptions, resample: bool) -> WriteSummary:
    from rhinovla_data.sources.lerobot import LeRobotSource, LeRobotSourceError

    try:
        source = LeRobotSource(src)
    except LeRobotSourceError as err:
        raise RhinoVLAError(str(err)) from err
    with source:
        warnings: tuple[str, ...] = ()
        run_mapping = mapping
        fps = source.fps
        if abs(fps - round(fps)) > 1e-6 or round(fps) <= 0:
            raise RhinoVLAError(f"{source.info_path}: fps {fps:g} is not a positive integer")
        if round(fps) != mapping.fps:
            warnings = (f"{source.info_path}: fps {fps:g} used; the mapping {Path(mapping.path).name} declares {mapping.fps}",)
            run_mapping = dataclasses.replace(mapping, fps=int(round(fps)))
        refs = [LeRobotRef(e.index, f"{source.name}/episode_{e.index:06d}") for e in source.episodes]
        refs = _select(refs, episodes, max_episodes, str(src))
        return convert_sharded(
            refs, lambda ref, _m: load_lerobot_episode(source, run_mapping, ref, warnings, resample), run_mapping, out_dir, options,
            describe=_describe,
        )


# -- command line -------------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("src", nargs="?", metavar="SRC", help="TFDS version dir (features.json + *.tfrecord-* shards), one shard, or a LeRobot dataset dir / archive")
    p.add_argument("--dataset", metavar="NAME", help=f"OXE dataset (mapping schemas/robots/oxe_NAME.yaml): {', '.join(DATASETS)}")
    p.add_argument("--robot", metavar="FILE.yaml", help="use this mapping YAML instead of the dataset's shipped one")
    p.add_argument("--split", metavar="NAME", help="only the shards of this TFDS split (e.g. train); default: all shards")
    p.add_argument("--episodes", nargs="+", type=int, metavar="N", help="only these SOURCE episode positions (0-based, in source order: shards by name, records in file order)")
    p.add_argument("--max-episodes", type=int, metavar="N", help="only the first N episodes")
    p.add_argument("--blank-views", choices=BLANK_VIEWS, default="quarantine", help="episodes whose mapped camera holds only flat placeholder frames: quarantine (default) or keep")
    p.add_argument("--resample", action="store_true", help=RESAMPLE_HELP)
    p.add_argument("--demo", action="store_true", help="generate fixture RLDS shards for --dataset (default bridge) and convert them")


def from_args(args: argparse.Namespace) -> Invocation:
    dataset = args.dataset or ("bridge" if args.demo else None)
    if not dataset and not args.robot:
        raise RhinoVLAError(f"give --dataset NAME (known: {', '.join(DATASETS)})")
    dataset_mapping(dataset or "", args.robot)  # unknown dataset / schema error: before anything is written
    params = {"mapping": args.robot, "split": args.split, "episodes": args.episodes,
              "max_episodes": args.max_episodes, "blank_views": args.blank_views, "resample": args.resample}
    return Invocation(args.src, dataset or "", params)


def demo(tmp: Path, inv: Invocation, _variant: str | None = None) -> Invocation:
    from converters.fixtures import oxe as fx

    dataset = inv.robot
    if dataset not in fx.LAYOUTS:
        raise RhinoVLAError(f"--demo has no fixture layout for {dataset!r}; has: {', '.join(sorted(fx.LAYOUTS))}")
    src = fx.write_rlds(tmp / dataset, dataset, fx.demo_episodes(dataset))
    return inv.with_source(src, label=f"RLDS shards for {dataset} at {src}")
