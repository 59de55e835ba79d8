"""The 72-D slot space and the View Registry, loaded from the YAML files in `schemas/`.

Both files are data; this module validates them on load and gives typed, immutable views:

    space = slot_space()            # SlotSpace, 72 slots
    space.index("gripper_0")        # -> 14
    views = view_registry()         # ViewRegistry
    views.feature_key("head", "rgb")  # -> "observation.images.head_rgb"
"""

from __future__ import annotations

import functools
import hashlib
import io
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from rhinovla_data.contract.errors import SchemaError
from rhinovla_data.contract.inputs import RULE as INPUT_RULE
from rhinovla_data.contract.inputs import file_kind
from rhinovla_data.contract.problems import Problems

SLOT_DIM = 72
_BASE_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # libyaml when the wheel has it: ~10x faster


class _StrictLoader(_BASE_LOADER):  # type: ignore[misc, valid-type]
    """Safe loading that refuses a key given twice in one mapping (YAML's "last wins" hides edits)."""

    def construct_mapping(self, node, deep=False):
        seen: dict = {}
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f"duplicate key {key!r} (first at line {seen[key] + 1}; rule: every key once)", key_node.start_mark
                )
            seen[key] = key_node.start_mark.line
        return super().construct_mapping(node, deep=deep)


_SAFE_LOADER = _StrictLoader
MAX_YAML_NODES = 100_000  # nodes after expanding aliases; a robot file has ~2,000, a mixture fewer
SHORT_YAML = MAX_YAML_NODES // 2 - 1  # characters: a text this short without anchors holds fewer nodes (_load_bounded)


def _expanded_nodes(root: yaml.Node) -> int:
    """How many nodes the document has once every alias is expanded (memoised: linear in the file)."""
    sizes: dict[int, int] = {}
    order, stack = [], [root]
    while stack:  # iterative post-order: deep documents must not hit the recursion limit
        node = stack.pop()
        if id(node) in sizes:
            continue
        sizes[id(node)] = 0
        order.append(node)
        if isinstance(node, yaml.SequenceNode):
            stack.extend(node.value)
        elif isinstance(node, yaml.MappingNode):
            stack.extend(n for pair in node.value for n in pair)
    for node in reversed(order):
        kids = node.value if isinstance(node, yaml.SequenceNode) else [n for pair in node.value for n in pair] if isinstance(node, yaml.MappingNode) else []
        sizes[id(node)] = min(1 + sum(sizes[id(k)] for k in kids), MAX_YAML_NODES + 1)
    return sizes[id(root)]


def _load_bounded(stream, text: str | None = None) -> Any:
    """yaml.load with the strict loader, refusing documents whose aliases expand past MAX_YAML_NODES.

    A text without an anchor (`&`) has no aliases, and a text of at most MAX_YAML_NODES / 2 - 1
    characters cannot hold MAX_YAML_NODES nodes (each character adds at most two: a node and an
    implicit empty value, `{a,b}`; tests/rhinovla_data/contract/test_schema.py checks the bound on
    generated texts): such a `text` (the stream's, when the caller has it) is not counted (a robot
    file: ~1 ms of the ~3 its load takes)."""
    loader = _SAFE_LOADER(stream)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        bounded = text is not None and "&" not in text and len(text) <= SHORT_YAML
        if not bounded and _expanded_nodes(node) > MAX_YAML_NODES:
            raise yaml.constructor.ConstructorError(
                None, None, f"aliases expand to more than {MAX_YAML_NODES:,} nodes (rule: no alias bombs; write the values out)", node.start_mark
            )
        return loader.construct_document(node)
    finally:
        loader.dispose()


@functools.cache
def schema_dir() -> Path:
    """Directory of the shipped schema files (works from a checkout and from an installed wheel).

    The package's own directory when it is one on disk (importlib.resources costs ~4 ms of imports
    on every command's first call), else what importlib.resources gives."""
    import schemas

    here = Path(schemas.__file__).parent if getattr(schemas, "__file__", None) else None
    return here if here is not None and (here / "slots72.yaml").is_file() else Path(str(resources.files("schemas")))


def load_yaml(path: Path) -> Any:
    """Parse one YAML file; a syntax error becomes a SchemaError naming the file.

    A FIFO or device is refused before it is opened (opening a FIFO blocks until a writer comes)."""
    kind = file_kind(path)
    if kind not in (None, "missing", "a directory"):  # those two: named by the open below
        raise SchemaError(str(path), [kind if kind.startswith("unreadable") else f"is {kind}, not a YAML file ({INPUT_RULE})"])
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read()
            f.seek(0)
            return _load_bounded(f, text)  # (the file itself: error marks name it, as they did)
    except FileNotFoundError as err:
        raise SchemaError(str(path), ["file not found"]) from err
    except IsADirectoryError as err:
        raise SchemaError(str(path), ["is a directory, not a YAML file"]) from err
    except UnicodeDecodeError as err:
        raise SchemaError(str(path), [f"not UTF-8 text (byte {err.start}: {err.reason})"]) from err
    except OSError as err:
        raise SchemaError(str(path), [f"unreadable ({err.strerror})"]) from err
    except yaml.YAMLError as err:
        raise SchemaError(str(path), [f"not valid YAML: {err}"]) from err


