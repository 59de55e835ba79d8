"""Training mixtures: a YAML file listing slot-contract datasets and how to sample them.

    mix = load_mixture("configs/mix.yaml", builder=rhinovla_cli.demos.build_demo)
    mix.probabilities()      # p_i = w_i N_i^alpha / sum_j w_j N_j^alpha   (SPEC section 5)

File format (every key is checked; unknown keys are errors):

    alpha: 0.43              # mixture temperature (default 0.43)
    horizon: 30              # action chunk length H (default 30)
    image_size: 256          # views are resized to image_size x image_size (default 256)
    views: [head_rgb, left_wrist_rgb, right_wrist_rgb]   # {role}_{modality} or full feature keys
    missing_view: drop       # drop: the sample's view mask marks it absent; error: refuse to load
    normalization: quantile  # quantile (q01/q99 -> [-1, 1]) or zscore
    loss_weights: {arm_0: 1.0, grippers: 2.0}            # slot group -> weight (default 1.0; reserved is always 0)
    seed: 0
    data_dir: data           # root of relative dataset paths, relative to the repo root of this file
    datasets:
      - {name: agibot_g1, path: demo/agibot_g1, demo: agibot_g1, weight: 1.0}

Relative dataset paths resolve against the data dir: the `data_dir` argument, else the
RHINOVLA_DATA_DIR environment variable, else `data_dir` of the file (default `data`) relative to
the repo root of the file (the nearest parent holding pyproject.toml or .git). An entry marked
`demo: <name>` that is missing is built on first use by the injected `builder(name, path)`
(rhinovla_data never imports the converters; the CLI layer passes `rhinovla_cli.demos.build_demo`).
An unmarked missing dataset is an error. Every problem of the file is reported at once.
"""

from __future__ import annotations

import json
import logging
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rhinovla_data.contract.errors import SchemaError
from rhinovla_data.contract.norm_stats import StatsError, check_stats
from rhinovla_data.contract.problems import Problems
from rhinovla_data.contract.schema import load_yaml, slot_space, view_registry
from rhinovla_data.contract.sidecar import SIDECAR, SidecarError, read_sidecar
from rhinovla_data.train.normalize import MODES

log = logging.getLogger(__name__)

DATA_DIR_ENV = "RHINOVLA_DATA_DIR"
MISSING_VIEW = ("drop", "error")
DEFAULTS: dict[str, Any] = {
    "alpha": 0.43,
    "horizon": 30,
    "image_size": 256,
    "views": None,
    "missing_view": "drop",
    "normalization": "quantile",
    "loss_weights": {},
    "seed": 0,
    "data_dir": "data",
}
TOP_KEYS = (*DEFAULTS, "datasets")
MAX_IMAGE_SIZE = 2048  # pixels per side: 3 views x 2048^2 x 3 bytes = 38 MB a sample; 30000 would be 8 GB
MAX_HORIZON = 1000  # action steps per chunk
ENTRY_KEYS = ("name", "path", "weight", "demo")

Builder = Callable[[str, Path], Any]


class MixtureError(SchemaError):
    """A mixture file breaks a rule; lists every problem as `file: key: problem`."""


@dataclass(frozen=True)
class MixDataset:
    """One resolved, validated dataset of a mixture."""

    name: str
    root: Path
    samples: int  # N_i: frames, each a chunk start
    weight: float  # multiplies N_i^alpha (1.0 unless overridden)
    robot: str
    instance_id: int
    view_map: dict[str, dict[str, str]]  # feature key -> {camera, source, role, modality}
    sidecar: dict[str, Any] = field(repr=False)
    demo: str | None = None

    @property
    def norm_stats(self) -> dict[str, Any]:
        return self.sidecar["norm_stats"][str(self.instance_id)]


@dataclass(frozen=True)
class Mixture:
    path: Path
    datasets: tuple[MixDataset, ...]
    alpha: float
    horizon: int
    image_size: int
    views: tuple[str, ...]  # feature keys, in prompt order
    missing_view: str
    normalization: str
    loss_weights: dict[str, float]
    seed: int
    data_dir: Path

    def probabilities(self) -> np.ndarray:
        """(n_datasets,) float64: p_i = w_i N_i^alpha / sum_j w_j N_j^alpha."""
        return mixture_probabilities([d.samples for d in self.datasets], self.alpha, [d.weight for d in self.datasets])

    @property
    def sizes(self) -> list[int]:
        return [d.samples for d in self.datasets]


