"""Per-robot mappings (`schemas/robots/*.yaml`): raw field -> slot, unit, conversion, views.

A mapping is data; this module validates it against the slot space and the View Registry
when it is loaded, collecting every problem of the file into one SchemaError, e.g.

    schemas/robots/x.yaml: state[left_arm].slots[3]: unknown slot 'arm0_jont3' (did you mean 'arm0_joint3'?)
    schemas/robots/x.yaml: action[base].slots[0]: 'reserved_61' is reserved (D61-D71 are always masked)
    schemas/robots/x.yaml: state[head].unit[1]: unit mismatch: raw 'deg' with conversion 'identity' gives 'deg', slot 'head_yaw' is 'rad'
"""

from __future__ import annotations

import dataclasses
import functools
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rhinovla_data.contract.errors import SchemaError
from rhinovla_data.contract.problems import Problems, did_you_mean
from rhinovla_data.contract.schema import (
    SlotSpace, ViewRegistry, file_sha256, load_yaml, parse_yaml_text, schema_dir, slot_space, view_registry,
)
from rhinovla_data.contract.units import RAW_UNITS, check_conversion, complete_conversion

TOP_KEYS = {
    "robot": True,
    "description": False,
    "instance_id": True,
    "converter": True,
    "slot_schema_version": True,
    "fps": True,
    "state": True,
    "action": True,
    "views": True,
    "action_from": False,
    "derive_missing_actions": False,
}
ENTRY_KEYS = {"name", "sources", "slots", "unit", "conversion", "required", "verify_polarity_with", "agreement_max"}
SOURCE_KEYS = {"field", "subfield", "index", "names", "index_field", "scale"}
VIEW_KEYS = {"camera", "source", "role", "modality", "required", "size"}

# What to do with an action entry whose recorded stream is an exact copy of the state it
# supervises (real AgiBot recordings store action/joint/position == state/joint/position):
ACTION_FROM = {
    "recorded": "keep the recorded action; warn and record the copy in the sidecar (default)",
    "next_state": "derive action[t] = state[t+1] for the copied entry (and, with derive_missing_actions: true, for an action entry not recorded at all whose state slots are); the last frame is masked",
    "mask": "mask the copied entry's action slots",
}
MAX_INSTANCE_ID = 2**63 - 1  # instance_id is an int64 column of every frame
# Default bound on the median |closed ratio(state) - closed ratio(action)| of a gripper pair.
AGREEMENT_MAX = 0.1


@dataclass(frozen=True)
class Source:
    """One place a raw value can come from, optionally sparse at the frames in `index_field`.

    Columns are chosen by position (`index`) or by name (`names`, resolved by the converter from
    the source's own metadata, e.g. JointState.name or LeRobot feature names). `scale` brings a
    source recorded at another scale to the entry's unit (e.g. a raw 0..100 gripper given in m). `subfield` first
    narrows `field` to a named group of columns (e.g. an AgiBot G2 `field_descriptions` entry),
    so a mapping never depends on where that group sits in a given archive.
    """

    field: str
    index: tuple[int, ...] | None = None
    index_field: str | None = None
    subfield: str | None = None
    names: tuple[str, ...] | None = None
    scale: float = 1.0  # raw values x scale are in the entry's `unit` (one form of a robot records another scale)

    def describe(self) -> str:
        return f"{self.field}[{self.subfield}]" if self.subfield else self.field


@dataclass(frozen=True)
class Entry:
    """A group of raw columns written to slots. The first source whose field exists is used."""

    name: str
    sources: tuple[Source, ...]
    slots: tuple[str, ...]
    slot_indices: tuple[int, ...]
    units: tuple[str, ...]  # raw unit per column
    conversion: dict[str, Any] | None
    required: bool
    verify_polarity_with: str | None
    agreement_max: float = AGREEMENT_MAX  # gripper pairs: warn above this median closed-ratio difference


