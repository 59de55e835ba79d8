"""Validation of a converted dataset against the whole contract (SPEC sections 1-3).

Every rule is checked and every violation collected; nothing stops at the first problem.

    report = validate_dataset("out/agibot_demo")
    report.ok          # False when any violation
    print(report.format())
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.compute as pc
import pyarrow.parquet as pq
from tqdm import tqdm

from rhinovla_data.contract.columns import ACTION_MASK, CURRENT_TO_LEGACY, STATE_MASK
from rhinovla_data.contract.schema import SLOT_DIM, slot_space, view_registry
from rhinovla_data.contract.sidecar import SIDECAR, SIDECAR_FORMAT
from rhinovla_data.sources.media import video_backend

# Per rule, at most this many occurrences are listed; the count says how many there were.
MAX_EXAMPLES = 5


@dataclass(frozen=True)
class Violation:
    rule: str
    where: str
    detail: str

    def __str__(self) -> str:
        return f"[{self.rule}] {self.where}: {self.detail}"


@dataclass
class ValidationReport:
    root: str
    violations: list[Violation] = field(default_factory=list)
    checked: list[str] = field(default_factory=list)
    episodes: int = 0
    frames: int = 0
    counts: dict[str, int] = field(default_factory=dict)  # rule -> number of violations (may exceed the listed ones)

    @property
    def ok(self) -> bool:
        return not self.violations

    def add(self, rule: str, where: str, detail: str, count: int = 1) -> None:
        """Record a violation; `count` > 1 when this example stands for several of the same kind."""
        self.counts[rule] = self.counts.get(rule, 0) + count
        if sum(1 for v in self.violations if v.rule == rule) < MAX_EXAMPLES:
            self.violations.append(Violation(rule, where, detail))

    def add_many(self, rule: str, hits: np.ndarray, describe) -> None:
        """Record every True of a boolean hit array; the first few are listed via describe(index)."""
        total = int(np.count_nonzero(hits))
        if not total:
            return
        listed = sum(1 for v in self.violations if v.rule == rule)
        for idx in np.argwhere(hits)[: max(0, MAX_EXAMPLES - listed)]:
            self.violations.append(Violation(rule, *describe(tuple(int(i) for i in idx))))
        self.counts[rule] = self.counts.get(rule, 0) + total

    def format(self) -> str:
        lines = [f"{self.root}: {self.episodes} episodes, {self.frames} frames, {len(self.checked)} rules checked"]
        by_rule: dict[str, list[Violation]] = {}
        for v in self.violations:
            by_rule.setdefault(v.rule, []).append(v)
        for rule in self.checked:
            vs = by_rule.get(rule, [])
            n = self.counts.get(rule, len(vs))
            lines.append(f"  {'FAIL' if vs else 'ok  '}  {rule}" + (f"  ({n} violation(s))" if vs else ""))
            for v in vs[:MAX_EXAMPLES]:
                lines.append(f"          {v.where}: {v.detail}")
            if n > len(vs[:MAX_EXAMPLES]):
                lines.append(f"          ... and {n - len(vs[:MAX_EXAMPLES])} more")
        lines.append("VALID" if self.ok else f"INVALID: {sum(self.counts.values())} violation(s)")
        return "\n".join(lines)


def _check_vectors(report: ValidationReport, cols: dict[str, np.ndarray], episode_index: np.ndarray, frame_index: np.ndarray) -> None:
    """Value rules on one batch of rows (T, 72) of state/action and their masks."""
    space = slot_space()
    reserved = list(space.reserved_indices)
    lo, hi = space.lower, space.upper
    grippers = [s.index for s in space.slots if s.unit == "closed_ratio"]

    for kind, vkey, mkey in (("state", "observation.state", "mask.state"), ("action", "action", "mask.action")):
        v, m = cols[vkey].astype(np.float64), cols[mkey]
        if v.shape[1:] != (SLOT_DIM,) or m.shape[1:] != (SLOT_DIM,):
            report.add("shapes", vkey, f"expected (T, 72), got values {v.shape}, mask {m.shape}")
            continue
        if not np.isin(m, [0, 1]).all():
            report.add("masks are boolean", mkey, "mask holds values other than 0/1")
        m = m.astype(bool)

        def at(r: int, d: int, kind: str = kind) -> str:
            return f"episode {episode_index[r]} frame {frame_index[r]} {kind}[{space.slots[d].label}]"

        hits = np.zeros_like(m)
        hits[:, reserved] = m[:, reserved]
        report.add_many("reserved slots masked", hits, lambda i: (at(*i), "reserved slot is marked active"))
        report.add_many(
            "masked slots hold zero", ~m & (v != 0),
            lambda i, v=v: (at(*i), f"masked slot carries {float(v[i])!r} (would leak into a loss)"),
        )
        report.add_many("active slots finite", m & ~np.isfinite(v), lambda i, v=v: (at(*i), f"active slot is {float(v[i])!r}"))
        hits = np.zeros_like(m)
        hits[:, grippers] = m[:, grippers] & ((v[:, grippers] < 0) | (v[:, grippers] > 1))
        report.add_many("grippers in [0, 1]", hits, lambda i, v=v: (at(*i), f"closed ratio {v[i]:.4g}"))
        with np.errstate(invalid="ignore"):
            out = m & np.isfinite(v) & ((v < lo) | (v > hi))
        report.add_many(
            "values inside slot limits", out,
            lambda i, v=v: (at(*i), f"{v[i]:.4g} outside [{lo[i[1]]:.4g}, {hi[i[1]]:.4g}]"),
        )


def validate_dataset(root: str | Path, *, decode_frames: bool = True, progress: bool = False) -> ValidationReport:
    """Check a dataset directory against the contract; returns a report listing every violation.

    decode_frames: decode the first and last frame of every episode through LeRobotDataset.
    progress: show a progress bar while decoding.
    """
    root = Path(root)
    report = ValidationReport(str(root))
    rules = [
        "loadable by LeRobotDataset",
        "contract features",
        "sidecar present and matching",
        "view map matches video features",
        "shapes",
        "masks are boolean",
        "reserved slots masked",
        "masked slots hold zero",
        "active slots finite",
        "grippers in [0, 1]",
        "values inside slot limits",
        "instance_id matches sidecar",
        "video spans match episodes",
        "norm stats over active slots",
    ]
    report.checked = rules
    info_path = root / "meta" / "info.json"
    if not info_path.exists():
        report.add("loadable by LeRobotDataset", str(info_path), "missing: not a LeRobot dataset")
        return report
    info = json.loads(info_path.read_text())
    features: dict[str, Any] = info.get("features", {})
    report.episodes, report.frames = int(info.get("total_episodes", 0)), int(info.get("total_frames", 0))

    ds = None
    try:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        ds = LeRobotDataset(f"rhinovla/{root.name}", root=root, video_backend=video_backend())
        if decode_frames and len(ds):
            ep_meta = ds.meta.episodes
            rows = sorted({int(i) for e in range(len(ep_meta)) for i in (ep_meta[e]["dataset_from_index"], ep_meta[e]["dataset_to_index"] - 1)})
            for r in tqdm(rows, desc="validate: decode first/last frames", unit="frame", disable=not progress, leave=False):
                ds[r]
    except Exception as err:  # the rule is exactly "lerobot can load and decode it"
        report.add("loadable by LeRobotDataset", str(root), f"{type(err).__name__}: {err}")

    for key, dtype, shape in (
        ("observation.state", ("float32",), [SLOT_DIM]),
        ("action", ("float32",), [SLOT_DIM]),
        ("mask.state", ("bool", "uint8"), [SLOT_DIM]),
        ("mask.action", ("bool", "uint8"), [SLOT_DIM]),
        ("instance_id", ("int64",), [1]),
    ):
        ft = features.get(key)
        if ft is None and CURRENT_TO_LEGACY.get(key) in features:
            report.add("contract features", f"meta/info.json features.{CURRENT_TO_LEGACY[key]}",
                       f"legacy mask name (rule: the masks are {STATE_MASK} / {ACTION_MASK}, SPEC section 3; run rhinovla-stats DIR --migrate)")
        elif ft is None:
            report.add("contract features", f"meta/info.json features.{key}", "missing")
        elif ft.get("dtype") not in dtype or list(ft.get("shape", [])) not in (shape, [] if shape == [1] else shape):
            report.add(
                "contract features", f"features.{key}", f"dtype {ft.get('dtype')} shape {ft.get('shape')}, expected {'/'.join(dtype)} {shape}"
            )
    video_keys = {k for k, ft in features.items() if ft.get("dtype") == "video"}
    registry = view_registry()
    for k in sorted(video_keys):
        try:
            registry.parse_feature_key(k)
        except KeyError as err:
            report.add("view map matches video features", f"features.{k}", err.args[0])

    sidecar_path = root / SIDECAR
    sidecar: dict[str, Any] | None = None
    try:
        sidecar = json.loads(sidecar_path.read_text())
    except FileNotFoundError:
        report.add("sidecar present and matching", str(sidecar_path), "missing")
    except json.JSONDecodeError as err:
        report.add("sidecar present and matching", str(sidecar_path), f"not valid JSON ({err})")
    space = slot_space()
    if sidecar is not None:
        for key in ("format", "slot_schema_version", "robot", "instance_id", "view_map", "mapping", "norm_stats"):
            if key not in sidecar:
                report.add("sidecar present and matching", f"{SIDECAR}.{key}", "missing")
        if sidecar.get("format") != SIDECAR_FORMAT:
            report.add("sidecar present and matching", f"{SIDECAR}.format", f"{sidecar.get('format')!r}, expected {SIDECAR_FORMAT!r}")
        if sidecar.get("slot_schema_version") != space.version:
            report.add(
                "sidecar present and matching",
                f"{SIDECAR}.slot_schema_version",
                f"{sidecar.get('slot_schema_version')!r}, this toolkit's slot schema is version {space.version}",
            )
        if info.get("robot_type") != sidecar.get("robot"):
            report.add("sidecar present and matching", f"{SIDECAR}.robot", f"{sidecar.get('robot')!r} != info.json robot_type {info.get('robot_type')!r}")
        n_eps = len(sidecar.get("episodes", []))
        if n_eps != report.episodes:
            report.add("sidecar present and matching", f"{SIDECAR}.episodes", f"{n_eps} entries, dataset has {report.episodes} episodes")
        vm = sidecar.get("view_map", {})
        for k in sorted(set(vm) - video_keys):
            report.add("view map matches video features", f"{SIDECAR}.view_map.{k}", "no such video feature")
        for k in sorted(video_keys - set(vm)):
            report.add("view map matches video features", f"features.{k}", "video feature missing from the sidecar view map")
        for k, v in vm.items():
            if k in video_keys:
                try:
                    if registry.feature_key(v.get("role"), v.get("modality")) != k:
                        report.add("view map matches video features", f"{SIDECAR}.view_map.{k}", f"role/modality {v.get('role')}/{v.get('modality')} do not name this key")
                except KeyError as err:
                    report.add("view map matches video features", f"{SIDECAR}.view_map.{k}", err.args[0])

    needed = ["observation.state", "mask.state", "action", "mask.action"]
    if all(k in features for k in needed) and (root / "data").is_dir():
        counts = {"mask.state": np.zeros(SLOT_DIM, np.int64), "mask.action": np.zeros(SLOT_DIM, np.int64)}
        want_iid = sidecar.get("instance_id") if sidecar is not None else None
        for f in sorted((root / "data").glob("chunk-*/file-*.parquet")):  # streamed: memory flat in dataset size
            for batch in pq.ParquetFile(f).iter_batches(batch_size=65536, columns=needed + ["episode_index", "frame_index", "instance_id"]):
                cols = {c: pc.list_flatten(batch.column(c)).to_numpy(zero_copy_only=False).reshape(batch.num_rows, -1) for c in needed}
                ep_idx = batch.column("episode_index").to_numpy()
                fr_idx = batch.column("frame_index").to_numpy()
                iid = np.asarray(batch.column("instance_id").to_pylist()).reshape(-1)
                _check_vectors(report, cols, ep_idx, fr_idx)
                for k in counts:
                    counts[k] += cols[k].astype(bool).sum(axis=0)
                if want_iid is not None:
                    bad = np.flatnonzero(iid != want_iid)
                    if bad.size:
                        r = int(bad[0])
                        report.add("instance_id matches sidecar", f"episode {ep_idx[r]} frame {fr_idx[r]}", f"instance_id {iid[r]} != sidecar {want_iid}", count=int(bad.size))
        if sidecar is not None and "norm_stats" in sidecar:
            _check_stats(report, sidecar, counts)
    if ds is not None:
        _check_video_spans(report, ds, video_keys)
    return report


def _check_stats(report: ValidationReport, sidecar: dict[str, Any], active_counts: dict[str, np.ndarray]) -> None:
    stats = sidecar["norm_stats"].get(str(sidecar.get("instance_id")))
    if stats is None:
        report.add("norm stats over active slots", f"{SIDECAR}.norm_stats", f"no entry for instance_id {sidecar.get('instance_id')}")
        return
    for kind, mkey in (("state", "mask.state"), ("action", "mask.action")):
        counts = active_counts[mkey]
        got = stats.get(kind, {}).get("count")
        if got is None or [int(c) for c in counts] != list(got):
            report.add("norm stats over active slots", f"{SIDECAR}.norm_stats.{kind}.count", "per-slot counts differ from the active frames in the data (stale stats)")
        active = sorted(int(i) for i in np.flatnonzero(counts))
        key = f"active_{kind}_slots"
        if sidecar.get(key) is not None and sidecar[key] != active:
            report.add("sidecar present and matching", f"{SIDECAR}.{key}", f"{sidecar[key]} but data activates {active}")
        for d in np.flatnonzero(counts == 0):
            if stats.get(kind, {}).get("mean", [None] * SLOT_DIM)[d] is not None:
                report.add("norm stats over active slots", f"{SIDECAR}.norm_stats.{kind}.mean[{d}]", "a never-active slot has statistics")


def _check_video_spans(report: ValidationReport, ds: Any, video_keys: set[str]) -> None:
    eps = ds.meta.episodes
    fps = ds.meta.fps
    for e in range(len(eps)):
        row = eps[e]
        length = int(row["length"])
        for k in sorted(video_keys):
            a, b = row.get(f"videos/{k}/from_timestamp"), row.get(f"videos/{k}/to_timestamp")
            if a is None or b is None:
                report.add("video spans match episodes", f"episode {e} {k}", "no from/to timestamps in meta/episodes")
            elif abs((b - a) - length / fps) > 1.5 / fps:
                report.add("video spans match episodes", f"episode {e} {k}", f"video span {b - a:.3f}s != {length} frames / {fps} fps")
