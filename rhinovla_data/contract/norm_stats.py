"""The masked normalization statistics format (SPEC section 3) and its exact in-memory reference.

For one robot instance, per slot d: mean, std, min, max, q01, q99 and count over the frames
where mask[:, d] is true (masked values never enter). Slots never active get None everywhere
and count 0. The streamed, exact computation over a dataset is `rhinovla_data.check.stats`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from rhinovla_data.contract.columns import ACTION, ACTION_MASK, STATE, STATE_MASK
from rhinovla_data.contract.errors import RhinoVLAError

STAT_KEYS = ("mean", "std", "min", "max", "q01", "q99")
QUANTILES = (0.01, 0.99)
KINDS = {"state": (STATE, STATE_MASK), "action": (ACTION, ACTION_MASK)}  # kind -> (values, mask) columns


class StatsError(RhinoVLAError):
    """Statistics cannot be computed or trusted (non-finite values, stale or missing sidecar)."""


def masked_stats(values: np.ndarray, mask: np.ndarray) -> dict[str, list[Any]]:
    """values (T, D) float, mask (T, D) bool -> {stat: [D values or None], "count": [D ints]}. Exact."""
    values = np.asarray(values, dtype=np.float64)
    mask = np.asarray(mask, dtype=bool)
    if values.shape != mask.shape or values.ndim != 2:
        raise ValueError(f"values {values.shape} and mask {mask.shape} must be the same (T, D) shape")
    out: dict[str, list[Any]] = {k: [] for k in (*STAT_KEYS, "count")}
    for d in range(values.shape[1]):
        v = values[mask[:, d], d]
        out["count"].append(int(v.size))
        if v.size == 0:
            for k in STAT_KEYS:
                out[k].append(None)
            continue
        q01, q99 = np.quantile(v, list(QUANTILES))
        for k, x in zip(STAT_KEYS, (v.mean(), v.std(), v.min(), v.max(), q01, q99), strict=True):
            out[k].append(float(x))
    return out


def check_stats(stats: dict[str, Any], where: str) -> None:
    """Raise StatsError if a stats block holds NaN/inf or misses a key (`where` names file and key)."""
    problems = []
    for kind in KINDS:
        block = stats.get(kind)
        if not isinstance(block, dict):
            problems.append(f"{where}.{kind}: missing")
            continue
        for k in (*STAT_KEYS, "count"):
            vals = block.get(k)
            if not isinstance(vals, list):
                problems.append(f"{where}.{kind}.{k}: missing")
                continue
            for d, x in enumerate(vals):
                if x is not None and not math.isfinite(float(x)):
                    problems.append(f"{where}.{kind}.{k}[{d}] = {x!r} (rule: statistics must be finite; recompute with rhinovla-stats)")
    if problems:
        raise StatsError("; ".join(problems))
