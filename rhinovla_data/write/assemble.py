"""Apply a robot mapping to raw arrays: semantic placement into the 72-D slot space with masks.

Placement is by slot name, never by position: a joint the robot lacks leaves its slot masked
and nothing shifts. Masked slots hold exactly 0.0 so nothing can leak into a loss.
Rules enforced here (each violation of a REQUIRED entry is an EpisodeError reason naming the
field; an OPTIONAL entry that breaks one is masked with a warning naming it instead):
- required fields must exist; optional ones that are absent or empty (0,) stay masked;
- state fields have one row per frame (N rows);
- actions sent only at `index_field` frames are held until the next command; whenever an index
  field exists (also with one action row per frame) frames before its first command are masked;
  an index that runs past the frames beside one row per frame is not used (rows row by row, a
  warning); more action rows than frames is an error;
- converted values must lie inside the nominal slot limits (a wrong unit shows up here);
- non-finite raw values are masked frame by frame and reported as warnings;
- state/action gripper polarity is verified per episode; on disagreement the state slot is
  masked with a warning, never inverted; their scale agreement (median closed-ratio
  difference) is measured and warned about over the entry's `agreement_max`;
- an action entry that is an exact copy of its state is detected and handled by the mapping's
  `action_from` (kept with a warning, derived from the next state, or masked); with
  `derive_missing_actions: true` an action entry not recorded at all is derived from the next
  state too (a recording form without commands, e.g. Galbot MCAP without teleop targets), and a
  mapping with `action: []` gets the action of every state entry derived that way.
Findings of the last two are returned in `SlotArrays.checks` (kept per episode in the sidecar).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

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
    checks: dict[str, Any] = field(default_factory=dict)  # per-episode findings kept in the sidecar (see assemble)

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


FRAME_ALIGNED = np.zeros(0, np.int64)  # _frame_index: the rows are one per frame and the index does not place them


def _frame_index(src: Source, get: FieldGetter, m: int, n: int, found: list[str], notes: list[str]) -> np.ndarray | None:
    """The frames `src.index_field` names, checked: integers, strictly increasing, inside [0, n).

    With fewer rows than frames (m < n) it must give one frame per row; with one row per frame
    it only says from which frame on commands exist. An index that runs past the frames beside
    one row per frame (real AgiBot A2D files: 554 rows, index values 0..570) places nothing: it
    returns FRAME_ALIGNED (the rows are used row by row) and `notes` says so. None when absent or
    broken (`found` says why).
    """
    index = get(src.index_field)
    if index is None:
        if m < n:
            found.append(f"field {src.field}: {m} rows < {n} frames and {src.index_field} is missing")
        return None
    index = np.asarray(index).reshape(-1)
    if m < n and index.shape[0] != m:
        found.append(f"field {src.index_field}: {index.shape[0]} entries but {src.field} has {m} rows")
        return None
    if index.size == 0:
        if m < n:
            found.append(f"field {src.index_field}: empty")
            return None
        return index.astype(np.int64)  # one row per frame and no command at all: every frame masked
    if not np.issubdtype(index.dtype, np.integer):
        if not np.all(np.isfinite(index)) or not np.all(index == np.round(index)):
            found.append(f"field {src.index_field}: frame indices must be integers")
            return None
    index = index.astype(np.int64)
    steps = np.diff(index)
    if np.any(steps <= 0):
        k = int(np.argmax(steps <= 0)) + 1
        found.append(
            f"field {src.index_field}: frame indices must be strictly increasing: entry {k} is {index[k]} after {index[k - 1]}"
        )
        return None
    if index[0] < 0 or index[-1] >= n:
        if m == n:
            notes.append(
                f"field {src.index_field}: {index.shape[0]} frame indices {index[0]}..{index[-1]} run past the episode's {n} frames, "
                f"while {src.field} has one row per frame: its rows are used row by row and the index is not used"
            )
            return FRAME_ALIGNED
        found.append(f"field {src.index_field}: frame indices {index[0]}..{index[-1]} are outside the episode's frames [0, {n})")
        return None
    return index


def _read_source(kind: str, src: Source, arr: np.ndarray, get: FieldGetter, n: int, found: list[str], notes: list[str], subfields, names):
    """(values (n, k) float64 raw, valid (n,) bool, raw columns) of one source, or None (`found` says why).

    A field is (frames,) or (frames, columns): the mapping's `index` / `names` count columns of that
    layout. A field with more axes, e.g. (T, 14, 2) pairs, is refused rather than flattened, which
    would put pair members where the mapping expects joints (28 "columns" read as 14 joints)."""
    arr = np.asarray(arr)
    if arr.ndim == 0:
        found.append(f"field {src.describe()}: a single value, not one row per frame")
        return None
    if arr.ndim > 2:
        found.append(
            f"field {src.describe()}: shape {arr.shape} has {arr.ndim} axes; the mapping reads columns of a (frames,) or "
            f"(frames, columns) field (rule: a field's layout is the one the mapping declares; it is never flattened)"
        )
        return None
    arr = _as_2d(arr)
    cols = _columns(src, arr.shape, subfields, names, found)
    if cols is None:
        return None
    values = arr[:, cols].astype(np.float64) * src.scale
    m = values.shape[0]
    if m > n:
        found.append(
            f"field {src.field}: {m} rows but the episode has {n} frames "
            f"({'action length exceeds state length' if kind == 'action' else 'row count != frame count'})"
        )
        return None
    if m < n and (kind == "state" or src.index_field is None):
        found.append(f"field {src.field}: {m} rows but the episode has {n} frames and no index field places them")
        return None
    index = _frame_index(src, get, m, n, found, notes) if src.index_field is not None else None
    if m < n:
        if index is None:
            return None
        held, valid = _hold_sparse(values, index, n)
        return held, valid, cols
    valid = np.ones(n, dtype=bool)
    if index is FRAME_ALIGNED:
        return values, valid, cols
    if index is not None:  # one row per frame: frames before the first command are not supervised
        valid[: int(index[0]) if index.size else n] = False
    elif src.index_field is not None and found:
        return None
    return values, valid, cols


def _read_entry(kind: str, entry: Entry, get: FieldGetter, n: int, problems: list[str], warnings: list[str], subfields=None, names=None):
    """Returns (values (n, k) float64 raw, valid (n,) bool, source, raw columns), or None when not read.

    A required entry that cannot be read adds its reasons to `problems` (the episode is
    quarantined); an optional one (absent, or present with an unexpected shape, width, names or
    index) is masked with one warning naming why.
    """
    src, arr, tried = _pick_source(entry, get)
    if src is None:
        if entry.required:
            problems.append(f"{kind}[{entry.name}]: required field missing: tried {', '.join(tried)}")
        return None
    found: list[str] = []
    read = _read_source(kind, src, arr, get, n, found, warnings, subfields, names)
    if read is None:
        if entry.required:
            problems.extend(found)
        else:
            warnings.append(f"{kind}[{entry.name}] (optional): {'; '.join(found)}: slot(s) {', '.join(entry.slots)} masked")
        return None
    values, valid, cols = read
    return values, valid, src, cols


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


Converted = dict[tuple[str, str], tuple[np.ndarray, np.ndarray]]
"""(kind, slot name) -> (converted column (n,), frames where it is active (n,))."""


def _check_grippers(mapping: RobotMapping, space: SlotSpace, converted: Converted, state, state_mask, sources, warnings) -> dict[str, Any]:
    """Polarity and scale of every state gripper against its action (`verify_polarity_with`).

    Polarity: on disagreement the state slot is masked with a warning, never inverted. Scale:
    the median |closed ratio(state) - closed ratio(action)| over frames where both are active,
    returned per slot ({slot: {"median_abs_diff", "frames", "max"}}); above the entry's
    `agreement_max` a warning says so (the slot is kept: a lagging or differently scaled
    gripper is still a gripper, but its two streams do not mean the same opening).
    """
    found: dict[str, Any] = {}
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
                found[slot_name] = {"polarity": "disagrees", "evidence": evidence, "frames": int(both.sum())}
                continue
            diff = float(np.median(np.abs(s[both] - a[both])))
            found[slot_name] = {"median_abs_diff": round(diff, 4), "frames": int(both.sum()), "max": entry.agreement_max}
            if diff > entry.agreement_max:
                warnings.append(
                    f"state {slot_name} ({sources[f'state.{entry.name}']}) and its action differ by a median closed ratio of "
                    f"{diff:.3f} over {int(both.sum())} frames (rule: <= {entry.agreement_max:g}, state[{entry.name}].agreement_max "
                    f"in {mapping.path}): check the open/closed calibration of state[{entry.name}].conversion"
                )
    return found


def _next_state(idx: list[int], state, state_mask, action, action_mask, within: np.ndarray | None = None) -> None:
    """action[t, idx] = state[t+1, idx] where the next state is active (and, given `within` (n,),
    only at those frames: a recorded stream's commanded frames); the last frame is masked."""
    action[:, idx] = 0.0
    action_mask[:, idx] = False
    action[:-1, idx] = state[1:, idx]
    action_mask[:-1, idx] = state_mask[1:, idx]
    if within is not None:
        action_mask[:, idx] &= within[:, None]
    action[:, idx] *= action_mask[:, idx]


def _check_action_copies(mapping: RobotMapping, space: SlotSpace, converted: Converted, state, state_mask, action, action_mask, sources, warnings) -> list[dict[str, Any]]:
    """Action entries whose recorded stream is an exact copy of the state of the same slots.

    A copy is: equal on every frame where both are active (>= 2 frames) while the state moves.
    It is then handled by the mapping's `action_from` (contract/mapping.ACTION_FROM): kept,
    derived from the next state (action[t] = state[t+1], the last frame masked) or masked.
    """
    out = []
    for entry in mapping.action:
        cols = [(converted.get(("state", sl)), converted.get(("action", sl))) for sl in entry.slots]
        if any(sc is None or ac is None for sc, ac in cols):
            continue
        both = np.logical_and.reduce([sc[1] & ac[1] for sc, ac in cols])
        if both.sum() < 2:
            continue
        same = all(np.array_equal(sc[0][both], ac[0][both]) for sc, ac in cols)
        moves = any(np.ptp(sc[0][both]) > 0 for sc, _ in cols)
        if not (same and moves):
            continue
        idx = [space.index(sl) for sl in entry.slots]
        policy = mapping.action_from
        if policy == "next_state":  # frames the recording did not command (index rule) stay masked
            _next_state(idx, state, state_mask, action, action_mask, within=action_mask[:, idx].any(axis=1))
            done = "action derived from the next state (action_from: next_state; last frame masked)"
        elif policy == "mask":
            action[:, idx] = 0.0
            action_mask[:, idx] = False
            done = "action slots masked (action_from: mask)"
        else:
            done = "kept as recorded (set action_from: next_state or mask in the robot YAML to change it)"
        state_entry = next(e.name for e in mapping.state if set(entry.slots) & set(e.slots))
        warnings.append(
            f"action[{entry.name}] ({sources[f'action.{entry.name}']}) is an exact copy of state[{state_entry}] "
            f"({sources[f'state.{state_entry}']}) over {int(both.sum())} frames: {done}"
        )
        out.append({"entry": entry.name, "frames": int(both.sum()), "policy": policy})
    return out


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
    get = functools.cache(get)  # each field read once per episode: entries often read two parts of one field
    out = {
        "state": (np.zeros((n, SLOT_DIM), np.float32), np.zeros((n, SLOT_DIM), bool)),
        "action": (np.zeros((n, SLOT_DIM), np.float32), np.zeros((n, SLOT_DIM), bool)),
    }
    problems: list[str] = []
    warnings: list[str] = []
    sources: dict[str, str] = {}
    converted: dict[tuple[str, str], tuple[np.ndarray, np.ndarray]] = {}
    unrecorded: list[Entry] = []  # action entries with no recorded stream, under derive_missing_actions
    for kind in ("state", "action"):
        values_out, mask_out = out[kind]
        for entry in getattr(mapping, kind):
            if kind == "action" and mapping.derive_missing_actions and _pick_source(entry, get)[0] is None:
                unrecorded.append(entry)  # derived from the next state below
                continue
            read = _read_entry(kind, entry, get, n, problems, warnings, subfields, names)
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
            # a value outside its slot's range quarantines the episode for a required entry; an
            # optional entry's slot is masked with a warning instead
            bad_value = problems.append if entry.required else (lambda m, e=entry: warnings.append(f"{kind}[{e.name}] (optional): {m}: slot masked"))
            for j, slot_name in enumerate(entry.slots):
                col, okj = vals[:, j], ok[:, j]
                slot = space.slot(slot_name)
                if slot.unit == "closed_ratio":
                    if (f := first_frame(okj & ((col < -RATIO_TOLERANCE) | (col > 1 + RATIO_TOLERANCE)))) is not None:
                        bad_value(
                            f"field {src.field} column {cols[j]} frame {f}: raw {float(raw[f, j])!r} gives closed ratio "
                            f"{col[f]:.3f} outside [0, 1] (check open/closed in {mapping.path})"
                        )
                        continue
                    col = np.clip(col, 0.0, 1.0)
                lo, hi = slot.limits
                if (f := first_frame(okj & ((col < lo) | (col > hi)))) is not None:
                    bad_value(
                        f"field {src.field} column {cols[j]} frame {f}: value {col[f]:.4g} {slot.unit} outside "
                        f"the limits [{lo}, {hi}] of slot {slot.label} (rule: values inside nominal slot limits; check the unit)"
                    )
                    continue
                values_out[okj, slot.index] = col[okj]
                mask_out[okj, slot.index] = True
                converted[(kind, slot_name)] = (col, okj)
    state, state_mask = out["state"]
    action, action_mask = out["action"]
    checks: dict[str, Any] = {}
    agreement = _check_grippers(mapping, space, converted, state, state_mask, sources, warnings)
    if agreement:
        checks["gripper_agreement"] = agreement
    copies = _check_action_copies(mapping, space, converted, state, state_mask, action, action_mask, sources, warnings)
    if copies:
        checks["action_copies"] = copies
    implicit = not mapping.action and mapping.derive_missing_actions  # `action: []`: every state entry's action is derived
    for entry in unrecorded + (list(mapping.state) if implicit else []):
        idx = [space.index(sl) for sl in entry.slots]
        tried = ", ".join(src.field for src in entry.sources)
        if not state_mask[:, idx].any(axis=0).all():  # no state to derive it from
            if entry.required and not implicit:
                problems.append(f"action[{entry.name}]: required field missing: tried {tried}, and its state slots are not all recorded to derive it")
            continue
        _next_state(idx, state, state_mask, action, action_mask)
        why = f"not recorded ({tried} absent)" if not implicit else f"the mapping lists no action (action: []), state[{entry.name}] is recorded"
        warnings.append(f"action[{entry.name}]: {why}: derived from the next state (action_from: next_state; last frame masked)")
        checks.setdefault("derived_actions", []).append({"entry": entry.name, "policy": "next_state"})
    if not problems and n > 0 and not state_mask.any() and not action_mask.any():
        problems.append(
            "no active slot: the mapping wrote no state and no action value on any frame of this episode "
            "(rule: an episode has at least one active slot; check the mapping's fields against the source)"
        )
    # Reserved slots are never written: the mapping loader rejects them; this is a second guard.
    reserved = list(space.reserved_indices)
    assert not state_mask[:, reserved].any() and not action_mask[:, reserved].any(), "reserved slot written"
    return SlotArrays(state, action, state_mask, action_mask, warnings, sources, checks), problems
