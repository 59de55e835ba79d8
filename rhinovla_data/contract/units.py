"""Unit conversions from raw fields into slot units, as a registry keyed by `conversion.kind`.

Each conversion declares which raw units it accepts and which slot unit it produces; the
mapping loader checks both against the slot table, so a unit mismatch is a schema error.
Arrays are (T, k) float64 in, (T, k) float64 out. A numeric parameter is one number for every
column of the entry, or a list with one number per column (a hand whose joints have their own
limits is one entry).

Raw units beyond SI (what LeRobot exports record, lerobot 0.6 motors/motors_bus.py
`MotorNormMode` and `_normalize`):
- `norm_m100_100`: a motor's calibrated range [range_min, range_max] mapped linearly onto
  [-100, 100] (RANGE_M100_100, lerobot's default for SO-100/101 and Koch arm joints);
- `norm_0_100`: the same onto [0, 100] (RANGE_0_100, lerobot's grippers);
- `ticks`: raw encoder / servo counts (e.g. Feetech STS3215 and Dynamixel XL330: 4096 per turn,
  0..4095; dexterous hands: 0..250 or 0..1000 command counts).
(lerobot's third mode, DEGREES, is `deg`.) A normalized value says where the joint is inside
its calibrated range, not its angle: `range_to_rad` needs the angles at the two range ends;
`ticks_to_rad` needs the counts per turn and the count at 0 rad.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

# Raw units a mapping may declare. Slot units (schemas/slots72.yaml) are a subset.
RAW_UNITS = ("rad", "deg", "m", "mm", "m/s", "rad/s", "closed_ratio", "open_ratio", "normalized", "norm_m100_100", "norm_0_100", "ticks")
# The raw value at each end of a normalized unit's range: `range_to_rad`'s default raw_min / raw_max.
RANGE_ENDS = {"norm_m100_100": (-100.0, 100.0), "norm_0_100": (0.0, 100.0), "normalized": (0.0, 1.0)}

# Ratio values within this margin outside [0, 1] are sensor overshoot and are clipped;
# beyond it the declared open/closed limits are wrong and the episode is rejected.
RATIO_TOLERANCE = 0.05

Params = dict[str, "float | np.ndarray"]


@dataclass(frozen=True)
class Conversion:
    kind: str
    accepts: tuple[str, ...]  # raw units; ("*",) = any unit equal to the output
    produces: str | None  # slot unit; None = same as the raw unit
    params: tuple[str, ...]
    fn: Callable[[np.ndarray, Params], np.ndarray]
    doc: str
    optional: tuple[str, ...] = ()  # parameters that may be left out (defaults: `defaults`, or per unit)

    def output_unit(self, raw_unit: str) -> str:
        return self.produces or raw_unit


def _identity(x: np.ndarray, p: Params) -> np.ndarray:
    return x


def _deg_to_rad(x: np.ndarray, p: Params) -> np.ndarray:
    return np.deg2rad(x)


def _closed_ratio(x: np.ndarray, p: Params) -> np.ndarray:
    # Linear map so that `open` -> 0 and `closed` -> 1; the sign of (closed - open) is the polarity.
    return (x - p["open"]) / (p["closed"] - p["open"])


def _linear(x: np.ndarray, p: Params) -> np.ndarray:
    return x * p["scale"] + p.get("offset", 0.0)


def _range(x: np.ndarray, p: Params) -> np.ndarray:
    # Normalized command in [0, 1] -> radians between the hand's joint limits.
    return p["at_0"] + x * (p["at_1"] - p["at_0"])


def _range_to_rad(x: np.ndarray, p: Params) -> np.ndarray:
    # Linear from the raw range [raw_min, raw_max] onto the joint angles [at_min, at_max] (the
    # inverse of lerobot's `_normalize` for RANGE_M100_100 / RANGE_0_100; a reversed drive mode
    # is at_min > at_max).
    return p["at_min"] + (x - p["raw_min"]) / (p["raw_max"] - p["raw_min"]) * (p["at_max"] - p["at_min"])


def _ticks_to_rad(x: np.ndarray, p: Params) -> np.ndarray:
    # `resolution` counts per turn, `zero` the count at 0 rad, `sign` -1 for a reversed encoder.
    return p.get("sign", 1.0) * (x - p["zero"]) * (2.0 * math.pi / p["resolution"])


RATIO_UNITS = ("mm", "m", "normalized", "open_ratio", "closed_ratio", "rad", "deg", "ticks", "norm_0_100", "norm_m100_100")

CONVERSIONS: dict[str, Conversion] = {
    c.kind: c
    for c in (
        Conversion("identity", ("*",), None, (), _identity, "raw unit already equals the slot unit"),
        Conversion("deg_to_rad", ("deg",), "rad", (), _deg_to_rad, "degrees to radians"),
        Conversion(
            "closed_ratio",
            RATIO_UNITS,
            "closed_ratio",
            ("open", "closed"),
            _closed_ratio,
            "gripper width, position or angle to closed ratio: `open` maps to 0, `closed` to 1 (both in the raw unit)",
        ),
        Conversion("linear", ("*",), None, ("scale", "to"), _linear, "x * scale + offset, result in unit `to`", ("offset",)),
        Conversion(
            "normalized_to_rad",
            ("normalized",),
            "rad",
            ("at_0", "at_1"),
            _range,
            "normalized hand command in [0, 1] to radians, at_0/at_1 are the joint angles at 0 and 1",
        ),
        Conversion(
            "range_to_rad",
            ("norm_m100_100", "norm_0_100", "normalized", "ticks"),
            "rad",
            ("at_min", "at_max", "raw_min", "raw_max"),
            _range_to_rad,
            "a value inside a calibrated range to radians: raw_min -> at_min, raw_max -> at_max (raw_min/raw_max default "
            "to the unit's range ends, -100/100, 0/100, 0/1; ticks must give them)",
            ("raw_min", "raw_max"),
        ),
        Conversion(
            "ticks_to_rad",
            ("ticks",),
            "rad",
            ("resolution", "zero", "sign"),
            _ticks_to_rad,
            "encoder counts to radians: (x - zero) * 2 pi / resolution * sign (resolution = counts per turn, sign +1 or -1)",
            ("sign",),
        ),
    )
}


def _numbers(value: Any, width: int | None) -> str | None:
    """Why `value` is not one finite number or a list of `width` finite numbers (None: it is)."""
    def finite(v: Any) -> bool:
        return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)

    if finite(value):
        return None
    if isinstance(value, list) and value and all(finite(v) for v in value):
        if width is not None and len(value) != width:
            return f"a list needs one number per column ({width}), got {len(value)}"
        return None
    return f"expected a finite number, got {value!r}" + (f" (or a list of {width}, one per column)" if width and width > 1 else "")


def complete_conversion(spec: dict[str, Any] | None, units: tuple[str, ...] | list[str]) -> dict[str, Any] | None:
    """The conversion block with the defaults its raw units imply (range_to_rad's raw_min / raw_max:
    the unit's range ends, one per column when the columns' units differ)."""
    if not spec or spec.get("kind") != "range_to_rad":
        return spec
    out = dict(spec)
    for j, key in enumerate(("raw_min", "raw_max")):
        if key not in out:
            ends = [RANGE_ENDS[u][j] for u in units if u in RANGE_ENDS]
            if len(ends) == len(units) and ends:
                out[key] = ends[0] if len(set(ends)) == 1 else ends
    return out


def check_conversion(spec: Any, raw_unit: str, width: int | None = None) -> tuple[list[str], str | None]:
    """Validate one `conversion:` block for a raw unit (of an entry of `width` columns).
    Returns (problems, produced slot unit)."""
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
    spec = complete_conversion(spec, [raw_unit]) or spec
    for param in conv.params:
        if param not in spec and param not in conv.optional:
            problems.append(f"conversion.{param}: missing (required by {kind!r})")
        elif param not in spec and kind == "range_to_rad" and raw_unit not in RANGE_ENDS:
            problems.append(f"conversion.{param}: missing (raw unit {raw_unit!r} has no fixed range: give the raw value at each end)")
    known = {"kind", *conv.params, *conv.optional}
    for k in spec:
        if k not in known:
            problems.append(f"conversion.{k}: not a parameter of {kind!r} (parameters: {', '.join(conv.params) or 'none'})")
    numeric = [k for k in spec if k not in ("kind", "to") and k in known]
    for k in numeric:
        why = _numbers(spec[k], width)
        if why:
            problems.append(f"conversion.{k}: {why}")
    if problems:
        return problems, None
    p = {k: np.asarray(spec[k], np.float64) for k in numeric}
    if kind == "closed_ratio" and np.any(p["open"] == p["closed"]):
        problems.append("conversion: open and closed must differ")
    if kind == "range_to_rad" and np.any(p["raw_min"] == p["raw_max"]):
        problems.append("conversion: raw_min and raw_max must differ")
    if kind == "ticks_to_rad" and (np.any(p["resolution"] <= 0) or ("sign" in p and not np.all(np.abs(p["sign"]) == 1))):
        problems.append("conversion: resolution must be > 0 and sign +1 or -1")
    produced = spec.get("to") if kind == "linear" else conv.output_unit(raw_unit)
    return problems, produced


def apply_conversion(spec: dict[str, Any] | None, x: np.ndarray) -> np.ndarray:
    """(T, k) raw -> (T, k) slot unit; a list parameter applies per column (k entries)."""
    spec = spec or {"kind": "identity"}
    conv = CONVERSIONS[spec["kind"]]
    params = {k: np.asarray(v, np.float64) for k, v in spec.items() if k not in ("kind", "to")}
    return conv.fn(np.asarray(x, dtype=np.float64), params)
