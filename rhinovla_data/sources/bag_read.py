"""One bag (or one segment of it) onto the frame grid at the target fps, placed into slots by the caller.

    read_bag(ref, mapping, place, settings) -> BagEpisode        one episode
    segment_refs(refs, mapping, settings) -> [BagRef]            bags split at their gaps

Steps: plan which topic and field each mapping entry and view reads (`_plan`); pass 1 reads the
stamps of every used topic and the values of the numeric fields; time is checked (below); the
streams are aligned by rhinovla_data.sources.ros and handed to `place` (the caller's slot
placement, rhinovla_data.write.assemble); pass 2 keeps the image messages the kept frames show.

Faults of one topic: a message that does not deserialize as its type (e.g. "CDR message size
mismatch for sensor_msgs/msg/JointState"), a field path the message does not have, or a clock
that jumps back (a message stamped more than `max_gap_ms` before an earlier one of its topic:
the recorder's log clock in write order, rhinovla_data.sources.bag_order, then the stamps used).
The bag is quarantined naming bag, topic, message index and rule when the topic feeds a required
entry or a view; a topic read only by optional entries (or by action entries the mapping derives
from the next state) is masked with a warning instead, and the bag converts.

Gaps: a required stream (required entry or view; every used stream when the mapping has no
required entry) that records nothing for longer than `max_gap_ms` is a gap. Frames are never
spliced across one: with `on_gap="split"` `segment_refs` cuts the bag into one episode per
gap-free segment (`<bag>/segment_NN`, each with a warning naming the gaps), with
"quarantine" the bag is refused naming them. Shorter silences only drop grid frames (counted,
with the longest run in the warning). Segments also bound the grid: its size follows the
messages, never a clock jump.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from rhinovla_data.contract.errors import EpisodeError
from rhinovla_data.contract.mapping import RobotMapping, Source, ViewSpec
from rhinovla_data.sources import bag_order, mcap_protobuf, ros
from rhinovla_data.sources.bag_fields import FieldError, Series, pick_stamp, resolve_field, series
from rhinovla_data.sources.frames import FrameSourceError
from rhinovla_data.sources.rosbag import BagRef, Malformed, Segment, Settings, bare_file_note, open_backend

log = logging.getLogger(__name__)

Place = Callable[..., tuple[Any, list[str]]]
"""place(mapping, get, n, names=...) -> (slot arrays, problems): puts the aligned fields into slots
(rhinovla_data.write.assemble.assemble); non-empty problems quarantine the bag."""

Key = tuple[str, tuple[str, ...]]  # (topic, attribute path) of one numeric field


def stream(topic: str, path: tuple[str, ...]) -> str:
    """The alignment key of a numeric field: its canonical `topic/path` (the topic alone for `.data`)."""
    return f"{topic.rstrip('/')}/{'/'.join(path)}" if path else topic


@dataclass
class BagEpisode:
    """One bag on the frame grid: the placed slot arrays, its views and the alignment report."""

    source_id: str
    source_file: str
    arrays: Any  # what `place` returned
    views: list[tuple[ViewSpec, ros.MessageFrames]]  # each mapped view with its aligned image messages
    metadata: dict[str, Any]
    warnings: list[str] = dataclasses.field(default_factory=list)


# -- plan: which topic each entry and view reads ---------------------------------------------


@dataclass
class _Use:
    """An entry reading a topic: where ("state[arm]"), its slots, and whether the bag may lack it."""

    where: str
    slots: tuple[str, ...]
    tolerant: bool  # optional, or an action entry the placement derives when it is not read
    derived: bool = False  # an action entry the placement derives from the next state when it is not read


@dataclass
class _Plan:
    mapping: RobotMapping  # views bound to this bag's topics
    fields: dict[str, Key]  # mapping field -> (topic, path)
    wanted: dict[str, set[tuple[str, ...]]]  # numeric topic -> attribute paths
    required: set[str]  # streams of required entries and views
    view_topics: dict[str, str]  # view key -> topic
    chosen: list[tuple[str, Source]]  # (where, source) actually used per entry
    users: dict[str, list[_Use]]  # numeric topic -> the entries reading it
    problems: list[str]
    warnings: list[str]

    @property
    def used(self) -> set[str]:
        return set(self.wanted) | set(self.view_topics.values())

    def grid_streams(self) -> list[str]:
        """The streams the grid spans: the required ones, else every used one (an all-optional mapping)."""
        if self.required:
            return sorted(self.required)
        return sorted({stream(*k) for k in self.fields.values()})

    def drop_topic(self, topic: str, why: str) -> None:
        """Mask a faulty topic read only by tolerant entries: its fields read as absent, with one warning."""
        users = self.users.get(topic, [])
        masked = sorted({sl for u in users if not u.derived for sl in u.slots})
        then = ", ".join(filter(None, [
            f"slot(s) {', '.join(masked)} masked" if masked else "",
            "the action derived from the next state" if any(u.derived for u in users) else "",
        ]))
        self.warnings.append(f"{why}: not read by {', '.join(u.where for u in users)}: {then}")
        self.wanted.pop(topic, None)
        self.fields = {f: k for f, k in self.fields.items() if k[0] != topic}
        self.chosen = [(w, s) for w, s in self.chosen if s.field in self.fields]

    def tolerates(self, topic: str) -> bool:
        """May this topic be masked? (read only by tolerant entries, and no view shows it)"""
        return topic not in self.view_topics.values() and all(u.tolerant for u in self.users.get(topic, ()))


def _listing(topics: set[str]) -> str:
    return ", ".join(sorted(topics)) if len(topics) <= 12 else ", ".join(sorted(topics)[:12]) + f", ... ({len(topics)} topics)"


def _plan(backend, ref: BagRef, mapping: RobotMapping) -> _Plan:
    topics = set(backend.topics)
    # a view may list alternative topics: bind each to the first one this bag records
    mapping = dataclasses.replace(mapping, views=tuple(v.pick(topics) or v for v in mapping.views))
    plan = _Plan(mapping, {}, {}, set(), {}, [], {}, [], [])
    listing = _listing(topics)
    derive = mapping.action_from == "next_state"  # an action entry with no recorded topic is derived, not missing
    for kind in ("state", "action"):
        for entry in getattr(mapping, kind):
            where = f"{kind}[{entry.name}]"
            may_lack = not entry.required or (kind == "action" and derive)
            picked = None
            for src in entry.sources:
                hit = resolve_field(src.field, topics)
                if hit is None:
                    continue
                plan.fields[src.field] = hit
                plan.wanted.setdefault(hit[0], set()).add(hit[1])
                derived = kind == "action" and mapping.derive_missing_actions
                plan.users.setdefault(hit[0], []).append(_Use(where, entry.slots, not entry.required or derived, derived))
                picked = picked or (src, hit)
            tried = ", ".join(s.field for s in entry.sources)
            if picked is None:
                if not may_lack:
                    plan.problems.append(
                        f"bag {ref.source_id}: {where}: no topic for field {tried} in the bag (rule: a required entry's topic must be "
                        f"recorded; bag topics: {listing})"
                    )
                elif not entry.required:
                    plan.warnings.append(f"{where} (optional): no topic for field {tried} in the bag: slot(s) {', '.join(entry.slots)} masked")
                continue
            plan.chosen.append((where, picked[0]))
            if entry.required:
                plan.required.add(stream(*picked[1]))
    for spec in mapping.views:
        if spec.source not in topics:
            alt = f" (or {', '.join(spec.alternatives)})" if spec.alternatives else ""
            plan.problems.append(
                f"bag {ref.source_id}: view {spec.key} (camera {spec.camera}): topic {spec.source}{alt} is not in the bag "
                f"(rule: every mapped view's topic must be recorded{'' if spec.required else '; this optional view is in other bags of the run'}; "
                f"bag topics: {listing})"
            )
            continue
        why = backend.image_problem(spec.source)
        if why is not None:
            plan.problems.append(f"bag {ref.source_id}: view {spec.key}: topic {spec.source} {why}")
            continue
        plan.view_topics[spec.key] = spec.source
        plan.required.add(spec.source)
    return plan


# -- pass 1: stamps and numeric values --------------------------------------------------------


@dataclass
class _Pass1:
    msg_stamps: dict[str, list[int]]  # used topic -> stamp of each message, by message index (bag order)
    rows: dict[Key, list]  # numeric field -> extracted values, one per message that carries it
    row_stamps: dict[Key, list[int]]
    malformed: dict[str, tuple[int, int, Malformed]]  # topic -> (first message index, count, what the reader said)
    field_errors: dict[Key, str]
    no_header: dict[str, int]


def _pass1(backend, ref: BagRef, plan: _Plan, settings: Settings, values: bool = True) -> _Pass1:
    used = plan.used
    out = _Pass1({t: [] for t in used}, {}, {}, {}, {}, {})
    if values:
        out.rows = {(t, p): [] for t, ps in plan.wanted.items() for p in ps}
        out.row_stamps = {k: [] for k in out.rows}
    image_only = set(plan.view_topics.values()) - set(plan.wanted)
    if not values and hasattr(backend, "header_stamps"):  # stamps only: read from the bytes, nothing deserialized
        for t, log_ns, _i, ns in backend.header_stamps(used):
            out.msg_stamps[t].append(pick_stamp(ns, log_ns, settings.stamps)[0])
        return out
    decode = used if settings.stamps != "log" else (set(plan.wanted) if values else set())
    for t, log_ns, i, msg in backend.messages(used, decode):
        if msg is None:
            out.msg_stamps[t].append(int(log_ns))
            continue
        if isinstance(msg, Malformed):
            first, count, what = out.malformed.get(t, (i, 0, msg))
            out.malformed[t] = (first, count + 1, what)
            out.msg_stamps[t].append(int(log_ns))  # keeps message indices; a malformed topic is masked or refused
            continue
        ns, unset = pick_stamp(backend.stamp(msg), log_ns, settings.stamps)
        out.msg_stamps[t].append(ns)
        if unset:
            out.no_header[t] = out.no_header.get(t, 0) + 1
        if t in image_only or not values:
            continue
        for p in plan.wanted.get(t, ()):
            key = (t, p)
            if key in out.field_errors:
                continue
            try:
                got = backend.value(msg, t, p)
            except FieldError as err:
                at = f" (topic {t} message {i})" if backend.kind == "mcap" else ""
                out.field_errors[key] = f"bag {ref.source_id}: field {stream(t, p)}: {err}{at}"
                continue
            if got is not None:
                out.rows[key].append(got)
                out.row_stamps[key].append(ns)
    return out


def _topic_faults(ref: BagRef, plan: _Plan, p1: _Pass1, settings: Settings) -> None:
    """Malformed messages, bad field paths and backward clock jumps: masked (tolerant topics) or problems."""
    for t, (first, count, what) in sorted(p1.malformed.items()):
        total = len(p1.msg_stamps[t])
        why = (f"topic {t} message {first}: does not decode as {what.msgtype} ({what.error}; {count} of {total} message(s) "
               "malformed) (rule: every message decodes as its type)")
        if plan.tolerates(t):
            plan.drop_topic(t, why)
        else:
            plan.problems.append(f"bag {ref.source_id}: {why}")
    for (t, p), err in sorted(p1.field_errors.items()):
        if t in p1.malformed:
            continue
        if plan.tolerates(t):
            plan.drop_topic(t, err.removeprefix(f"bag {ref.source_id}: "))
        else:
            plan.problems.append(err)
    stepped = _recorder_clock_steps(ref, plan, settings, skip=set(p1.malformed))
    for t in sorted(plan.used):
        if t in p1.malformed or t in stepped or t not in plan.used:
            continue
        jump = ros.backward_jump(np.asarray(p1.msg_stamps[t], np.int64), settings.max_gap_ns)
        if jump is None:
            continue
        i, before, at = jump
        why = (f"topic {t} message {i}: the {settings.stamps} clock jumps back {(before - at) / ros.NS:.3f} s (stamp {at / ros.NS:.6f} s "
               f"after {before / ros.NS:.6f} s) (rule: a topic's stamps run forward, back by at most --max-gap-ms "
               f"{settings.max_gap_ms:g}{'; --stamps log uses the recorder clock' if settings.stamps == 'header' else ''})")
        if plan.tolerates(t):
            plan.drop_topic(t, why)
        else:
            plan.problems.append(f"bag {ref.source_id}: {why}")


def _recorder_clock_steps(ref: BagRef, plan: _Plan, settings: Settings, skip: set[str]) -> set[str]:
    """Topics whose log times step back in write order (rhinovla_data.sources.bag_order): masked or problems."""
    try:
        written = bag_order.log_times_in_write_order(ref.path, plan.used - skip)
    except Exception as err:  # the bag was readable; only its indexes were not (mcap, sqlite3, rosbags raise several types)
        plan.warnings.append(f"the write order of {ref.path} was not checked for a recorder clock step ({type(err).__name__}: {err})")
        return set()
    stepped = set()
    for t in sorted(written):
        jump = ros.backward_jump(written[t], settings.max_gap_ns)
        if jump is None:
            continue
        i, before, at = jump
        why = (f"topic {t} message {i} in write order: the recorder (log) clock jumps back {(before - at) / ros.NS:.3f} s (log time "
               f"{at / ros.NS:.6f} s written after {before / ros.NS:.6f} s) (rule: a bag's log times run forward in the order it was "
               f"written, back by at most --max-gap-ms {settings.max_gap_ms:g}; bag readers sort messages by log time, which would "
               "interleave the messages recorded after the step with the earlier ones)")
        stepped.add(t)
        if plan.tolerates(t):
            plan.drop_topic(t, why)
        else:
            plan.problems.append(f"bag {ref.source_id}: {why}")
    return stepped


def _stream_stamps(plan: _Plan, p1: _Pass1) -> dict[str, np.ndarray]:
    """Stamps per alignment stream: a view's topic, or a numeric field (stamped per field: a protobuf
    message may lack a map key, then that field has no sample there)."""
    stamps = {t: np.asarray(p1.msg_stamps[t], np.int64) for t in plan.view_topics.values()}
    for t, ps in plan.wanted.items():
        for p in ps:
            key = (t, p)
            got = p1.row_stamps.get(key)
            stamps[stream(t, p)] = np.asarray(p1.msg_stamps[t] if got is None else got, np.int64)
    return stamps


# -- gaps --------------------------------------------------------------------------------------


def _gap_text(gaps: list[ros.Gap], origin: int, settings: Settings, limit: int = 4) -> str:
    """'2 gap(s) longer than ...: 1.97 s from 12.300 s (/a, /b); ...': overlapping silences of several streams are one gap."""
    groups: list[tuple[int, int, list[str]]] = []
    for g in sorted(gaps, key=lambda g: g.start_ns):
        if groups and g.start_ns < groups[-1][1]:
            a, b, topics = groups[-1]
            groups[-1] = (a, max(b, g.end_ns), topics + [g.topic])
        else:
            groups.append((g.start_ns, g.end_ns, [g.topic]))

    def one(a: int, b: int, topics: list[str]) -> str:
        who = ", ".join(sorted(set(topics))[:3]) + (f", +{len(set(topics)) - 3}" if len(set(topics)) > 3 else "")
        return f"{(b - a) / ros.NS:.2f} s from {(a - origin) / ros.NS:.3f} s ({who})"

    longest = max((b - a) / ros.NS for a, b, _ in groups)
    listed = "; ".join(one(*g) for g in groups[:limit]) + (f"; ... ({len(groups)} in all)" if len(groups) > limit else "")
    return f"{len(groups)} gap(s) longer than --max-gap-ms {settings.max_gap_ms:g} (longest {longest:.2f} s): {listed}"


def _window(ref: BagRef, settings: Settings) -> ros.Window | None:
    """The range whose messages set a segment's grid (messages just outside it still match its edge frames within tolerance)."""
    if ref.segment is None:
        return None
    return ref.segment.start_ns, ref.segment.end_ns