@dataclass(frozen=True)
class ViewSpec:
    camera: str
    source: str  # where the frames are, in the converter's terms (file pattern, video key, topic)
    role: str
    modality: str
    key: str  # observation.images.{role}_{modality}
    alternatives: tuple[str, ...] = ()  # further sources, tried in order (a robot recorded in two formats)
    required: bool = True  # False: absent from every episode -> dropped; from some -> those quarantined
    size: tuple[int, int] | None = None  # (height, width) of the dataset's view; other sizes are resized
    size_pinned: bool = False  # True: `size` was not declared but fixed by the run from its first episode
    encode: bool = False  # True: never stream-copy this view (a run whose episodes record it in mixed forms)

    @property
    def copyable(self) -> bool:
        """May episodes' mp4s be stream-copied into this view? Not with a declared size (episodes
        of other sizes are resized, so every episode is encoded) or when the run asks to encode."""
        return not self.encode and (self.size is None or self.size_pinned)

    @property
    def candidates(self) -> tuple[str, ...]:
        return (self.source, *self.alternatives)

    def pick(self, available) -> ViewSpec | None:
        """This view bound to the first candidate source in `available`, or None."""
        for c in self.candidates:
            if c in available:
                return dataclasses.replace(self, source=c, alternatives=())
        return None


@dataclass(frozen=True)
class RobotMapping:
    robot: str
    description: str
    instance_id: int
    converter: str
    fps: int
    slot_schema_version: int
    state: tuple[Entry, ...]
    action: tuple[Entry, ...]
    views: tuple[ViewSpec, ...]
    path: str
    document: dict[str, Any] = field(repr=False, compare=False)
    action_from: str = "recorded"  # one of ACTION_FROM
    derive_missing_actions: bool = False  # with action_from next_state: unrecorded action entries from the next state

    @functools.cached_property
    def sha256(self) -> str:
        return file_sha256(Path(self.path))

    def entry(self, kind: str, name: str) -> Entry:
        return next(e for e in getattr(self, kind) if e.name == name)

    def select_views(self, wanted: list[str]) -> RobotMapping:
        """This mapping with only the views named in `wanted` (feature key, `{role}_{modality}`
        or camera name), in the mapping's order. Raises SchemaError naming unknown ones."""
        def names(v: ViewSpec) -> set[str]:
            return {v.key, v.key.removeprefix("observation.images."), v.camera}

        unknown = [w for w in wanted if not any(w in names(v) for v in self.views)]
        if unknown:
            known = ", ".join(v.key.removeprefix("observation.images.") for v in self.views) or "none"
            raise SchemaError(self.path, [f"--views: unknown view {', '.join(map(repr, unknown))} (this robot's views: {known})"])
        return dataclasses.replace(self, views=tuple(v for v in self.views if names(v) & set(wanted)))

    def declared_slots(self, kind: str) -> tuple[int, ...]:
        """Slot indices this robot can activate in `state` or `action` (sorted)."""
        return tuple(sorted(i for e in getattr(self, kind) for i in e.slot_indices))


