"""Unit conversions from raw fields into slot units, as a registry keyed by `conversion.kind`.

Each conversion declares which raw units it accepts and which slot unit it produces; the
mapping loader checks both against the slot table, so a unit mismatch is a schema error.
Arrays are (T, k) float64 in, (T, k) float64 out.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

# Raw units a mapping may declare. Slot units (schemas/slots72.yaml) are a subset.
RAW_UNITS = ("rad", "deg", "m", "mm", "m/s", "rad/s", "closed_ratio", "open_ratio", "normalized")

# Ratio values within this margin outside [0, 1] are sensor overshoot and are clipped;
# beyond it the declared open/closed limits are wrong and the episode is rejected.
RATIO_TOLERANCE = 0.05


@dataclass(frozen=True)
class Conversion:
    kind: str
    accepts: tuple[str, ...]  # raw units; ("*",) = any unit equal to the output
    produces: str | None  # slot unit; None = same as the raw unit
    params: tuple[str, ...]
    fn: Callable[[np.ndarray, dict[str, float]], np.ndarray]
    doc: str

    def output_unit(self, raw_unit: str) -> str:
        return self.produces or raw_unit


def _identity(x: np.ndarray, p: dict[str, float]) -> np.ndarray:
    return x


def _deg_to_rad(x: np.ndarray, p: dict[str, float]) -> np.ndarray:
    return np.deg2rad(x)


def _closed_ratio(x: np.ndarray, p: dict[str, float]) -> np.ndarray:
    # Linear map so that `open` -> 0 and `closed` -> 1; the sign of (closed - open) is the polarity.
    return (x - p["open"]) / (p["closed"] - p["open"])


def _linear(x: np.ndarray, p: dict[str, float]) -> np.ndarray:
    return x * p["scale"] + p.get("offset", 0.0)


def _range(x: np.ndarray, p: dict[str, float]) -> np.ndarray:
    # Normalized command in [0, 1] -> radians between the hand's joint limits.
    return p["at_0"] + x * (p["at_1"] - p["at_0"])


CONVERSIONS: dict[str, Conversion] = {
    c.kind: c
    for c in (
        Conversion("identity", ("*",), None, (), _identity, "raw unit already equals the slot unit"),
        Conversion("deg_to_rad", ("deg",), "rad", (), _deg_to_rad, "degrees to radians"),
        Conversion(
            "closed_ratio",
            ("mm", "m", "normalized", "open_ratio", "closed_ratio"),
            "closed_ratio",
            ("open", "closed"),
            _closed_ratio,
            "gripper width/position to closed ratio: `open` maps to 0, `closed` to 1",
        ),
        Conversion("linear", ("*",), None, ("scale", "to"), _linear, "x * scale + offset, result in unit `to`"),
        Conversion(
            "normalized_to_rad",
            ("normalized",),
            "rad",
            ("at_0", "at_1"),
            _range,
            "normalized hand command in [0, 1] to radians, at_0/at_1 are the joint angles at 0 and 1",
        ),
    )
}


def check_conversion(spec: Any, raw_unit: str) -> tuple[list[str], str | None]:
    """Validate one `conversion:` block for a raw unit. Returns (problems, produced slot unit)."""
    if spec is None:
        spec = {"kind": "identity"}
    if not isinstance(spec, dict) or "kind" not in spec:
        return [f"conversion must be a mapping with `kind`, got {spec!r}"], None
    kind = spec["kind"]
    conv = CONVERSIONS.get(kind)
    if conv is None:
        return [f"conversion.kind: unknown {kind!r} (known: {', '.join(CONVERSIONS)})"], None
    problems = []
    if conv.accepts != ("*",) and raw_unit not in conv.accepts:
        problems.append(f"conversion {kind!r} does not accept raw unit {raw_unit!r} (accepts: {', '.join(conv.accepts)})")
    for param in conv.params:
        if param not in spec:
            problems.append(f"conversion.{param}: missing (required by {kind!r})")
    numeric = [k for k in spec if k not in ("kind", "to")]
    for k in numeric:
        if not isinstance(spec[k], (int, float)) or isinstance(spec[k], bool) or not math.isfinite(spec[k]):
            problems.append(f"conversion.{k}: expected a finite number, got {spec[k]!r}")
    if kind == "closed_ratio" and not problems and spec["open"] == spec["closed"]:
        problems.append("conversion: open and closed must differ")
    produced = spec.get("to") if kind == "linear" else conv.output_unit(raw_unit)
    return problems, produced


def apply_conversion(spec: dict[str, Any] | None, x: np.ndarray) -> np.ndarray:
    spec = spec or {"kind": "identity"}
    conv = CONVERSIONS[spec["kind"]]
    params = {k: float(v) for k, v in spec.items() if k not in ("kind", "to")}
    return conv.fn(np.asarray(x, dtype=np.float64), params)