def mixture_probabilities(sizes: list[int], alpha: float, weights: list[float] | None = None) -> np.ndarray:
    n = np.asarray(sizes, dtype=np.float64)
    w = np.ones_like(n) if weights is None else np.asarray(weights, dtype=np.float64)
    if n.ndim != 1 or not len(n) or (n <= 0).any():
        raise ValueError(f"dataset sizes must be positive, got {list(sizes)}")
    if w.shape != n.shape or not np.isfinite(w).all() or (w <= 0).any():
        raise ValueError(f"dataset weights must be finite numbers > 0, one per dataset, got {list(weights or [])}")
    if not math.isfinite(alpha) or alpha < 0:
        raise ValueError(f"alpha must be a finite number >= 0, got {alpha!r}")
    score = w * n**alpha
    p = score / score.sum()
    if not np.isfinite(p).all():  # sizes**alpha overflowed float64
        raise ValueError(f"p_i = w_i N_i^alpha / sum_j w_j N_j^alpha is not finite for sizes {list(sizes)}, alpha {alpha!r}")
    return p


def slot_weights(loss_weights: dict[str, float]) -> np.ndarray:
    """(72,) float32 per-slot loss weight from {slot group: weight}; default 1.0, reserved always 0."""
    space = slot_space()
    w = np.array([float(loss_weights.get(s.group, 1.0)) for s in space.slots], dtype=np.float32)
    w[list(space.reserved_indices)] = 0.0
    return w


def number_problem(v: Any, kind: type, low: float, strict: bool, high: float | None = None) -> str | None:
    """What a config number should have been (`an integer > 0`), or None when `v` is one.

    Booleans are not numbers here; floats must be finite (YAML `.nan` / `.inf` pass every `<` test)."""
    ok = isinstance(v, (int, float)) and not isinstance(v, bool) and (kind is float or isinstance(v, int))
    if ok and math.isfinite(v) and (v > low if strict else v >= low) and (high is None or v <= high):
        return None
    kind_name = "an integer" if kind is int else "a finite number"
    return f"{kind_name} {'>' if strict else '>='} {low:g}" + (f" and <= {high:g}" if high is not None else "")


def repo_root_of(path: Path) -> Path:
    """The nearest parent of `path` holding pyproject.toml or .git; the file's own dir if none."""
    start = Path(path).resolve().parent
    for p in (start, *start.parents):
        if (p / "pyproject.toml").exists() or (p / ".git").exists():
            return p
    return start


def resolve_view(name: str) -> str:
    """`head_rgb` or `observation.images.head_rgb` -> the feature key; KeyError if unregistered."""
    reg = view_registry()
    key = name if name.startswith(reg.feature_prefix) else reg.feature_prefix + name
    reg.parse_feature_key(key)
    return key


def _total_frames(root: Path) -> int:
    info = root / "meta" / "info.json"
    try:
        return int(json.loads(info.read_text(encoding="utf-8"))["total_frames"])
    except (OSError, ValueError, KeyError) as err:
        raise ValueError(f"{info}: cannot read total_frames ({err})") from err