def _parse_entries(kind: str, rows: Any, space: SlotSpace, problems: Problems) -> list[Entry]:
    if not isinstance(rows, list):
        problems.append(f"{kind}: must be a list of entries")
        return []
    entries: list[Entry] = []
    names: set[str] = set()
    owner: dict[str, str] = {}  # slot name -> entry that writes it
    for where, i, row in problems.mappings(kind, rows, ENTRY_KEYS, label="name"):
        name = row.get("name", f"#{i}")
        if name in names:
            problems.append(f"{where}.name: duplicate entry name")
        names.add(name)
        slots = row.get("slots")
        if not isinstance(slots, list) or not slots:
            problems.append(f"{where}.slots: must be a non-empty list of slot names")
            continue
        ok = True
        indices = []
        for j, slot in enumerate(slots):
            if not isinstance(slot, str) or not space.has(slot):
                known = [s.name for s in space.slots]
                problems.append(f"{where}.slots[{j}]: unknown slot {slot!r}{did_you_mean(str(slot), known)}")
                ok = False
                continue
            s = space.slot(slot)
            if s.group == space.reserved_group:
                problems.append(f"{where}.slots[{j}]: {slot!r} is reserved (D61-D71 are always masked and never written)")
                ok = False
            if slot in owner:
                problems.append(f"{where}.slots[{j}]: duplicate slot {slot!r} (already written by {kind}[{owner[slot]}])")
                ok = False
            owner[slot] = name
            indices.append(s.index)
        unit = row.get("unit")
        units = [unit] * len(slots) if isinstance(unit, str) else unit
        if not isinstance(units, list) or len(units) != len(slots):
            problems.append(f"{where}.unit: give one unit or one per slot ({len(slots)}), got {unit!r}")
            ok = False
            units = []
        for j, u in enumerate(units):
            if u not in RAW_UNITS:
                problems.unknown_value(f"{where}.unit[{j}]", "unit", u, RAW_UNITS)
                ok = False
                continue
            conv_problems, produced = check_conversion(row.get("conversion"), u, len(slots))
            for p in conv_problems:
                problems.append(f"{where}.{p}")
            if conv_problems:
                ok = False
            elif ok and produced != space.slot(slots[j]).unit:
                kind_name = (row.get("conversion") or {}).get("kind", "identity")
                problems.append(
                    f"{where}.unit[{j}]: unit mismatch: raw {u!r} with conversion {kind_name!r} gives "
                    f"{produced!r}, slot {slots[j]!r} is {space.slot(slots[j]).unit!r}"
                )
                ok = False
        sources = []
        raw_sources = row.get("sources")
        if not isinstance(raw_sources, list) or not raw_sources:
            problems.append(f"{where}.sources: must be a non-empty list of {{field, index}}")
            ok = False
            raw_sources = []
        for k, src in enumerate(raw_sources):
            swhere = f"{where}.sources[{k}]"
            if not isinstance(src, dict) or not isinstance(src.get("field"), str):
                problems.append(f"{swhere}: must be a mapping with a string `field`")
                ok = False
                continue
            problems.unknown_keys(swhere, src, SOURCE_KEYS)
            index, col_names = src.get("index"), src.get("names")
            if (index is None) == (col_names is None):
                problems.append(f"{swhere}: give exactly one of `index` (column positions) or `names` (column names)")
                ok = False
                continue
            if col_names is not None:
                if not isinstance(col_names, list) or len(col_names) != len(slots) or not all(isinstance(x, str) for x in col_names):
                    problems.append(f"{swhere}.names: expected {len(slots)} column names (one per slot), got {col_names!r}")
                    ok = False
                    continue
            elif (
                not isinstance(index, list)
                or len(index) != len(slots)
                or not all(isinstance(x, int) and not isinstance(x, bool) and x >= 0 for x in index)
            ):
                problems.append(f"{swhere}.index: expected {len(slots)} column indices >= 0 (one per slot), got {index!r}")
                ok = False
                continue
            scale = src.get("scale", 1.0)
            if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not math.isfinite(scale) or scale == 0:
                problems.append(f"{swhere}.scale: expected a finite non-zero number, got {scale!r}")
                ok = False
                continue
            subfield = src.get("subfield")
            if subfield is not None and not isinstance(subfield, str):
                problems.append(f"{swhere}.subfield: expected a name, got {subfield!r}")
                ok = False
                continue
            sources.append(
                Source(
                    src["field"],
                    tuple(index) if index is not None else None,
                    src.get("index_field"),
                    subfield,
                    tuple(col_names) if col_names is not None else None,
                    float(scale),
                )
            )
        required = row.get("required", True)
        if not isinstance(required, bool):
            problems.append(f"{where}.required: expected true/false, got {required!r}")
        agreement = row.get("agreement_max", AGREEMENT_MAX)
        if "agreement_max" in row and row.get("verify_polarity_with") is None:
            problems.append(f"{where}.agreement_max: only a gripper entry with verify_polarity_with is checked for agreement")
        if isinstance(agreement, bool) or not isinstance(agreement, (int, float)) or not 0 < agreement <= 1:
            problems.append(f"{where}.agreement_max: expected a closed-ratio difference in (0, 1], got {agreement!r}")
            ok = False
        if ok:
            entries.append(
                Entry(
                    name=name,
                    sources=tuple(sources),
                    slots=tuple(slots),
                    slot_indices=tuple(indices),
                    units=tuple(units),
                    conversion=complete_conversion(row.get("conversion"), units),
                    required=bool(required),
                    verify_polarity_with=row.get("verify_polarity_with"),
                    agreement_max=float(agreement),
                )
            )
    return entries