def _check_gaps(ref: BagRef, plan: _Plan, stamps: dict[str, np.ndarray], settings: Settings) -> None:
    grid = {s: stamps[s] for s in plan.grid_streams() if s in stamps and len(stamps[s])}
    gaps = ros.find_gaps(grid, settings.max_gap_ns, _window(ref, settings))
    if not gaps:
        return
    origin = min(int(s.min()) for s in grid.values())
    how = ("split it into one episode per segment with --on-gap split" if settings.on_gap == "quarantine"
           else "rhinovla-convert rosbag splits a bag at its gaps (rhinovla_data.sources.bag_read.segment_refs)")
    plan.problems.append(
        f"bag {ref.source_id}: {_gap_text(gaps, origin, settings)} (s from the first message) (rule: frames are never spliced "
        f"across a gap; {how})"
    )


# -- one episode -------------------------------------------------------------------------------


def read_bag(ref: BagRef, mapping: RobotMapping, place: Place, settings: Settings = Settings()) -> BagEpisode:
    """Read one bag (or the segment `ref.segment`) onto the aligned frame grid and place it with `place`.

    Raises EpisodeError listing every problem found (bag, topic, message index and rule).
    """
    bag = str(ref.path)
    fps = settings.fps or mapping.fps
    try:
        backend = open_backend(ref)
    except Exception as err:  # rosbags / mcap raise several types for unreadable bags
        raise EpisodeError(ref.source_id, [f"unreadable bag ({type(err).__name__}: {err})"], file=bag) from err
    try:
        return _load(backend, ref, mapping, place, settings, fps)
    except mcap_protobuf.McapProtobufError as err:
        raise EpisodeError(ref.source_id, [f"bag {ref.source_id}: {err}"], file=bag) from err
    finally:
        backend.close()