def load_mixture(
    path: str | Path,
    *,
    builder: Builder | None = None,
    data_dir: str | Path | None = None,
    overrides: dict[str, Any] | None = None,
) -> Mixture:
    """Parse and validate a mixture file; build missing `demo:` datasets with `builder`.

    `overrides` replaces top-level keys after parsing (e.g. {"views": [...]} from a CLI flag).
    Raises MixtureError listing every problem, each as `<file>: <key>: <what> (rule)`.
    """
    path = Path(path)
    doc = load_yaml(path)
    if doc is None:
        doc = {}
    if not isinstance(doc, dict):
        raise MixtureError(str(path), ["top level must be a mapping"])
    doc = {**doc, **(overrides or {})}
    problems = Problems()
    problems.unknown_keys("", doc, TOP_KEYS)
    cfg = {**DEFAULTS, **{k: v for k, v in doc.items() if k in DEFAULTS}}

    def number(key: str, kind: type, low: float, strict: bool, high: float | None = None) -> None:
        want = number_problem(cfg[key], kind, low, strict, high)
        if want:
            problems.append(f"{key}: expected {want}, got {cfg[key]!r}")

    number("alpha", float, 0, strict=False)
    number("horizon", int, 0, strict=True, high=MAX_HORIZON)
    number("image_size", int, 0, strict=True, high=MAX_IMAGE_SIZE)
    number("seed", int, 0, strict=False)
    if cfg["missing_view"] not in MISSING_VIEW:
        problems.append(f"missing_view: {cfg['missing_view']!r} is not one of {', '.join(MISSING_VIEW)}")
    if cfg["normalization"] not in MODES:
        problems.append(f"normalization: {cfg['normalization']!r} is not one of {', '.join(MODES)}")
    space = slot_space()
    weights = cfg["loss_weights"] or {}
    if not isinstance(weights, dict):
        problems.append(f"loss_weights: expected a mapping slot group -> weight, got {weights!r}")
        weights = {}
    for group, w in weights.items():
        if group not in space.groups:
            problems.append(f"loss_weights.{group}: unknown slot group (known: {', '.join(space.groups)})")
        elif number_problem(w, float, 0, strict=False):
            problems.append(f"loss_weights.{group}: expected {number_problem(w, float, 0, strict=False)}, got {w!r}")
        elif group == space.reserved_group and w != 0:
            problems.append(f"loss_weights.{group}: reserved slots are never supervised; weight must be 0, got {w!r}")
    views: list[str] = []
    if cfg["views"] is not None:
        if not isinstance(cfg["views"], list) or not cfg["views"]:
            problems.append(f"views: expected a non-empty list of views like head_rgb, got {cfg['views']!r}")
        else:
            for i, v in enumerate(cfg["views"]):
                try:
                    key = resolve_view(str(v))
                except KeyError as err:
                    problems.append(f"views[{i}]: {err.args[0]}")
                    continue
                if key in views:
                    problems.append(f"views[{i}]: {v!r} listed twice")
                views.append(key)

    if data_dir is None:
        data_dir = os.environ.get(DATA_DIR_ENV) or None
    base = Path(data_dir) if data_dir is not None else repo_root_of(path) / str(cfg["data_dir"])
    base = base.absolute()

    entries = doc.get("datasets")
    datasets: list[MixDataset] = []
    if not isinstance(entries, list) or not entries:
        problems.append(f"datasets: expected a non-empty list of datasets, got {entries!r}")
        entries = []
    names: dict[str, int] = {}
    robots: dict[int, tuple[str, int]] = {}  # instance_id -> (robot, entry index)
    for where, i, e in problems.mappings("datasets", entries, ENTRY_KEYS, expected="a mapping with name and path"):
        if not isinstance(e.get("path"), str) or not e["path"]:
            problems.append(f"{where}.path: missing (a dataset directory)")
            continue
        name = str(e.get("name") or Path(e["path"]).name)
        if name in names:
            problems.append(f"{where}.name: {name!r} already used by datasets[{names[name]}]")
        names[name] = i
        weight = e.get("weight", 1.0)
        if number_problem(weight, float, 0, strict=True):
            problems.append(f"{where}.weight: expected {number_problem(weight, float, 0, strict=True)}, got {weight!r}")
            weight = 1.0
        demo = e.get("demo")
        root = Path(e["path"]) if Path(e["path"]).is_absolute() else base / e["path"]
        if not root.exists():
            if demo is None:
                problems.append(f"{where}.path: {root} does not exist (rule: only `demo:` entries are built on first use)")
                continue
            if builder is None:
                problems.append(f"{where}.path: {root} does not exist and no demo builder was given (run it through rhinovla-mix)")
                continue
            log.warning("%s: demo dataset %r missing at %s; building it (first use)", path, demo, root)
            try:
                builder(str(demo), root)
            except Exception as err:  # noqa: BLE001 - reported as a problem of this entry
                problems.append(f"{where}.demo: building demo {demo!r} into {root} failed: {err}")
                continue
        try:
            sidecar = read_sidecar(root)
            samples = _total_frames(root)
        except (SidecarError, ValueError) as err:
            problems.append(f"{where}.path: {err}")
            continue
        version = sidecar.get("slot_schema_version")
        if version != space.version:
            problems.append(
                f"{where}: {root / SIDECAR}: slot_schema_version {version!r} != {space.version} of {space.path} "
                "(rule: datasets of one mixture share the slot schema; reconvert it)"
            )
            continue
        if samples <= 0:
            problems.append(f"{where}.path: {root} has 0 frames (rule: a mixture dataset must not be empty)")
            continue
        robot, iid = sidecar.get("robot"), sidecar.get("instance_id")
        if not isinstance(iid, int):
            problems.append(f"{where}: {root / SIDECAR}: instance_id {iid!r} is not an integer")
            continue
        if iid in robots and robots[iid][0] != robot:
            other_robot, j = robots[iid]
            problems.append(
                f"{where}: instance_id {iid} is robot {robot!r} here but {other_robot!r} in datasets[{j}] "
                "(rule: one instance_id routes one robot's adapter)"
            )
        robots.setdefault(iid, (robot, i))
        stats = (sidecar.get("norm_stats") or {}).get(str(iid))
        if stats is None:
            problems.append(f"{where}: {root / SIDECAR}: norm_stats has no entry for instance_id {iid} (recompute with rhinovla-stats)")
            continue
        try:
            check_stats(stats, f"{root / SIDECAR}: norm_stats.{iid}")
        except StatsError as err:
            problems.append(f"{where}: {err}")
            continue
        view_map = sidecar.get("view_map") or {}
        datasets.append(
            MixDataset(name, root, samples, float(weight), robot, iid, view_map, sidecar, None if demo is None else str(demo))
        )
    if not views and datasets:
        views = list(datasets[0].view_map)  # default: every view of the first dataset
    for d, i in ((d, names[d.name]) for d in datasets):
        lacking = [v for v in views if v not in d.view_map]
        if lacking and cfg["missing_view"] == "error":
            problems.append(f"datasets[{i}]: {d.root} lacks view(s) {', '.join(lacking)} (missing_view: error; use drop to mask them)")
        elif len(lacking) == len(views):
            problems.append(f"datasets[{i}]: {d.root} has none of the requested views {', '.join(views)} (it has {', '.join(d.view_map)})")
    supervised = sorted({i for d in datasets for i in d.sidecar.get("active_action_slots") or []})
    valid = all(g in space.groups and not number_problem(w, float, 0, strict=False) for g, w in weights.items())
    if supervised and valid and not slot_weights(weights)[supervised].any():
        groups = sorted({space.slots[i].group for i in supervised})
        problems.append(
            f"loss_weights: every slot group the mixture's actions supervise ({', '.join(groups)}) has weight 0, so the loss "
            "would be exactly 0 (rule: at least one supervised slot group has a weight > 0)"
        )
    if datasets and not any(d.sidecar.get("active_action_slots") for d in datasets):
        problems.append(
            "datasets: no dataset of this mixture has an active action slot, so the action loss would be exactly 0 "
            "(rule: a training mixture supervises at least one action slot; add a dataset whose mapping writes actions)"
        )
    for d in datasets:
        if not d.sidecar.get("active_action_slots"):
            log.warning("%s: dataset %s has no active action slot: it adds no action loss (only its robot's state context)", path, d.name)
    if problems:
        raise MixtureError(str(path), problems)
    return Mixture(
        path=path,
        datasets=tuple(datasets),
        alpha=float(cfg["alpha"]),
        horizon=int(cfg["horizon"]),
        image_size=int(cfg["image_size"]),
        views=tuple(views),
        missing_view=cfg["missing_view"],
        normalization=cfg["normalization"],
        loss_weights={str(k): float(v) for k, v in weights.items()},
        seed=int(cfg["seed"]),
        data_dir=base,
    )