def _parse_views(rows: Any, registry: ViewRegistry, problems: Problems) -> list[ViewSpec]:
    if not isinstance(rows, list):
        problems.append("views: must be a list (empty for a robot recorded without cameras)")
        return []
    views: list[ViewSpec] = []
    keys: dict[str, str] = {}
    for where, i, row in problems.mappings("views", rows, VIEW_KEYS, label="camera"):
        camera = row.get("camera", f"#{i}")
        src = row.get("source")
        if isinstance(src, list) and src and all(isinstance(x, str) for x in src):
            row = {**row, "source": src[0]}
            alternatives = tuple(src[1:])
        else:
            alternatives = ()
        missing = [k for k in ("camera", "source", "role", "modality") if not isinstance(row.get(k), str)]
        if missing:
            problems.append(f"{where}: missing {', '.join(missing)}")
            continue
        try:
            key = registry.feature_key(row["role"], row["modality"])
        except KeyError as err:
            problems.append(f"{where}: {err.args[0]}")
            continue
        if key in keys:
            problems.append(f"{where}: view {key!r} already used by camera {keys[key]!r} (one camera per role and modality)")
            continue
        required = row.get("required", True)
        if not isinstance(required, bool):
            problems.append(f"{where}.required: expected true/false, got {required!r}")
            continue
        size = row.get("size")
        if size is not None and not (
            isinstance(size, list) and len(size) == 2 and all(isinstance(x, int) and not isinstance(x, bool) and x > 0 for x in size)
        ):
            problems.append(f"{where}.size: expected [height, width] in pixels, got {size!r}")
            continue
        keys[key] = camera
        views.append(ViewSpec(camera, row["source"], row["role"], row["modality"], key, alternatives, required, tuple(size) if size else None))
    return views


TODO = "TODO"  # what a drafted mapping (`rhinovla-convert lerobot SRC --draft-mapping FILE`) leaves for its user to decide


def todo_places(doc: Any, where: str = "") -> list[str]:
    """Where a parsed YAML still holds a value containing TODO (`state[arm0].unit`, `views[cam0].role`, ...)."""
    if isinstance(doc, str):
        return [where or "(top level)"] if TODO in doc else []
    if isinstance(doc, dict):
        return [p for k, v in doc.items() for p in todo_places(v, f"{where}.{k}" if where else str(k))]
    if isinstance(doc, list):
        out = []
        for i, v in enumerate(doc):
            label = v.get("name", v.get("camera")) if isinstance(v, dict) else None
            out += todo_places(v, f"{where}[{label if isinstance(label, str) and TODO not in label else i}]")
        return out
    return []


