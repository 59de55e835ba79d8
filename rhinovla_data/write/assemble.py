"""Apply a robot mapping to raw arrays: semantic placement into the 72-D slot space with masks.

Placement is by slot name, never by position: a joint the robot lacks leaves its slot masked
and nothing shifts. Masked slots hold exactly 0.0 so nothing can leak into a loss.
Rules enforced here (each violation is an EpisodeError reason naming the field):
- required fields must exist; optional ones that are absent or empty (0,) stay masked;
- state fields have one row per frame (N rows);
- actions sent only at `index_field` frames are held until the next command; frames before the
  first command are masked; more action rows than frames is an error;
- converted values must lie inside the nominal slot limits (a wrong unit shows up here);
- non-finite raw values are masked frame by frame and reported as warnings;
- state/action gripper polarity is verified per episode; on disagreement the state slot is
  masked with a warning, never inverted.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from rhinovla_data.contract.mapping import Entry, RobotMapping, Source
from rhinovla_data.contract.schema import SLOT_DIM, SlotSpace, slot_space
from rhinovla_data.contract.units import RATIO_TOLERANCE, apply_conversion

FieldGetter = Callable[[str], "np.ndarray | None"]
"""Returns the raw array of a field, or None when the field does not exist."""

ColumnNames = Callable[[str, "str | None"], "list[str] | None"]
"""(field, subfield) -> the column names of that field (or of its subfield), None when unknown.

Sources that select columns by `names`, or narrow a field by `subfield`, need it. A converter
builds it from the source's metadata: LeRobot feature names, AgiBot G2 field_descriptions,
JointState.name, ...
"""

SubfieldColumns = Callable[[str, str], "list[int] | None"]
"""(field, subfield) -> positions of the subfield's columns inside the field, None when absent."""

# A state/action gripper pair counts as the same polarity when their correlation exceeds this.
POLARITY_MIN_CORRELATION = 0.3
# Below this standard deviation (closed ratio) a gripper signal counts as constant.
POLARITY_MIN_STD = 0.02


@dataclass
class SlotArrays:
    """State and action of one episode in slot space.

    state, action: (N, 72) float32 in slot units; state_mask, action_mask: (N, 72) bool.
    """

    state: np.ndarray
    action: np.ndarray
    state_mask: np.ndarray
    action_mask: np.ndarray
    warnings: list[str] = field(default_factory=list)
    sources: dict[str, str] = field(default_factory=dict)  # "state.left_arm" -> field used

    @property
    def n_frames(self) -> int:
        return int(self.state.shape[0])


def _pick_source(entry: Entry, get: FieldGetter) -> tuple[Source | None, np.ndarray | None, list[str]]:
    tried = []
    for src in entry.sources:
        arr = get(src.field)
        if arr is None:
            tried.append(f"{src.field} (absent)")
            continue
        if arr.size == 0:
            tried.append(f"{src.field} (empty {arr.shape})")
            continue
        return src, arr, tried
    return None, None, tried


def _as_2d(arr: np.ndarray) -> np.ndarray:
    return arr.reshape(arr.shape[0], -1) if arr.ndim != 2 else arr


