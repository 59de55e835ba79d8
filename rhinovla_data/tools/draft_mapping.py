"""Draft a robot mapping YAML from a LeRobot dataset: `rhinovla-convert lerobot SRC --draft-mapping FILE`.

What a dataset says about itself is guessed into a mapping, every guess written as a comment
with its evidence, every unknown left as `TODO` (the converter refuses a mapping still holding
one, contract.mapping.todo_places):

- slots from column names, for the naming schemes of known exports:
    SO-100/101 (lerobot 0.6 robots/so_follower: shoulder_pan, shoulder_lift, elbow_flex,
      wrist_flex, wrist_roll, gripper, `.pos`; bimanual `left_` / `right_` prefixes)
    Unitree (unitreerobotics/unitree_IL_lerobot@3fed849e:unitree_lerobot/utils/constants.py:
      kLeftShoulderPitch ... kLeftWristYaw, kLeftGripper, kRight...)
    ALOHA (lerobot's aloha datasets: left_waist, left_shoulder, left_elbow, left_forearm_roll,
      left_wrist_angle, left_wrist_rotate, left_gripper, right_...)
    numbered joints (`joint_1`, `j0`, `left_arm_joint_3_rad`, `arm2_j4`: joints in order, arms
      by side or by their number)
  and hand joints (`*hand*`: slots TODO, the 4-3-3-3-3 table is listed);
- units from the value ranges (meta/stats.json, else the first episodes) and name suffixes:
  rad, deg, lerobot's normalized -100..100 / 0..100 (names ending `.pos`), servo ticks
  (integers past 360); what converts them to slot units and is not in the data (the angles at a
  normalized range's ends, the tick at 0 rad, which end of a gripper is open) is TODO;
- grippers (a column named *gripper* / *grip* / *claw*) -> closed_ratio, open/closed TODO;
- views from the video features, roles guessed from the key (wrist + side, head, front,
  overhead, ...), `required: false` when no mp4 of the view is on disk.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rhinovla_data.contract.mapping import TODO, robot_mappings
from rhinovla_data.contract.schema import slot_space, view_registry
from rhinovla_data.sources.lerobot import LeRobotSource

SAMPLE_EPISODES = 3  # episodes read for integrality (and for ranges when no stats.json)
TWO_PI = 2 * math.pi
NORM_OVERSHOOT = 125.0  # `.pos` values up to this are still read as lerobot's +-100 normalization (teleop leaders overshoot)

SO_ARM = ("shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll")
UNITREE_ARM = ("ShoulderPitch", "ShoulderRoll", "ShoulderYaw", "Elbow", "WristRoll", "WristPitch", "WristYaw")
ALOHA_ARM = ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate")
GRIPPER_WORDS = ("gripper", "grip", "claw")
UNIT_SUFFIXES = {"_rad": "rad", ".rad": "rad", "_deg": "deg", ".deg": "deg"}
STATE_FIELDS = ("observation.state", "state", "states", "observation.states", "observation.joint_positions", "observation.qpos", "qpos")
ACTION_FIELDS = ("action", "actions", "action.joint_positions")
# Without one of those, every vector feature whose name says it is a position (DROID ports split the
# state into `joint_position` + `gripper_position`, lerobot's into `observation.state.joint_position`, ...).
POSITION_WORDS = ("state", "joint", "gripper", "qpos", "position", "pos")
NOT_POSITION_WORDS = ("velocity", "vel", "effort", "torque", "force", "current", "action", "done", "reward", "success")
JOINT_FIELD_WORDS = ("joint_position", "joint_positions", "joint_pos", "qpos", "joint_state", "joint_states")
STANDARD = ("timestamp", "frame_index", "episode_index", "index", "task_index")


@dataclass
class Column:
    field: str
    position: int
    name: str | None  # the feature's own name of the column (None: unnamed, read by index)
    lo: float
    hi: float
    integer: bool
    group: str = "unknown"  # arm0, arm1, gripper0, gripper1, hand0, hand1, unknown
    joint: int | None = None  # position in the group's canonical order
    evidence: str = ""


@dataclass
class Group:
    field: str
    group: str
    columns: list[Column] = field(default_factory=list)
    by_index: bool = False  # the field names two columns alike: read by position, not name
    name: str = ""  # the entry's name (the group, or group_<field> when several fields draft the same group)


# -- naming schemes ---------------------------------------------------------------------------


def _side(name: str) -> tuple[str | None, str]:
    """('left' | 'right' | None, the name without its side prefix)."""
    for pat, side in ((r"^kLeft", "left"), (r"^kRight", "right"), (r"^(left|l)[_.]", "left"), (r"^(right|r)[_.]", "right")):
        m = re.match(pat, name, flags=0 if pat.startswith("^k") else re.IGNORECASE)
        if m:
            return side, name[m.end():]
    return None, name


def _strip(name: str) -> str:
    base = name
    for suf in (".pos", "_pos", ".position", "_position", *UNIT_SUFFIXES):
        if base.lower().endswith(suf):
            base = base[: -len(suf)]
    return base


def classify(columns: list[Column]) -> str:
    """Give each column a group, a joint and its evidence from its name; returns the schemes that matched."""
    schemes = []
    numbered: list[tuple[Column, str, int]] = []
    for c in columns:
        if c.name is None:
            c.evidence = "unnamed"
            continue
        side, rest = _side(c.name)
        arm = "1" if side == "right" else "0"
        on = f" ({side})" if side else ""
        base = _strip(rest)
        low = base.lower()
        if any(w in low for w in GRIPPER_WORDS):
            c.group, c.evidence = f"gripper{arm}", f"names a gripper{on}"
            continue
        if "hand" in low or "finger" in low:
            c.group, c.evidence = f"hand{arm}", f"names hand joints{on}"
            continue
        for scheme, order in (("SO-100/101", SO_ARM), ("Unitree", UNITREE_ARM), ("ALOHA", ALOHA_ARM)):
            if (base if scheme == "Unitree" else low) in order:
                c.group, c.joint = f"arm{arm}", order.index(base if scheme == "Unitree" else low)
                c.evidence = f"{scheme} joint names ({', '.join(order)}){on}"
                schemes.append(scheme)
                break
        else:
            m = re.match(r"^(?:(arm)[_.]?(\d+)[_.])?(?:arm[_.])?(?:joint|j)[_.]?(\d+)$", low)
            if m:
                numbered.append((c, f"{side or ''}{m.group(2) or ''}", int(m.group(3))))
            else:
                c.evidence = "no known naming scheme"
    if numbered:  # joints in the order of their numbers, arms by side or by their own number
        arms = sorted({k for _, k, _ in numbered})
        for c, k, num in numbered:
            nums = sorted(n for _, kk, n in numbered if kk == k)
            side = "right" if k.startswith("right") else "left" if k.startswith("left") else None
            arm = "1" if side == "right" else "0" if side == "left" else str(arms.index(k)) if len(arms) > 1 else "0"
            j = nums.index(num)
            if j > 6 or int(arm) > 1:
                c.evidence = "numbered past the 7 canonical joints of an arm"
                continue
            c.group, c.joint = f"arm{arm}", j
            nth = "first" if arm == "0" else "second"
            which = f" ({side})" if side else (f" (arm {k}: the {nth} numbered arm, so arm{arm}: check which side it is)" if len(arms) > 1 else "")
            c.evidence = f"numbered joints {nums[0]}..{nums[-1]} in order{which}"
        schemes.append("numbered joints")
    return ", ".join(dict.fromkeys(schemes)) or "none"


# -- units ------------------------------------------------------------------------------------


@dataclass
class UnitGuess:
    unit: str  # a raw unit, or TODO
    conversion: dict[str, Any] | None
    evidence: str


def _fmt(x: float) -> str:
    return f"{x:.4g}"


def guess_unit(cols: list[Column], gripper: bool) -> UnitGuess:
    lo, hi = min(c.lo for c in cols), max(c.hi for c in cols)
    rng = f"values {_fmt(lo)}..{_fmt(hi)}"
    names = [c.name or "" for c in cols]
    suffix = {UNIT_SUFFIXES[s] for n in names for s in UNIT_SUFFIXES if n.lower().endswith(s)}
    motor = all(n.endswith(".pos") for n in names) and bool(names[0])
    integer = all(c.integer for c in cols)
    if gripper:
        conv = {"kind": "closed_ratio", "open": TODO, "closed": TODO}
        if suffix:
            unit = suffix.pop()
            why = f"{rng}; the name says {unit}; which end is open is not in the data (watch a video: closed when grasping)"
            return UnitGuess(unit, conv, why)
        if integer and hi > 360:
            return UnitGuess("ticks", conv, f"{rng}, integers past 360: servo ticks; which end is open is not in the data")
        if motor and lo >= 0 and hi <= 100:
            why = f"{rng} and a `.pos` name: lerobot's RANGE_0_100 gripper normalization; 0 is usually closed, check a video"
            return UnitGuess("norm_0_100", conv, why)
        if lo >= 0 and hi <= 1:
            return UnitGuess("normalized", conv, f"{rng} inside 0..1: a normalized gripper; which end is open is not in the data")
        return UnitGuess(TODO, conv, f"{rng}: mm, m or an angle? not decidable from the values")
    if suffix:
        unit = suffix.pop()
        return UnitGuess(unit, {"kind": "deg_to_rad"} if unit == "deg" else None, f"{rng}; the names end in _{unit}")
    if integer and hi > 360 and lo >= 0:
        res = 4096 if hi < 4096 else TODO
        return UnitGuess("ticks", {"kind": "ticks_to_rad", "resolution": res, "zero": TODO},
                         f"{rng}, integers past 360: servo ticks ({'a 12-bit encoder, 4096 per turn' if res == 4096 else 'counts per turn?'}); "
                         "zero = the tick at 0 rad (lerobot's DEGREES mode: the middle of the calibrated range)")
    if lo >= -TWO_PI - 1e-3 and hi <= TWO_PI + 1e-3:
        return UnitGuess("rad", None, f"{rng}, inside +-2 pi: radians")
    if motor and lo >= -NORM_OVERSHOOT and hi <= NORM_OVERSHOOT:
        unit = "norm_0_100" if lo >= 0 else "norm_m100_100"
        past = "" if lo >= -100 and hi <= 100 else " (some past +-100: a leader arm's range beyond the follower's; or degrees)"
        return UnitGuess(unit, {"kind": "range_to_rad", "at_min": TODO, "at_max": TODO},
                         f"{rng} and `.pos` names: lerobot's {unit.replace('norm', 'RANGE').upper()} normalization (its default unless "
                         f"use_degrees){past}; at_min / at_max = the joint angles (rad) at the calibrated range's ends")
    if lo >= -360 and hi <= 360:
        return UnitGuess("deg", {"kind": "deg_to_rad"}, f"{rng}, past +-2 pi but inside +-360: degrees")
    return UnitGuess(TODO, None, f"{rng}: no unit fits")


# -- reading the dataset ------------------------------------------------------------------------


def _ranges(src: LeRobotSource, fields: list[str]) -> tuple[dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]], str]:
    """field -> (min (k,), max (k,), integer (k,) bool) and where the ranges come from."""
    sample: dict[str, list[np.ndarray]] = {f: [] for f in fields}
    for ep in src.episodes[:SAMPLE_EPISODES]:
        cols = src.episode_columns(ep)
        for f in fields:
            if f in cols:
                sample[f].append(np.asarray(cols[f], np.float64).reshape(len(cols[f]), -1))
    stats_path = src.root / "meta" / "stats.json"
    stats = {}
    if stats_path.is_file():
        try:
            stats = json.loads(stats_path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError):
            stats = {}
    out, used_stats = {}, False
    for f in fields:
        data = np.concatenate(sample[f]) if sample[f] else np.zeros((0, src.width(f) or 0))
        integer = np.all(np.isclose(data, np.round(data)), axis=0) if data.size else np.zeros(data.shape[1], bool)
        st = stats.get(f) if isinstance(stats, dict) else None
        if isinstance(st, dict) and isinstance(st.get("min"), list) and len(np.ravel(st["min"])) == data.shape[1]:
            lo, hi, used_stats = np.ravel(np.asarray(st["min"], np.float64)), np.ravel(np.asarray(st["max"], np.float64)), True
        elif data.size:
            lo, hi = data.min(0), data.max(0)
        else:
            lo = hi = np.full(data.shape[1], np.nan)
        out[f] = (lo, hi, integer)
    n = min(SAMPLE_EPISODES, len(src.episodes))
    where = "meta/stats.json (all episodes)" if used_stats else f"the first {n} episode(s)"
    return out, where


def _words(key: str) -> set[str]:
    return set(re.split(r"[^a-z0-9]+", key.lower()))


def _fields(src: LeRobotSource, wanted: tuple[str, ...], word: str) -> list[str]:
    """The feature(s) to draft as `word` (state / action): the first of `wanted` the dataset has, else
    a feature named after the word, else (state) every vector feature whose name says it holds
    positions (DROID ports: joint_position + gripper_position)."""
    vec = [k for k, v in src.features.items() if v.get("dtype") not in ("video", "image", "string", "bool", "audio")
           and (src.width(k) or 0) >= 1 and k not in STANDARD]
    named = [k for k in wanted if k in vec]
    if named:
        return named[:1]
    if word == "action":
        acts = [k for k in vec if _words(k) & {"action", "actions"}]
        moving = {"velocity", "vel", "effort", "torque", "force", "current"}
        return acts if len(acts) <= 1 else [k for k in acts if not _words(k) & moving] or acts[:1]
    prefixed = [k for k in vec if k.split(".")[0] == word or k.startswith(f"observation.{word}")]
    if len(prefixed) == 1:
        return prefixed
    return [k for k in vec if _words(k) & set(POSITION_WORDS) and not _words(k) & set(NOT_POSITION_WORDS)]


# -- views ---------------------------------------------------------------------------------------


def guess_role(key: str) -> tuple[str, str]:
    """(role or TODO, evidence) from a video key's words."""
    name = key.removeprefix("observation.images.").removeprefix("observation.image.").lower()
    words = set(re.split(r"[^a-z]+", name))
    side = "left" if words & {"left", "l"} else "right" if words & {"right", "r"} else None
    if "wrist" in words or "hand" in words or "gripper" in words:
        if side:
            return f"{side}_wrist", f"{key!r} names the {side} wrist"
        return "wrist", f"{key!r} names a wrist (single arm)"
    if "depth" in words and "head" in words or "head" in words or "ego" in words:
        return "head", f"{key!r} names the head / ego view"
    if "high" in words and side:
        return "head", f"{key!r}: a {side} high camera (Unitree: the head stereo pair)"
    if "high" in words or "top" in words or "overhead" in words:
        return "overhead", f"{key!r}: a high / top camera (ALOHA's cam_high looks down on the table)"
    if "front" in words or "low" in words:
        return "front", f"{key!r}: a front / low camera"
    if words & {"side", "third", "external", "exterior", "scene", "global", "agentview"}:
        return "third_person", f"{key!r}: an external camera"
    return TODO, f"{key!r}: no role word (wrist, head, front, top, ...)"


