"""The per-frame feature names of the slot contract (SPEC section 3).

The masks stand outside lerobot's `observation*` / `action*` namespaces: lerobot treats every
`observation*` key as a policy state input and every `action*` key as an action, so masks named
there would enter its normalizer. Datasets written before the rename carry LEGACY_MASKS; readers
accept them (`resolve`) and `rhinovla-stats DIR --migrate` rewrites them.
"""

from __future__ import annotations

from collections.abc import Iterable

STATE = "observation.state"  # (72,) float32, slot units
ACTION = "action"  # (72,) float32, slot units
STATE_MASK = "mask.state"  # (72,) bool
ACTION_MASK = "mask.action"  # (72,) bool
INSTANCE_ID = "instance_id"  # (1,) int64
VECTORS = (STATE, STATE_MASK, ACTION, ACTION_MASK)
DEPTH_UNIT = "mm"  # lerobot's `depth_unit` of our depth views: uint16 frames in millimetres

LEGACY_MASKS = {"observation.state_mask": STATE_MASK, "action_mask": ACTION_MASK}  # old name -> name
CURRENT_TO_LEGACY = {new: old for old, new in LEGACY_MASKS.items()}


def resolve(wanted: Iterable[str], available: Iterable[str]) -> dict[str, str]:
    """{wanted column: the column to read}; a mask absent under its name is read under its legacy name."""
    have = set(available)
    return {c: CURRENT_TO_LEGACY[c] if c not in have and CURRENT_TO_LEGACY.get(c) in have else c for c in wanted}


def legacy_names(available: Iterable[str]) -> list[str]:
    """The legacy mask names a dataset still uses (empty for a current dataset)."""
    return [c for c in available if c in LEGACY_MASKS]