def _load(backend, ref: BagRef, mapping: RobotMapping, place: Place, settings: Settings, fps: int) -> BagEpisode:
    bag = str(ref.path)
    plan = _plan(backend, ref, mapping)
    if plan.problems:
        raise EpisodeError(ref.source_id, plan.problems, file=bag)
    warnings = [w for w in (bare_file_note(ref), ref.segment.note if ref.segment else None) if w]
    p1 = _pass1(backend, ref, plan, settings)
    _topic_faults(ref, plan, p1, settings)
    for t, k in sorted(p1.no_header.items()):
        plan.warnings.append(f"topic {t}: {k} message(s) with an unset (zero) header stamp, stamped by log time")
    stamps = _stream_stamps(plan, p1)
    window = _window(ref, settings)
    for s in sorted(plan.required):
        if s in stamps and len(ros.in_window(stamps[s], window)):
            continue
        t = s if s in plan.view_topics.values() else next((t for t, p in p1.rows if stream(t, p) == s), s)
        if not p1.msg_stamps.get(t):
            plan.problems.append(f"bag {ref.source_id}: topic {t} has no messages (rule: required topics and views must be recorded)")
        elif s in stamps:
            plan.problems.append(
                f"bag {ref.source_id}: field {s}: none of the {len(p1.msg_stamps[t])} message(s) of topic {t} carries it "
                "(rule: a required field must be recorded)"
            )
    if not plan.problems:
        _check_gaps(ref, plan, stamps, settings)
    if plan.problems:
        raise EpisodeError(ref.source_id, plan.problems, file=bag)

    fields_series: dict[Key, Series] = {}
    for key, r in p1.rows.items():
        if r and key[0] in plan.wanted:
            fields_series[key] = s = series(r, stream(*key))
            plan.warnings += s.notes
    for where, src in plan.chosen:
        s = fields_series.get(plan.fields[src.field])
        if s is not None and src.index is not None and s.order_varies:
            plan.problems.append(
                f"bag {ref.source_id}: {where}: field {src.field} selects columns by position but the joint name order "
                f"changes between messages; select them by `names` ({', '.join(s.names or [])})"
            )

    al = _align(ref, plan, stamps, settings, fps)
    if plan.problems:
        raise EpisodeError(ref.source_id, plan.problems, file=bag)
    n = al.n_frames
    if al.dropped:
        plan.warnings.insert(0, al.describe() + _dropped_runs(al, fps))

    def get(field: str) -> np.ndarray | None:
        hit = plan.fields.get(field)
        if hit is None or hit not in fields_series:
            return None
        key = stream(*hit)
        return ros.sample(fields_series[hit].values, al.index[key], al.valid[key])  # (n, width), NaN = no message in tolerance

    def names(field: str, subfield: str | None) -> list[str] | None:
        hit = plan.fields.get(field)
        return None if hit is None or subfield is not None or hit not in fields_series else fields_series[hit].names

    run_mapping = plan.mapping if fps == plan.mapping.fps else dataclasses.replace(plan.mapping, fps=fps)
    arrays, slot_problems = place(run_mapping, get, n, names=names)
    if slot_problems:
        raise EpisodeError(ref.source_id, [f"bag {ref.source_id}: {p}" for p in slot_problems], file=bag)
    views = _views(backend, ref, plan, al, stamps)
    metadata = {
        "bag": bag,
        "fps": fps,
        "align": settings.align,
        "tolerance_ms": settings.tolerance_ms,
        "stamps": settings.stamps,
        "grid_frames": al.n_grid,
        "kept_frames": n,
        "dropped_frames": al.dropped,
        "dropped_by_topic": {t: k for t, k in al.dropped_by.items() if k},
        "start_ns": int(al.grid_ns[0]),
    }
    if ref.segment is not None:
        seg = ref.segment
        metadata["segment"] = {"index": seg.index, "count": seg.count, "start_ns": seg.start_ns, "end_ns": seg.end_ns}
    return BagEpisode(ref.source_id, bag, arrays, views, metadata, warnings + plan.warnings)