# -- the draft ------------------------------------------------------------------------------------


def _flow(values: list[Any]) -> str:
    return "[" + ", ".join(_scalar(v) for v in values) + "]"


def _scalar(v: Any) -> str:
    if isinstance(v, str):
        plain = re.fullmatch(r"[A-Za-z_][A-Za-z0-9_.\-/]*", v) and v not in ("true", "false", "null", "yes", "no", "on", "off")
        return v if plain else json.dumps(v)
    if isinstance(v, float):
        return repr(v)
    return str(v)


def _entry_lines(kind_name: str, g: Group, unit: UnitGuess, space, polarity: str | None) -> list[str]:
    cols = sorted(g.columns, key=lambda c: (c.joint if c.joint is not None else 99, c.position))
    kind, n = g.group.rstrip("01"), g.group[-1] if g.group[-1].isdigit() else "0"
    if kind == "arm":
        slots = [f"arm{n}_joint{c.joint}" for c in cols]
    elif kind == "gripper":
        slots = [f"gripper_{n}"] * len(cols) if len(cols) == 1 else [TODO] * len(cols)
    else:
        slots = [TODO] * len(cols)
    names = [c.name for c in cols]
    where = f"names: {_flow(names)}" if all(names) and not g.by_index else f"index: {_flow([c.position for c in cols])}"
    source = f"{{field: {_scalar(g.field)}, {where}}}"
    said = [f"{c.name or f'column {c.position}'} -> {slot}" for c, slot in zip(cols, slots, strict=True)]
    why = "; ".join(dict.fromkeys(c.evidence for c in cols if c.evidence))
    lines = [f"  # {kind_name}[{g.name or g.group}]: " + ", ".join(said), f"  #   slots: {why}"]
    if g.by_index:
        lines.append(f"  #   read by index: {g.field}'s names give two columns the same name ({', '.join(dict.fromkeys(n for n in names if names.count(n) > 1))})")
    if kind == "hand":
        lines.append(f"  #   TODO: which hand slot each joint is (4-3-3-3-3, thumb to little: {', '.join(space.hand_offsets)}); "
                     "only motor-actuated joints, the rest delete")
    if kind == "unknown":
        lines.append("  #   TODO: give the slots these columns are, or delete this entry (an unmapped column is simply not converted)")
    lines.append(f"  #   unit: {unit.evidence}")
    lines += [f"  - name: {_scalar(g.name or g.group)}", f"    sources: [{source}]", f"    slots: {_flow(slots)}", f"    unit: {_scalar(unit.unit)}"]
    if unit.conversion:
        body = ", ".join(f"{k}: {_scalar(v)}" for k, v in unit.conversion.items())
        lines.append(f"    conversion: {{{body}}}")
    if polarity:
        lines.append(f"    verify_polarity_with: {polarity}")
    return lines


