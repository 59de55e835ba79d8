"""Validation rules on the statistics: the sidecar's masked norm stats and lerobot's meta/stats.json
(state and action, mask-aware, SPEC section 3) are recomputed from the data, streamed
(`rhinovla_data.check.stats`, exact), and compared within float tolerance."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from rhinovla_data.contract.norm_stats import KINDS, STAT_KEYS, StatsError
from rhinovla_data.contract.sidecar import SIDECAR
from rhinovla_data.check.stats import IDENTITY, dataset_norm_stats, lerobot_entry
from rhinovla_data.check.report import ValidationReport

ACTIVE_STATS = "norm stats over active slots"
STATS_VALUES = "norm stats match the data"
LEROBOT_STATS = "stats.json mask-aware"

RTOL, ATOL = 1e-6, 1e-9  # JSON keeps floats exactly; this only absorbs summation-order rounding


def _differs(got: Any, want: Any) -> bool:
    if want is None or got is None:
        return (want is None) != (got is None)
    if isinstance(got, bool) or not isinstance(got, (int, float)) or not math.isfinite(got):
        return True
    return not math.isclose(float(got), float(want), rel_tol=RTOL, abs_tol=ATOL)


def _compare(report: ValidationReport, rule: str, where: str, got: Any, want: list[Any], fix: str) -> None:
    if not isinstance(got, list) or len(got) != len(want):
        report.add(rule, where, f"expected a list of {len(want)} values, got {str(got)[:80]} ({fix})")
        return
    for d, (g, w) in enumerate(zip(got, want, strict=True)):
        if _differs(g, w):
            report.add(rule, f"{where}[{d}]", f"{g!r}, the data gives {w!r} ({fix})")


def check_stats(report: ValidationReport, root: Path, sidecar: dict[str, Any] | None, info: dict[str, Any],
                active_counts: dict[str, np.ndarray]) -> None:
    """Sidecar counts (per slot, the frames where it is active) and never-active slots; then every
    statistic of the sidecar and of meta/stats.json's state/action entries against the data."""
    fix = "stale or edited statistics; recompute with rhinovla-stats DIR"
    stats = None
    if sidecar is not None and "norm_stats" in sidecar:
        stats = (sidecar["norm_stats"] or {}).get(str(sidecar.get("instance_id"))) if isinstance(sidecar["norm_stats"], dict) else None
        if not isinstance(stats, dict):
            report.add(ACTIVE_STATS, f"{SIDECAR}.norm_stats", f"no entry for instance_id {sidecar.get('instance_id')}")
            stats = None
    for kind, (_, mkey) in KINDS.items():
        if stats is None:
            break
        counts = active_counts[mkey]
        got = (stats.get(kind) or {}).get("count")
        if got is None or list(got) != [int(c) for c in counts]:
            report.add(ACTIVE_STATS, f"{SIDECAR}.norm_stats.{kind}.count", "per-slot counts differ from the active frames in the data (stale stats)")
        active = sorted(int(i) for i in np.flatnonzero(counts))
        key = f"active_{kind}_slots"
        if sidecar.get(key) is not None and sidecar[key] != active:
            report.add("sidecar present and matching", f"{SIDECAR}.{key}", f"{sidecar[key]} but data activates {active}")
        means = (stats.get(kind) or {}).get("mean") or [None] * len(counts)
        for d in np.flatnonzero(counts == 0):
            if d < len(means) and means[d] is not None:
                report.add(ACTIVE_STATS, f"{SIDECAR}.norm_stats.{kind}.mean[{d}]", "a never-active slot has statistics")
    try:
        full = dataset_norm_stats(root)
    except (StatsError, OSError, ValueError, pa.ArrowException):
        return  # non-finite active values and unreadable files have their own rules
    if stats is not None:
        iid = sidecar.get("instance_id")
        for kind in KINDS:
            for k in STAT_KEYS:
                _compare(report, STATS_VALUES, f"{SIDECAR}.norm_stats.{iid}.{kind}.{k}", (stats.get(kind) or {}).get(k), full[kind][k], fix)
    path = root / "meta" / "stats.json"
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        report.add(LEROBOT_STATS, "meta/stats.json", "missing (lerobot normalizes with it; recompute with rhinovla-stats DIR)")
        return
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        report.add(LEROBOT_STATS, "meta/stats.json", f"not valid JSON ({err})")
        return
    for kind, (values, _) in KINDS.items():
        want = lerobot_entry(full[kind], info.get("total_frames", 0))
        entry = doc.get(values) if isinstance(doc, dict) else None
        if not isinstance(entry, dict):
            report.add(LEROBOT_STATS, f"meta/stats.json {values}", "missing")
            continue
        for k in (*IDENTITY, "count"):
            _compare(report, LEROBOT_STATS, f"meta/stats.json {values}.{k}", entry.get(k), want[k],
                     "per slot over its active frames, the identity where never active; recompute with rhinovla-stats DIR")