def _align(ref: BagRef, plan: _Plan, stamps: dict[str, np.ndarray], settings: Settings, fps: int) -> ros.Alignment | None:
    """Alignment onto the grid at the target fps; a problem is added when no frame is kept."""
    align_stamps = {k: v for k, v in stamps.items() if len(v)}
    grid_streams = [s for s in plan.grid_streams() if s in align_stamps]
    required = sorted(plan.required)
    window = _window(ref, settings)
    try:
        al = ros.align(align_stamps, fps, settings.align, settings.tolerance_ns, required, span=grid_streams, window=window)
    except ros.GridTooLong as err:
        plan.problems.append(f"bag {ref.source_id}: {err}")
        return None
    if not grid_streams:
        plan.problems.append(f"bag {ref.source_id}: no mapped field has a message (rule: an episode records at least one mapped stream)")
    elif al.n_grid == 0:
        firsts = {t: int(ros.in_window(align_stamps[t], window).min()) for t in grid_streams}
        lasts = {t: int(ros.in_window(align_stamps[t], window).max()) for t in grid_streams}
        t0, t1 = max(firsts, key=firsts.get), min(lasts, key=lasts.get)
        what = "required topics" if required else "mapped topics"
        plan.problems.append(
            f"bag {ref.source_id}: the {what} do not overlap in time: {t0} starts at {firsts[t0] / ros.NS:.3f} s, "
            f"after {t1} ends at {lasts[t1] / ros.NS:.3f} s ({settings.stamps} stamps)"
        )
    elif al.n_frames == 0:
        plan.problems.append(f"bag {ref.source_id}: no grid frame kept: {al.describe()} (rule: every required topic and view within tolerance)")
    return al


