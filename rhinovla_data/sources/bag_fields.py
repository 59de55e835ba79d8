"""Message fields of ROS bags: split a mapping field into topic + attribute path, read numeric values.

`resolve_field("/joint_states/position", topics)` -> ("/joint_states", ("position",)) (the longest
recorded topic that prefixes the field); `extract(msg, msgtype, path)` -> ((k,) float64, column
names or None): JointState position / velocity / effort are named by `msg.name`, a bare topic
reads std_msgs `.data`, geometry x/y/z(/w) and x/y/theta messages read as vectors. `series(rows)`
stacks one field over a topic's messages ((M, width), NaN where a message lacks a column).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from rhinovla_data.sources import ros

JOINT_ARRAYS = ("position", "velocity", "effort")  # sensor_msgs/JointState arrays named by msg.name


class FieldError(Exception):
    pass


def resolve_field(field: str, topics: set[str]) -> tuple[str, tuple[str, ...]] | None:
    """Split a mapping field into (topic, attribute path) using the bag's topics; None when no topic matches."""
    if field in topics:
        return field, ()
    best = max((t for t in topics if field.startswith(t.rstrip("/") + "/")), key=len, default=None)
    if best is None:
        return None
    rest = field[len(best.rstrip("/")) + 1 :]
    return best, tuple(a for a in rest.replace(".", "/").split("/") if a)


def _fields_of(msg: Any) -> list[str]:
    return [f.name for f in dataclasses.fields(msg) if not f.name.isupper() and not f.name.startswith("__")] if dataclasses.is_dataclass(msg) else []


def _numeric(obj: Any, what: str) -> np.ndarray:
    if isinstance(obj, (bool, int, float, np.integer, np.floating, np.bool_)):
        return np.array([float(obj)])
    if isinstance(obj, np.ndarray) and (np.issubdtype(obj.dtype, np.number) or obj.dtype == bool):
        return obj.astype(np.float64).reshape(-1)
    if isinstance(obj, list) and all(isinstance(x, (bool, int, float)) for x in obj):
        return np.asarray(obj, np.float64)
    if dataclasses.is_dataclass(obj):
        names = _fields_of(obj)
        for axes in (("x", "y", "z", "w"), ("x", "y", "z"), ("x", "y", "theta")):
            if tuple(names) == axes:
                return np.array([float(getattr(obj, a)) for a in axes])
    kind = getattr(obj, "__msgtype__", type(obj).__name__)
    raise FieldError(f"{what} is a {kind}, not a number or numeric array (select a numeric field below it)")


def extract(msg: Any, msgtype: str, path: tuple[str, ...]) -> tuple[np.ndarray, list[str] | None]:
    """The numeric value at `path` of a message -> ((k,) float64, column names or None).

    JointState position / velocity / effort are named by msg.name; a bare topic reads `.data`.
    """
    obj, parent = msg, None
    for depth, attr in enumerate(path):
        if not dataclasses.is_dataclass(obj) or attr not in _fields_of(obj):
            at = "/".join(path[:depth]) or "the message"
            kind = getattr(obj, "__msgtype__", msgtype)
            raise FieldError(f"{at} ({kind}) has no field {attr!r} (fields: {', '.join(_fields_of(obj)) or 'none'})")
        parent, obj = obj, getattr(obj, attr)
    if not path:
        names = _fields_of(msg)
        if msgtype.endswith("/JointState"):
            raise FieldError(f"{msgtype} holds several arrays: name one of {', '.join(JOINT_ARRAYS)} (e.g. <topic>/position)")
        if "data" in names:
            obj = msg.data
    values = _numeric(obj, "/".join(path) or msgtype)
    names = None
    if path and path[-1] in JOINT_ARRAYS and parent is not None and isinstance(getattr(parent, "name", None), list):
        names = [str(n) for n in parent.name]
    return values, names


@dataclass
class Series:
    """One mapped field over a topic's messages: (M, width) float64 values, NaN where a message lacks a column."""

    values: np.ndarray
    names: list[str] | None
    order_varies: bool
    notes: list[str]


def series(rows: list[tuple[np.ndarray, list[str] | None]], field: str) -> Series:
    notes: list[str] = []
    if any(n is not None for _, n in rows):
        columns: list[str] = []
        seen_orders = set()
        for v, n in rows:
            if n is not None and len(v):
                seen_orders.add(tuple(n))
                columns += [x for x in n if x not in columns]
        out = np.full((len(rows), len(columns)), np.nan)
        pos = {c: i for i, c in enumerate(columns)}
        bad = 0
        for r, (v, n) in enumerate(rows):
            if n is None or not len(v):
                continue
            if len(v) != len(n):
                bad += 1
                continue
            out[r, [pos[x] for x in n]] = v
        if bad:
            notes.append(f"field {field}: {bad} message(s) whose value count differs from their name count ignored (masked)")
        return Series(out, columns, len(seen_orders) > 1, notes)
    width = max((len(v) for v, _ in rows), default=0)
    out = np.full((len(rows), width), np.nan)
    for r, (v, _) in enumerate(rows):
        out[r, : len(v)] = v
    if len({len(v) for v, _ in rows}) > 1:
        notes.append(f"field {field}: array length varies between messages ({width} max); shorter ones are masked where short")
    return Series(out, None, False, notes)


def pick_stamp(ns: int | None, log_ns: int, mode: str) -> tuple[int, bool]:
    """(stamp ns, unset header) from a message's own stamp `ns` (None: it has none) and its log time.

    The message's stamp when set and mode is 'header', else log time. The flag is True when the
    message has a stamp field that is 0 (the publisher never set it).
    """
    if mode == "header" and ns is not None:
        if ns > 0:
            return ns, False
        return int(log_ns), True
    return int(log_ns), False


def ros_stamp(msg: Any) -> int | None:
    stamp = getattr(getattr(msg, "header", None), "stamp", None)
    return None if stamp is None else int(stamp.sec) * ros.NS + int(stamp.nanosec)