def parse_yaml_text(text: str, where: str) -> Any:
    """Parse YAML text (e.g. a mapping recorded in a dataset) as `load_yaml` parses a file; errors name `where`."""
    try:
        return _load_bounded(io.StringIO(text), text)
    except yaml.YAMLError as err:
        raise SchemaError(where, [f"not valid YAML: {err}"]) from err


def file_sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


@dataclass(frozen=True)
class Slot:
    index: int
    name: str
    group: str
    unit: str
    limits: tuple[float, float] | None

    @property
    def label(self) -> str:
        """Human label used by tools, e.g. `D14 gripper_0 closed_ratio`."""
        return f"D{self.index} {self.name} {self.unit}"


@dataclass(frozen=True)
class SlotSpace:
    """The unified slot space: fixed physical meaning per index, identical for every robot."""

    version: int
    slots: tuple[Slot, ...]
    units: tuple[str, ...]
    groups: tuple[str, ...]
    reserved_group: str
    hand_offsets: tuple[str, ...]
    path: str

    @property
    def dim(self) -> int:
        return len(self.slots)

    @functools.cached_property
    def _by_name(self) -> dict[str, Slot]:
        return {s.name: s for s in self.slots}

    def has(self, name: str) -> bool:
        return name in self._by_name

    def slot(self, name: str) -> Slot:
        try:
            return self._by_name[name]
        except KeyError:
            raise KeyError(f"unknown slot {name!r}; known slots: {', '.join(self._by_name)}") from None

    def index(self, name: str) -> int:
        return self.slot(name).index

    @functools.cached_property
    def reserved_indices(self) -> tuple[int, ...]:
        return tuple(s.index for s in self.slots if s.group == self.reserved_group)

    def group_indices(self, group: str) -> tuple[int, ...]:
        return tuple(s.index for s in self.slots if s.group == group)

    @functools.cached_property
    def lower(self) -> np.ndarray:
        """(72,) float64 nominal lower limits in slot units; -inf where none."""
        return np.array([s.limits[0] if s.limits else -math.inf for s in self.slots])

    @functools.cached_property
    def upper(self) -> np.ndarray:
        """(72,) float64 nominal upper limits in slot units; +inf where none."""
        return np.array([s.limits[1] if s.limits else math.inf for s in self.slots])

    @functools.cached_property
    def sha256(self) -> str:
        return file_sha256(Path(self.path))


def parse_slot_space(doc: Any, path: str) -> SlotSpace:
    """Validate a parsed slots YAML; every problem is collected and raised as one SchemaError."""
    problems = Problems()
    if not isinstance(doc, dict):
        raise SchemaError(path, ["top level must be a mapping"])
    for key in ("version", "dim", "units", "groups", "reserved_group", "slots", "hand_layout"):
        if key not in doc:
            problems.append(f"{key}: missing required key")
    if problems:
        raise SchemaError(path, problems)
    units = tuple(doc["units"])
    groups = tuple(doc["groups"])
    reserved_group = doc["reserved_group"]
    if reserved_group not in groups:
        problems.append(f"reserved_group: {reserved_group!r} is not one of groups {list(groups)}")
    if doc["dim"] != SLOT_DIM:
        problems.append(f"dim: {doc['dim']!r} != {SLOT_DIM} (the slot space is 72-D by contract)")
    slots: list[Slot] = []
    seen: dict[str, int] = {}
    for i, row in enumerate(doc["slots"] or []):
        where = f"slots[{i}]"
        if not isinstance(row, dict):
            problems.append(f"{where}: must be a mapping")
            continue
        name, group, unit = row.get("name"), row.get("group"), row.get("unit")
        if row.get("index") != i:
            problems.append(f"{where}.index: {row.get('index')!r} != {i} (slots are listed in index order)")
        if not isinstance(name, str) or not name:
            problems.append(f"{where}.name: missing")
            continue
        if name in seen:
            problems.append(f"{where}.name: duplicate slot {name!r} (also slots[{seen[name]}])")
        seen[name] = i
        if group not in groups:
            problems.unknown_value(f"{where}.group", "group", group, groups)
        if unit not in units:
            problems.unknown_value(f"{where}.unit", "unit", unit, units)
        limits = row.get("limits")
        if group == reserved_group:
            if limits is not None:
                problems.append(f"{where}.limits: reserved slots carry no limits")
            lim = None
        else:
            ok = isinstance(limits, list) and len(limits) == 2 and all(isinstance(v, (int, float)) for v in limits)
            if not ok or limits[0] >= limits[1]:
                problems.append(f"{where}.limits: expected [low, high] with low < high, got {limits!r}")
                continue
            lim = (float(limits[0]), float(limits[1]))
        slots.append(Slot(index=i, name=name, group=group, unit=unit, limits=lim))
    if len(doc["slots"] or []) != doc["dim"]:
        problems.append(f"slots: {len(doc['slots'] or [])} slots listed, dim says {doc['dim']}")
    offsets = tuple(o.get("suffix") for o in doc["hand_layout"].get("offsets", []))
    if len(offsets) != 16:
        problems.append(f"hand_layout.offsets: {len(offsets)} entries, expected 16 (4-3-3-3-3)")
    for hand_group, start in (doc["hand_layout"].get("hand_groups") or {}).items():
        for h, suffix in enumerate(offsets):
            idx = start + h
            want = f"{hand_group.replace('_', '')}_{suffix}"
            if idx >= len(slots) or slots[idx].name != want or slots[idx].group != hand_group:
                got = slots[idx].name if idx < len(slots) else None
                problems.append(f"hand_layout: slot {idx} should be {want!r} in group {hand_group}, got {got!r}")
    if problems:
        raise SchemaError(path, problems)
    return SlotSpace(
        version=int(doc["version"]),
        slots=tuple(slots),
        units=units,
        groups=groups,
        reserved_group=reserved_group,
        hand_offsets=offsets,
        path=path,
    )