def _dropped_runs(al: ros.Alignment, fps: int) -> str:
    """'; the longest run of dropped frames is k frames (s s)': frames were spliced there, shorter than a gap."""
    if al.n_frames < 2:
        return ""
    step = np.diff(al.grid_ns)
    run = int(round(step.max() * fps / ros.NS)) - 1
    if run <= 0:
        return ""
    return f"; spliced across {int((np.round(step * fps / ros.NS) > 1).sum())} run(s) of dropped frames, the longest {run} frame(s) ({run / fps:.2f} s)"


def _views(backend, ref: BagRef, plan: _Plan, al: ros.Alignment, stamps: dict[str, np.ndarray]) -> list[tuple[ViewSpec, ros.MessageFrames]]:
    """Pass 2: keep the payloads of the image messages the kept frames show."""
    need = {t: np.unique(al.index[t]) for t in set(plan.view_topics.values())}
    payloads: dict[str, dict[int, tuple]] = {t: {} for t in need}
    wanted_idx = {t: set(int(i) for i in v) for t, v in need.items()}
    for t, _, i, msg in backend.messages(set(need), set(need)):
        if i in wanted_idx[t] and i not in payloads[t]:
            payloads[t][i] = ("malformed", msg.msgtype, msg.error) if isinstance(msg, Malformed) else backend.image(msg, t)
    views = []
    for spec in plan.mapping.views:
        t = plan.view_topics[spec.key]
        used_idx = need[t]
        order = np.searchsorted(used_idx, al.index[t])  # (n,) position of each frame's message in `used_idx`
        where = f"bag {ref.source_id}: topic {t}"
        items = [(int(i), int(stamps[t][int(i)]), payloads[t][int(i)]) for i in used_idx]
        views.append((spec, ros.MessageFrames(f"{ref.path}:{t}", items, order, _image_decoder(spec.modality, where))))
    return views