def _groups(src: LeRobotSource, fld: str, rng: tuple[np.ndarray, np.ndarray, np.ndarray]) -> tuple[list[Group], str]:
    lo, hi, integer = rng
    names = src.column_names(fld)
    cols = [Column(fld, i, names[i] if names else None, float(lo[i]), float(hi[i]), bool(integer[i])) for i in range(len(lo))]
    scheme = classify(cols)
    base = fld.lower().split(".")[-1]
    if names is None and base in JOINT_FIELD_WORDS and len(cols) <= 7:  # unnamed columns of a joint-position feature
        for c in cols:
            c.group, c.joint = "arm0", c.position
            c.evidence = f"unnamed columns of a feature named {fld!r}: the joints in column order (check the order and which arm)"
        scheme = "joint positions by the feature's name"
    by_index = bool(src.duplicate_names(fld))
    groups: dict[str, Group] = {}
    for c in cols:
        groups.setdefault(c.group, Group(fld, c.group, by_index=by_index)).columns.append(c)
    for g in groups.values():  # a slot written twice (two columns guessed the same joint): the later ones are unknowns
        seen: set[int | None] = set()
        for c in list(g.columns):
            if g.group.startswith("arm") and c.joint in seen:
                c.group, c.joint = "unknown", None
                c.evidence += " (the same joint as an earlier column)"
                g.columns.remove(c)
                groups.setdefault("unknown", Group(fld, "unknown", by_index=by_index)).columns.append(c)
            seen.add(c.joint)
    order = ["arm0", "arm1", "gripper0", "gripper1", "hand0", "hand1", "unknown"]
    return [groups[k] for k in order if k in groups and groups[k].columns], scheme