@functools.cache
def slot_space(path: str | None = None) -> SlotSpace:
    """Load and validate `schemas/slots72.yaml` (or another file with the same layout)."""
    p = Path(path) if path else schema_dir() / "slots72.yaml"
    return parse_slot_space(load_yaml(p), str(p))


@dataclass(frozen=True)
class ViewRegistry:
    """Camera roles and modalities, and the prompt template (SPEC section 2)."""

    version: int
    roles: tuple[str, ...]
    modalities: tuple[str, ...]
    feature_prefix: str
    header: str
    view_line: str
    image_token: str
    path: str

    def feature_key(self, role: str, modality: str) -> str:
        """`observation.images.{role}_{modality}`; raises KeyError naming the known values."""
        if role not in self.roles:
            raise KeyError(f"unknown view role {role!r}; known roles: {', '.join(self.roles)}")
        if modality not in self.modalities:
            raise KeyError(f"unknown modality {modality!r}; known modalities: {', '.join(self.modalities)}")
        return f"{self.feature_prefix}{role}_{modality}"

    def parse_feature_key(self, key: str) -> tuple[str, str]:
        """Inverse of feature_key: `observation.images.left_wrist_rgb` -> ("left_wrist", "rgb")."""
        if not key.startswith(self.feature_prefix):
            raise KeyError(f"{key!r} does not start with {self.feature_prefix!r}")
        rest = key[len(self.feature_prefix) :]
        for modality in self.modalities:
            role = rest.removesuffix(f"_{modality}")
            if role != rest and role in self.roles:
                return role, modality
        raise KeyError(
            f"{key!r} is not observation.images.{{role}}_{{modality}} with a registered role "
            f"({', '.join(self.roles)}) and modality ({', '.join(self.modalities)})"
        )

    def render_prompt(self, task: str, views: list[tuple[str, str]]) -> str:
        """Render the model prompt. `views` is the ordered list of (role, modality) of the sample.

        Each view's tag comes before its image token, so identity never depends on image order.
        """
        lines = [self.header.format(task=task)]
        for role, modality in views:
            self.feature_key(role, modality)  # validates both names
            lines.append(self.view_line.format(role=role, modality=modality, image_token=self.image_token))
        return "\n".join(lines)


def parse_view_registry(doc: Any, path: str) -> ViewRegistry:
    problems = Problems()
    if not isinstance(doc, dict):
        raise SchemaError(path, ["top level must be a mapping"])
    for key in ("version", "roles", "modalities", "feature_prefix", "prompt"):
        if key not in doc:
            problems.append(f"{key}: missing required key")
    if problems:
        raise SchemaError(path, problems)
    prompt = doc["prompt"] or {}
    for key in ("header", "view_line", "image_token"):
        if key not in prompt:
            problems.append(f"prompt.{key}: missing required key")
    header, line = prompt.get("header", ""), prompt.get("view_line", "")
    if "{task}" not in header:
        problems.append("prompt.header: must contain {task}")
    for field in ("{role}", "{modality}", "{image_token}"):
        if field not in line:
            problems.append(f"prompt.view_line: must contain {field}")
    if line.find("{image_token}") < max(line.find("{role}"), line.find("{modality}")):
        problems.append("prompt.view_line: the [role | modality] tag must come before {image_token}")
    for kind in ("roles", "modalities"):
        for name in doc[kind] or {}:
            if not str(name).replace("_", "").isalnum() or not str(name).islower():
                problems.append(f"{kind}.{name}: names are lower_snake_case identifiers")
    if problems:
        raise SchemaError(path, problems)
    return ViewRegistry(
        version=int(doc["version"]),
        roles=tuple(doc["roles"]),
        modalities=tuple(doc["modalities"]),
        feature_prefix=doc["feature_prefix"],
        header=header,
        view_line=line,
        image_token=prompt["image_token"],
        path=path,
    )


@functools.cache
def view_registry(path: str | None = None) -> ViewRegistry:
    """Load and validate `schemas/views.yaml`."""
    p = Path(path) if path else schema_dir() / "views.yaml"
    return parse_view_registry(load_yaml(p), str(p))
