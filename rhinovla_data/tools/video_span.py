"""One episode's span of a shared LeRobot v3.0 mp4, as a small mp4 of its own (stream copy).

A v3.0 video file holds many episodes; an episode is [from_timestamp, to_timestamp) of it. The
span's packets are copied without decoding: from the keyframe at or before the episode's first
frame (in decode order, so every frame the span shows has its references) up to the last packet
of a frame shown before `to_timestamp` (in decode order: a reordered stream's later-shown
references come before the frames that use them). The copy's timestamps start at 0.

    seg = episode_span(Path("videos/observation.images.head_rgb/chunk-000/file-000.mp4"), 12.8, 25.6)
    seg.data        # the mp4 bytes; its first `seg.lead` frames (in display order) precede the span
    seg.own_bytes   # packet bytes of the span's own frames (what the episode costs in the shared file)
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import av

from rhinovla_data.contract.errors import RhinoVLAError
from rhinovla_data.write.encoding import remux


@dataclass(frozen=True)
class Segment:
    data: bytes  # an mp4 holding the span (and its lead-in from the keyframe)
    lead: int  # frames of the copy shown before the span (display order)
    frames: int  # frames of the span
    own_bytes: int  # packet bytes of the span's frames in the source file


def episode_span(path: Path, from_s: float, to_s: float) -> Segment:
    """The span [from_s, to_s) seconds of `path`'s first video stream (see the module docstring).

    A frame belongs to the span when its time t satisfies from_s - h <= t < to_s - h, h half a
    frame (lerobot's from/to timestamps are frame times, to_timestamp the first frame after)."""
    with av.open(str(path)) as c:
        s = c.streams.video[0]
        rate = s.average_rate or s.guessed_rate or 30
        half = 0.5 / float(rate)
        meta = [(float(p.pts * s.time_base) if p.pts is not None else None, p.is_keyframe, p.size) for p in c.demux(s) if p.dts is not None]
    inside = [i for i, (t, _, _) in enumerate(meta) if t is not None and from_s - half <= t < to_s - half]
    if not inside:
        raise RhinoVLAError(f"{path}: no frame in [{from_s:.3f}, {to_s:.3f}) s (the episode's span in meta/episodes)")
    first_t = min(meta[i][0] for i in inside)
    keys = [i for i, (t, key, _) in enumerate(meta) if key and t is not None and t <= first_t + 1e-9 and i <= min(inside)]
    start = keys[-1] if keys else 0
    stop = max(inside) + 1
    lead = sum(1 for t, _, _ in meta[start:stop] if t is not None and t < from_s - half)
    buf = io.BytesIO()
    remux(path, buf, packets=range(start, stop))
    return Segment(buf.getvalue(), lead, len(inside), sum(meta[i][2] for i in inside))