def draft_mapping(src_path: str | Path, robot: str, *, instance_id: int | None = None) -> str:
    """The draft robot YAML (text, with comments) for the LeRobot dataset at `src_path`."""
    space, registry = slot_space(), view_registry()
    with LeRobotSource(src_path) as src:
        state_f, action_f = _fields(src, STATE_FIELDS, "state"), _fields(src, ACTION_FIELDS, "action")
        ranges, where = _ranges(src, state_f + action_f)
        taken = {m.instance_id for m in robot_mappings().values()}
        iid = instance_id if instance_id is not None else max(taken, default=0) + 1
        out = [
            f"# DRAFT robot mapping for {src.describe(src.root)} (LeRobot {src.version}, {len(src.episodes)} episodes, "
            f"robot_type {src.robot_type!r}), written by `rhinovla-convert lerobot --draft-mapping`.",
            "# Every guess is commented with its evidence; every TODO is yours to decide (the converter refuses this",
            "# file while one is left). Value ranges come from " + where + ".",
            "# SPEC section 1: a value goes to a slot only when its physical role matches; when a unit, limit or convention",
            "# is unknown, delete the entry (the slot stays masked) rather than guess.",
            f"robot: {_scalar(robot)}",
            f"description: {json.dumps(f'{src.robot_type or robot} from a LeRobot {src.version} dataset (drafted)')}",
            f"instance_id: {iid}  # unused by the shipped robots (schemas/robots/ use up to {max(taken, default=0)})",
            "converter: lerobot",
            f"slot_schema_version: {space.version}",
            f"fps: {int(src.fps)}" if float(src.fps).is_integer() else f"fps: TODO  # info.json says {src.fps}; a mapping's fps is whole",
        ]
        drafted = {kind_name: [(f, *_groups(src, f, ranges[f])) for f in flds] for kind_name, flds in (("state", state_f), ("action", action_f))}
        for per_field in drafted.values():  # entry names unique within a kind: group, else group_<feature>
            count: dict[str, int] = {}
            for _, groups, _ in per_field:
                for g in groups:
                    count[g.group] = count.get(g.group, 0) + 1
            for fld, groups, _ in per_field:
                for g in groups:
                    g.name = g.group if count[g.group] == 1 else f"{g.group}_{re.sub(r'[^A-Za-z0-9]+', '_', fld.split('.')[-1])}"
        action_groups = {g.name for _, groups, _ in drafted["action"] for g in groups}
        for kind_name in ("state", "action"):
            if not drafted[kind_name]:
                looked = STATE_FIELDS if kind_name == "state" else ACTION_FIELDS
                out += ["", f"{kind_name}: []  # no {kind_name} feature found (looked for {', '.join(looked)}, and features named after positions)"]
                continue
            out += [""]
            for fld, _, scheme in drafted[kind_name]:
                out.append(f"# {kind_name}: feature {fld!r}, {src.width(fld)} columns; naming scheme: {scheme}")
            out.append(f"{kind_name}:")
            for _, groups, _ in drafted[kind_name]:
                for g in groups:
                    unit = guess_unit(g.columns, g.group.startswith("gripper"))
                    # a gripper in state and action: their polarities are checked against each other per episode
                    polarity = g.name if kind_name == "state" and g.group.startswith("gripper") and g.name in action_groups else None
                    out += _entry_lines(kind_name, g, unit, space, polarity)
        out += ["", "views:"]
        if not src.view_keys:
            out[-1] = "views: []  # the dataset has no video or image feature"
        used: set[str] = set()
        for key in src.view_keys:
            role, why = guess_role(key)
            info = src.video_info(key)
            modality = "depth" if info.get("video.is_depth_map") or info.get("is_depth_map") or "depth" in key.lower() else "rgb"
            if role != TODO and registry.feature_key(role, modality) in used:
                why += f"; but {role}_{modality} is already taken by an earlier camera"
                role = TODO
            if role != TODO:
                used.add(registry.feature_key(role, modality))
            present = sum(src.has_video(ep, key) for ep in src.episodes)
            shape = src.view_shape(key)
            size = f"{shape[0]}x{shape[1]}" if shape else "size not declared"
            image = key in src.image_keys
            codec = "images in the data parquet" if image else info.get("video.codec", info.get("codec", "codec not declared"))
            what = "its image column" if image else "its mp4"
            stray = [] if present or image else src.stray_videos(key)
            req = "" if present or stray else ", required: false"
            note = f"{present} of {len(src.episodes)} episodes have {what}" if present else f"no episode has {what} on disk: optional"
            if stray:  # the files exist, elsewhere: left required, so converting says where instead of dropping the camera
                note = (f"no episode has its mp4 where video_path {src.info.get('video_path')!r} puts it, but {', '.join(stray)} "
                        "hold(s) it: fix video_path (or move the files) before converting")
            camera = key.removeprefix("observation.images.")
            roles = f"; roles: {', '.join(registry.roles)}" if role == TODO else ""
            out.append(f"  # {key}: {size}, {codec}; role: {why}; {note}{roles}")
            out.append(f"  - {{camera: {_scalar(camera)}, source: {_scalar(key)}, role: {_scalar(role)}, modality: {modality}{req}}}")
        others = [k for k, v in src.features.items() if v.get("dtype") not in ("video", "image") and k not in state_f + action_f
                  and k not in STANDARD]
        if others:
            out += ["", f"# Not drafted (not a state / action feature): {', '.join(others)}.",
                    "# Map one by adding an entry whose sources name it."]
    return "\n".join(out) + "\n"


def write_draft(src_path: str | Path, out: str | Path, *, overwrite: bool = False) -> tuple[Path, int]:
    """Write the draft to `out` (refusing to replace a file unless `overwrite`); returns (path, TODO count)."""
    from rhinovla_data.contract.errors import RhinoVLAError

    out = Path(out)
    if out.exists() and not overwrite:
        raise RhinoVLAError(f"{out}: exists; give another --draft-mapping path or --overwrite")
    text = draft_mapping(src_path, out.stem)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text, encoding="utf-8")
    return out, sum(line.split("#")[0].count(TODO) for line in text.splitlines())
