"""Masked normalization statistics: computed over ACTIVE slots only (masked values never enter).

For one robot instance, per slot d: mean, std, min, max, q01, q99 and count over the frames
where mask[:, d] is true. Slots never active get None everywhere and count 0.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.compute as pc
import pyarrow.parquet as pq

STAT_KEYS = ("mean", "std", "min", "max", "q01", "q99")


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
        q01, q99 = np.quantile(v, [0.01, 0.99])
        for k, x in zip(STAT_KEYS, (v.mean(), v.std(), v.min(), v.max(), q01, q99), strict=True):
            out[k].append(float(x))
    return out


def read_vector_columns(root: Path, columns: list[str]) -> dict[str, np.ndarray]:
    """Read (T, D) arrays of fixed-length list columns from a LeRobot v3.0 dataset's data files."""
    files = sorted((Path(root) / "data").glob("chunk-*/file-*.parquet"))
    if not files:
        raise FileNotFoundError(f"{root}/data: no parquet files")
    parts: dict[str, list[np.ndarray]] = {c: [] for c in columns}
    for f in files:
        table = pq.read_table(f, columns=columns)
        for c in columns:
            col = table.column(c)
            flat = pc.list_flatten(col).to_numpy(zero_copy_only=False)
            parts[c].append(flat.reshape(len(col), -1) if len(col) else flat.reshape(0, 0))
    return {c: np.concatenate([p for p in parts[c] if p.size] or [np.zeros((0, 0))]) for c in columns}


def dataset_norm_stats(root: Path) -> dict[str, Any]:
    """Masked stats of `observation.state` and `action` of a dataset written by our writer."""
    cols = read_vector_columns(root, ["observation.state", "observation.state_mask", "action", "action_mask"])
    return {
        "state": masked_stats(cols["observation.state"], cols["observation.state_mask"].astype(bool)),
        "action": masked_stats(cols["action"], cols["action_mask"].astype(bool)),
    }