def _hold_sparse(values: np.ndarray, index: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Place commands sent at frames `index` onto n frames, holding each until the next.

    values (M, k), index (M,) strictly increasing in [0, n) -> (n, k) values, (n,) valid.
    """
    pos = np.searchsorted(index, np.arange(n), side="right") - 1  # last command at or before frame
    valid = pos >= 0
    out = np.zeros((n, values.shape[1]), dtype=np.float64)
    out[valid] = values[pos[valid]]
    return out, valid


def _columns(src: Source, shape: tuple[int, ...], subfields: SubfieldColumns | None, names: ColumnNames | None, problems: list[str]) -> list[int] | None:
    """Positions inside the field's (T, width) array that this source reads, or None (problem added)."""
    width = shape[1]
    base = list(range(width))
    if src.subfield is not None:
        found = subfields(src.field, src.subfield) if subfields else None
        if found is None:
            problems.append(f"field {src.field}: no sub-field {src.subfield!r} in the source's field descriptions")
            return None
        base = list(found)
    if src.names is not None:
        have = names(src.field, src.subfield) if names else None
        if have is None:
            problems.append(f"field {src.describe()}: the source does not name its columns, cannot select {list(src.names)}")
            return None
        missing = [n for n in src.names if n not in have]
        if missing:
            problems.append(f"field {src.describe()}: no column named {', '.join(map(repr, missing))} (has: {', '.join(have)})")
            return None
        picked = [have.index(n) for n in src.names]
    else:
        picked = list(src.index)
    if max(picked) >= len(base):
        what = f"sub-field {src.subfield!r} has {len(base)}" if src.subfield else f"shape {shape} has {width}"
        problems.append(f"field {src.field}: {what} columns, mapping reads column {max(picked)}")
        return None
    cols = [base[i] for i in picked]
    if max(cols) >= width:
        problems.append(f"field {src.field}: {width} columns, sub-field {src.subfield!r} claims column {max(cols)}")
        return None
    return cols


def _read_entry(
    kind: str,
    entry: Entry,
    get: FieldGetter,
    n: int,
    problems: list[str],
    subfields: SubfieldColumns | None = None,
    names: ColumnNames | None = None,
):
    """Returns (values (n, k) float64 raw, valid (n,) bool, source, raw columns) or None when masked/failed."""
    src, arr, tried = _pick_source(entry, get)
    if src is None:
        if entry.required:
            problems.append(f"{kind}[{entry.name}]: required field missing: tried {', '.join(tried)}")
        return None
    arr = _as_2d(np.asarray(arr))
    cols = _columns(src, arr.shape, subfields, names, problems)
    if cols is None:
        return None
    values = arr[:, cols].astype(np.float64)
    m = values.shape[0]
    if m == n:
        return values, np.ones(n, dtype=bool), src, cols
    if m > n:
        problems.append(
            f"field {src.field}: {m} rows but the episode has {n} frames "
            f"({'action length exceeds state length' if kind == 'action' else 'row count != frame count'})"
        )
        return None
    if kind == "state" or src.index_field is None:
        problems.append(f"field {src.field}: {m} rows but the episode has {n} frames and no index field places them")
        return None
    index = get(src.index_field)
    if index is None:
        problems.append(f"field {src.field}: {m} rows < {n} frames and {src.index_field} is missing")
        return None
    index = np.asarray(index).reshape(-1)
    if index.shape[0] != m:
        problems.append(f"field {src.index_field}: {index.shape[0]} entries but {src.field} has {m} rows")
        return None
    if not np.issubdtype(index.dtype, np.integer):
        if not np.all(np.isfinite(index)) or not np.all(index == np.round(index)):
            problems.append(f"field {src.index_field}: frame indices must be integers")
            return None
    index = index.astype(np.int64)
    if np.any(np.diff(index) <= 0) or index[0] < 0 or index[-1] >= n:
        problems.append(f"field {src.index_field}: frame indices must be strictly increasing within [0, {n})")
        return None
    held, valid = _hold_sparse(values, index, n)
    return held, valid, src, cols


def _polarity(state: np.ndarray, action: np.ndarray) -> tuple[bool, str]:
    """Do a state and an action closed-ratio signal move in the same sense? (agree, evidence)."""
    if state.std() > POLARITY_MIN_STD and action.std() > POLARITY_MIN_STD:
        r = float(np.corrcoef(state, action)[0, 1])
        return r > POLARITY_MIN_CORRELATION, f"correlation {r:+.2f}"
    same = float(np.abs(state - action).mean())
    flipped = float(np.abs(state - (1.0 - action)).mean())
    return same <= flipped, f"near-constant signal: mean |s - a| = {same:.2f}, mean |s - (1 - a)| = {flipped:.2f}"


def first_frame(bad: np.ndarray) -> int | None:
    """Index of the first True of a (T,) bool array, or None."""
    return int(np.argmax(bad)) if bad.any() else None


def assemble(
    mapping: RobotMapping,
    get: FieldGetter,
    n: int,
    space: SlotSpace | None = None,
    *,
    subfields: SubfieldColumns | None = None,
    names: ColumnNames | None = None,
) -> tuple[SlotArrays, list[str]]:
    """Map one episode's raw fields to slot space.

    get(field) gives raw arrays; `subfields` / `names` resolve sources that select columns by
    sub-field or by name (see ColumnNames / SubfieldColumns).

    Returns (arrays, problems). A non-empty `problems` means the episode must be quarantined;
    the caller raises it as one EpisodeError so every problem is reported at once.
    """
    space = space or slot_space()
    out = {
        "state": (np.zeros((n, SLOT_DIM), np.float32), np.zeros((n, SLOT_DIM), bool)),
        "action": (np.zeros((n, SLOT_DIM), np.float32), np.zeros((n, SLOT_DIM), bool)),
    }
    problems: list[str] = []
    warnings: list[str] = []
    sources: dict[str, str] = {}
    converted: dict[tuple[str, str], tuple[np.ndarray, np.ndarray]] = {}
    for kind in ("state", "action"):
        values_out, mask_out = out[kind]
        for entry in getattr(mapping, kind):
            read = _read_entry(kind, entry, get, n, problems, subfields, names)
            if read is None:
                continue
            raw, valid, src, cols = read
            sources[f"{kind}.{entry.name}"] = src.field
            vals = apply_conversion(entry.conversion, raw)
            finite = np.isfinite(vals)
            if not finite.all():
                bad = int((~finite).sum())
                warnings.append(f"field {src.field}: {bad} non-finite value(s) masked")
            ok = valid[:, None] & finite
            for j, slot_name in enumerate(entry.slots):
                col, okj = vals[:, j], ok[:, j]
                slot = space.slot(slot_name)
                if slot.unit == "closed_ratio":
                    if (f := first_frame(okj & ((col < -RATIO_TOLERANCE) | (col > 1 + RATIO_TOLERANCE)))) is not None:
                        problems.append(
                            f"field {src.field} column {cols[j]} frame {f}: raw {float(raw[f, j])!r} gives closed ratio "
                            f"{col[f]:.3f} outside [0, 1] (check open/closed in {mapping.path})"
                        )
                        continue
                    col = np.clip(col, 0.0, 1.0)
                lo, hi = slot.limits
                if (f := first_frame(okj & ((col < lo) | (col > hi)))) is not None:
                    problems.append(
                        f"field {src.field} column {cols[j]} frame {f}: value {col[f]:.4g} {slot.unit} outside "
                        f"the limits [{lo}, {hi}] of slot {slot.label} (rule: values inside nominal slot limits; check the unit)"
                    )
                    continue
                values_out[okj, slot.index] = col[okj]
                mask_out[okj, slot.index] = True
                converted[(kind, slot_name)] = (col, okj)
    state, state_mask = out["state"]
    action, action_mask = out["action"]
    for entry in mapping.state:
        if entry.verify_polarity_with is None:
            continue
        for slot_name in entry.slots:
            if ("state", slot_name) not in converted or ("action", slot_name) not in converted:
                continue
            s, s_ok = converted[("state", slot_name)]
            a, a_ok = converted[("action", slot_name)]
            both = s_ok & a_ok
            if not both.any():
                continue
            agree, evidence = _polarity(s[both], a[both])
            if not agree:
                idx = space.index(slot_name)
                state[:, idx] = 0.0
                state_mask[:, idx] = False
                warnings.append(
                    f"state {slot_name} ({sources[f'state.{entry.name}']}) disagrees in polarity with action "
                    f"({evidence}): state slot {space.slot(slot_name).label} masked for this episode; "
                    f"check conversion open/closed in {mapping.path}"
                )
    # Reserved slots are never written: the mapping loader rejects them; this is a second guard.
    reserved = list(space.reserved_indices)
    assert not state_mask[:, reserved].any() and not action_mask[:, reserved].any(), "reserved slot written"
    return SlotArrays(state, action, state_mask, action_mask, warnings, sources), problems