def _image_decoder(modality: str, where: str) -> Callable[[tuple], np.ndarray]:
    """Decoder of (message index, stamp ns, payload) items; errors name the message and its stamp."""

    def decode(item: tuple) -> np.ndarray:
        i, ns, p = item
        at = f"{where} message {i} (stamp {ns / ros.NS:.6f} s)"
        if p[0] == "malformed":
            raise FrameSourceError(f"{at}: does not decode as {p[1]} ({p[2]})")
        if p[0] == "compressed":
            return ros.decode_compressed(p[1], p[2], modality, at)
        return ros.decode_image(p[1], p[2], p[3], p[4], p[5], p[6], modality, at)

    return decode


# -- splitting at gaps -------------------------------------------------------------------------


def segment_refs(refs: list[BagRef], mapping: RobotMapping, settings: Settings) -> list[BagRef]:
    """Each bag as it converts: whole, or (with `on_gap="split"`) one ref per gap-free segment.

    Reads the stamps of every bag once. A bag that cannot be planned or read, or that has a
    faulty required topic, is kept whole: its load reports why.
    """
    if settings.on_gap != "split":
        return list(refs)
    out: list[BagRef] = []
    for ref in refs:
        try:
            out += _segments(ref, mapping, settings)
        except Exception as err:  # the load of the whole bag reports it, as a quarantine
            log.debug("%s: not split (%s: %s)", ref.source_id, type(err).__name__, err)
            out.append(ref)
    return out