def parse_robot_mapping(doc: Any, path: str, space: SlotSpace | None = None, registry: ViewRegistry | None = None) -> RobotMapping:
    """Validate a parsed robot YAML. Raises SchemaError listing every problem in the file.

    A mapping that still holds a TODO value (a draft) is refused first, naming every place."""
    space = space or slot_space()
    registry = registry or view_registry()
    if not isinstance(doc, dict):
        raise SchemaError(path, ["top level must be a mapping"])
    todos = todo_places(doc)
    if todos:
        raise SchemaError(path, [
            f"{w}: still {TODO} (a drafted mapping: decide this value from the comment above it, or delete the entry, then convert)"
            for w in todos
        ])
    problems = Problems()
    for key, required in TOP_KEYS.items():
        if required and key not in doc:
            problems.append(f"{key}: missing required key")
    problems.unknown_keys("", doc, TOP_KEYS)
    if "slot_schema_version" in doc and doc["slot_schema_version"] != space.version:
        problems.append(
            f"slot_schema_version: {doc['slot_schema_version']!r} but {Path(space.path).name} is version {space.version}"
        )
    iid = doc.get("instance_id")
    if "instance_id" in doc and (not isinstance(iid, int) or isinstance(iid, bool) or not 0 <= iid <= MAX_INSTANCE_ID):
        problems.append(f"instance_id: expected an integer in [0, {MAX_INSTANCE_ID}] (the dataset's int64 column), got {iid!r}")
    for key in ("robot", "converter"):  # names: a robot's, and the raw-format family that reads it
        if key in doc and (not isinstance(doc[key], str) or not doc[key].strip()):
            problems.append(f"{key}: expected a name, got {doc[key]!r}")
    fps = doc.get("fps")
    if "fps" in doc and (not isinstance(fps, int) or isinstance(fps, bool) or fps <= 0):
        problems.append(f"fps: expected a positive integer, got {fps!r}")
    state = _parse_entries("state", doc.get("state", []), space, problems)
    action = _parse_entries("action", doc.get("action", []), space, problems)
    action_names = {e.name: e for e in action}
    for e in state:
        target = e.verify_polarity_with
        if target is None:
            continue
        if not isinstance(target, str):
            problems.append(f"state[{e.name}].verify_polarity_with: expected the name of an action entry, got {target!r}")
        elif target not in action_names:
            problems.append(f"state[{e.name}].verify_polarity_with: no action entry named {target!r}")
        elif action_names[target].slots != e.slots:
            problems.append(
                f"state[{e.name}].verify_polarity_with: action[{target}] writes {list(action_names[target].slots)}, "
                f"not the same slots {list(e.slots)}"
            )
    views = _parse_views(doc.get("views"), registry, problems)
    action_from = doc.get("action_from", "recorded")
    if action_from not in ACTION_FROM:
        problems.unknown_value("action_from", "action_from policy", action_from, ACTION_FROM)
    derive = doc.get("derive_missing_actions", False)
    if not isinstance(derive, bool):
        problems.append(f"derive_missing_actions: expected true/false, got {derive!r}")
    elif derive and action_from != "next_state":
        problems.append("derive_missing_actions: true needs action_from: next_state (the derivation it enables)")
    if problems:
        raise SchemaError(path, problems)
    return RobotMapping(
        robot=doc["robot"],
        description=doc.get("description", ""),
        instance_id=iid,
        converter=doc["converter"],
        fps=fps,
        slot_schema_version=doc["slot_schema_version"],
        state=tuple(state),
        action=tuple(action),
        views=tuple(views),
        path=path,
        document=doc,
        action_from=action_from,
        derive_missing_actions=derive is True,
    )


def layout_problems(mapping: RobotMapping, widths: dict[str, int]) -> list[str]:
    """Required entries that no source can serve under a declared layout ({field: columns}).

    For sources whose schema is known before any episode is read (a TFDS features.json): a field
    the schema lacks, or a column index past its width, fails every episode alike, so it is a
    mapping error to report before anything is written, not something to quarantine N times.
    """
    problems = []
    for kind, entries in (("state", mapping.state), ("action", mapping.action)):
        for e in entries:
            why = []
            for s in e.sources:
                if s.field not in widths:
                    why.append(f"no field {s.field!r}")
                elif s.index is not None and max(s.index) >= widths[s.field]:
                    why.append(f"{s.field} is declared {widths[s.field]} wide, the mapping reads column {max(s.index)}")
                else:
                    break
            else:
                if e.required:
                    problems.append(f"{kind}[{e.name}]: {'; '.join(why)}")
    return problems


def mapping_from_text(text: str, path: str) -> RobotMapping:
    """The mapping whose YAML file held exactly `text` (as a dataset records it), named by `path`
    (where that file was); its sha256 is the text's, as `file_sha256` of that file was."""
    import hashlib

    mapping = parse_robot_mapping(parse_yaml_text(text, path), path)
    mapping.__dict__["sha256"] = hashlib.sha256(text.encode("utf-8")).hexdigest()  # the cached_property's value: no file to read
    return mapping


def load_robot_mapping(path: str | Path) -> RobotMapping:
    p = Path(path)
    return parse_robot_mapping(load_yaml(p), str(p))


@functools.cache
def robot_mappings(directory: str | None = None) -> dict[str, RobotMapping]:
    """All robots shipped in `schemas/robots/`, by name. Robot names and instance_ids are unique."""
    d = Path(directory) if directory else schema_dir() / "robots"
    out: dict[str, RobotMapping] = {}
    ids: dict[int, str] = {}
    for p in sorted(d.glob("*.yaml")):
        m = load_robot_mapping(p)
        problems = []
        if m.robot != p.stem:
            problems.append(f"robot: {m.robot!r} must equal the file name {p.stem!r}")
        if m.instance_id in ids:
            problems.append(f"instance_id: {m.instance_id} already used by robot {ids[m.instance_id]!r}")
        if problems:
            raise SchemaError(str(p), problems)
        ids[m.instance_id] = m.robot
        out[m.robot] = m
    return out


