"""What the header of a video file says about its first video stream, read once per file version.

A conversion asks about every source mp4 several times before it decodes it: the view's probe
(frame count and size, sources/frames.VideoFile.probe) and the copy plan (codec, pixel format,
rate, frame count: write/encoding.stream_signature). Each PyAV open probes the stream: 0.4 ms of
CPU for bench/convert.py's 480x640 AV1 files on an idle core, several ms of wall time beside the
copy checks; its 8 episodes x 3 cameras opened each mp4 twice for these questions. `stream_facts`
opens it once and remembers the answer for as long as the file's inode, size and modification
time stay the same.

    facts = stream_facts(path)   # after the caller's require_regular: a FIFO would block the open
    facts.frames, facts.height, facts.width, facts.rate, facts.codec, facts.pix_fmt

Raises what PyAV raises (av.error.FFmpegError, OSError) or ValueError for a file without a video
stream; callers word the error for their rule. Failures are not remembered.
"""

from __future__ import annotations

import os
import threading
from collections import OrderedDict
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

from rhinovla_data.contract.lazy import lazy_import

av = lazy_import("av")

CACHED = 4096  # files remembered (a few hundred bytes each)


@dataclass(frozen=True)
class StreamFacts:
    codec: str  # the codec's canonical name (av1, h264, ...)
    width: int  # as the codec context declares them (0 where a container declares none)
    height: int
    pix_fmt: str
    rate: Fraction | None  # average (else guessed) frame rate; None where the container states none
    frames: int  # the header's frame count, else the number of non-empty packets


_lock = threading.Lock()
_known: OrderedDict[tuple, StreamFacts] = OrderedDict()


def stream_facts(path: str | Path) -> StreamFacts:
    st = os.stat(path)
    key = (os.fspath(path), st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)
    with _lock:
        facts = _known.get(key)
        if facts is not None:
            _known.move_to_end(key)
            return facts
    facts = _read(path)
    with _lock:
        _known[key] = facts
        while len(_known) > CACHED:
            _known.popitem(last=False)
    return facts


def _read(path: str | Path) -> StreamFacts:
    with av.open(os.fspath(path)) as container:
        if not container.streams.video:
            raise ValueError("no video stream")
        s = container.streams.video[0]
        n = s.frames or sum(1 for p in container.demux(s) if p.size)  # no frame count in the header: count packets
        rate = s.average_rate or s.guessed_rate
        cc = s.codec_context
        return StreamFacts(cc.codec.canonical_name, cc.width, cc.height, cc.pix_fmt or "", Fraction(rate) if rate else None, int(n))