def _segments(ref: BagRef, mapping: RobotMapping, settings: Settings) -> list[BagRef]:
    fps = settings.fps or mapping.fps
    backend = open_backend(ref)
    try:
        plan = _plan(backend, ref, mapping)
        if plan.problems:
            return [ref]
        p1 = _pass1(backend, ref, plan, settings, values=False)
    finally:
        backend.close()
    _topic_faults(ref, plan, p1, settings)
    if plan.problems:
        return [ref]
    stamps = _stream_stamps(plan, p1)
    grid = {s: stamps[s] for s in plan.grid_streams() if s in stamps and len(stamps[s])}
    gaps = ros.find_gaps(grid, settings.max_gap_ns)
    rng = ros.common_range(grid)
    if not gaps or rng is None:
        return [ref]
    pieces = []
    for w in ros.between_gaps(gaps, *rng):
        al = ros.align({k: v for k, v in stamps.items() if len(v)}, fps, settings.align, settings.tolerance_ns, sorted(plan.required),
                       span=sorted(grid), window=w)
        if al.n_frames:
            pieces.append(w)
    if not pieces:
        return [ref]
    note = (f"bag {ref.bag_id} split at {_gap_text(gaps, rng[0], settings)} (s from the grid start) into {len(pieces)} "
            "segment(s), one episode each (rule: frames are never spliced across a gap)")
    log.info("%s", note)
    return [BagRef(ref.path, Segment(k, len(pieces), a, b, note)) for k, (a, b) in enumerate(pieces)]