_TOP_LINE = re.compile(r"^(robot|instance_id):[ \t]*['\"]?([^'\"#\s]+)", re.MULTILINE)


@functools.cache
def shipped_ids(directory: str | None = None) -> dict[str, int]:
    """{robot: instance_id} of the shipped robots, read from each file's top-level `robot:` and
    `instance_id:` lines: the ids a user mapping is checked against without parsing 20 files
    (~25 ms at every start). tests/rhinovla_data/contract checks it equals `robot_mappings()`."""
    d = Path(directory) if directory else schema_dir() / "robots"
    out: dict[str, int] = {}
    for p in sorted(d.glob("*.yaml")):
        top = dict(m.groups() for m in _TOP_LINE.finditer(p.read_text(encoding="utf-8")))
        if set(top) != {"robot", "instance_id"} or not top["instance_id"].isdigit():  # not the shipped layout: parse them all
            return {m.robot: m.instance_id for m in robot_mappings(directory).values()}
        out[top["robot"]] = int(top["instance_id"])
    return out


def family_key(name: str) -> str:
    """A converter family as robot YAMLs name it (`agibot-g2` is written `agibot_g2`)."""
    return name.replace("-", "_")


def get_robot_mapping(name_or_path: str, family: str | None = None) -> RobotMapping:
    """A shipped robot by name, or a mapping YAML by path. Unknown names list the known ones.

    `family`: the converter family that will read the raw data (`rhinovla-convert FAMILY`); a
    mapping whose `converter:` names another family is refused (SchemaError naming both): its
    field names describe another raw format, so it would read the wrong fields or none."""
    mapping = _robot_mapping(name_or_path)
    if family is not None and family_key(mapping.converter) != family_key(family):
        raise SchemaError(mapping.path, [
            f"converter: {mapping.converter!r}, but this is `rhinovla-convert {family}` (rule: a mapping is read by the family "
            f"its converter: names; use `rhinovla-convert {mapping.converter.replace('_', '-')}`, or a mapping with converter: {family_key(family)})"
        ])
    return mapping


def _robot_mapping(name_or_path: str) -> RobotMapping:
    if name_or_path.endswith((".yaml", ".yml")) or "/" in name_or_path or Path(name_or_path).exists():
        mapping = load_robot_mapping(name_or_path)  # a path (a directory or a typo'd file is named as such)
        shipped = shipped_ids()
        taken = {iid: robot for robot, iid in shipped.items()}
        rule = "one instance_id routes one robot's adapter"
        if taken.get(mapping.instance_id, mapping.robot) != mapping.robot:
            raise SchemaError(name_or_path, [
                f"instance_id: {mapping.instance_id} is already robot {taken[mapping.instance_id]!r} (schemas/robots/); "
                f"{rule}: give {mapping.robot!r} an unused id (free: >= {max(taken) + 1})"
            ])
        if mapping.robot in shipped and shipped[mapping.robot] != mapping.instance_id:
            raise SchemaError(name_or_path, [
                f"instance_id: robot {mapping.robot!r} is instance_id {shipped[mapping.robot]} in schemas/robots/, "
                f"not {mapping.instance_id}; {rule}: keep its id or rename the robot"
            ])
        return mapping
    if (mapping := _shipped(name_or_path)) is not None:
        return mapping
    robots = robot_mappings()
    if name_or_path not in robots:
        raise KeyError(f"unknown robot {name_or_path!r}; known robots: {', '.join(sorted(robots))}")
    return robots[name_or_path]


@functools.cache
def _shipped(name: str) -> RobotMapping | None:
    """The shipped robot `name` from its own file (robot_mappings() parses all of them), or None."""
    if name not in shipped_ids():
        return None
    mapping = load_robot_mapping(schema_dir() / "robots" / f"{name}.yaml")
    return mapping if mapping.robot == name else None
