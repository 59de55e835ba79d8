"""ROS message mechanics shared by the ROS-based converters: time alignment and image decoding.

Nothing here reads a bag; the bag reader (`rhinovla_data/sources/rosbag.py`, for ROS bags and
Galbot's protobuf MCAP files) reads messages with its backends and hands this module plain arrays:

- `align(stamps, fps, policy, tolerance_ns, required)` puts asynchronous topics on one frame
  grid at `fps`: the grid runs from the latest first message to the earliest last message of
  the grid topics; per topic `nearest` takes the closest message within tolerance, `hold` the
  last message at or before the grid time within tolerance. Grid frames where a required topic
  (or a camera view) has no message within tolerance are dropped and counted; optional topics
  are only sampled, and `sample(...)` turns their misses into NaN so `assemble` masks them.
- `decode_image(...)` / `decode_compressed(...)` turn sensor_msgs/Image and CompressedImage
  payloads into the frame contract: (H, W, 3) uint8 RGB or (H, W, 1) uint16 depth in mm.
- `MessageFrames` is a FrameSource over the aligned image messages, decoded on demand.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Collection, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from rhinovla_data.contract.lazy import lazy_import
from rhinovla_data.sources import image_header
from rhinovla_data.sources.frames import FrameSourceError, Probe

cv2 = lazy_import("cv2")  # imported on first use: `--help` stays fast

AlignPolicy = Literal["nearest", "hold"]
ALIGN_POLICIES: tuple[str, ...] = ("nearest", "hold")
NS = 1_000_000_000
DEPTH_MAX_MM = 65535  # uint16 range; 32FC1 depths beyond it (or NaN / inf / <= 0) become 0 = no reading


# -- time alignment -------------------------------------------------------------------------


Window = tuple[int, int]
"""(start ns, end ns): the part of a recording a grid covers (a segment between gaps)."""


def in_window(s: np.ndarray, window: Window | None) -> np.ndarray:
    """The stamps of `s` inside `window` (all of them for None)."""
    s = np.asarray(s, np.int64)
    return s if window is None else s[(s >= window[0]) & (s <= window[1])]


def common_range(stamps: Mapping[str, np.ndarray], window: Window | None = None) -> tuple[int, int] | None:
    """(latest first stamp, earliest last stamp) over the topics, inside `window`; None when a topic has none."""
    inside = [in_window(s, window) for s in stamps.values()]
    if not inside or any(len(s) == 0 for s in inside):
        return None
    return max(int(s.min()) for s in inside), min(int(s.max()) for s in inside)


def _grid_span(stamps: Mapping[str, np.ndarray], fps: float, window: Window | None = None) -> tuple[int, int]:
    """(start ns, frame count) of the grid at `fps` from the latest first to the earliest last stamp."""
    if fps <= 0:
        raise ValueError(f"fps must be > 0, got {fps!r}")
    rng = common_range(stamps, window)
    if rng is None:
        return 0, 0
    start, end = rng
    if end < start:
        return start, 0
    return start, int(np.floor((end - start) * fps / NS + 1e-9)) + 1


def _at(start: int, fps: float, k: np.ndarray) -> np.ndarray:
    return start + np.round(k * (NS / fps)).astype(np.int64)


def time_grid(stamps: Mapping[str, np.ndarray], fps: float) -> np.ndarray:
    """(N,) int64 ns: frames at `fps` from the latest first stamp to the earliest last stamp.

    Empty when the topics do not overlap in time (or a topic has no message). Its size follows
    the time span; `align` never builds it whole (a clock jump would make it GBs).
    """
    start, n = _grid_span(stamps, fps)
    return _at(start, fps, np.arange(n))


MAX_GRID_FRAMES = 1_000_000  # kept-frame candidates per topic (9.3 h at 30 fps): one bag is one demonstration


class GridTooLong(ValueError):
    """The grid would hold more than MAX_GRID_FRAMES frames (the message says how long and why)."""


def _near_frames(s: np.ndarray, start: int, n: int, fps: float, policy: AlignPolicy, tolerance_ns: int) -> np.ndarray:
    """Sorted grid frame indices within tolerance of a message of `s` (a superset by one frame each side).

    Bounded by the grid (the ranges are made disjoint) and by the messages (each covers at most
    2 * tolerance * fps + 3 frames), not by the time span.
    """
    if n == 0 or len(s) == 0:
        return np.zeros(0, np.int64)
    s = np.unique(np.asarray(s, np.int64))
    lo = s - (0 if policy == "hold" else tolerance_ns)
    first = np.maximum(np.floor((lo - start) * fps / NS).astype(np.int64) - 1, 0)
    last = np.minimum(np.ceil((s + tolerance_ns - start) * fps / NS).astype(np.int64) + 1, n - 1)
    # s is sorted, so both ends are non-decreasing: start each range after the previous one's end,
    # making the ranges disjoint (a tolerance wider than the message spacing never multiplies the work)
    first = np.maximum(first, np.r_[first[:1], last[:-1] + 1])
    ok = last >= first
    first, last = first[ok], last[ok]
    if first.size == 0:
        return np.zeros(0, np.int64)
    counts = last - first + 1
    if int(counts.sum()) > MAX_GRID_FRAMES:  # checked before the frames are built
        raise GridTooLong(int(counts.sum()))
    steps = np.ones(int(counts.sum()), np.int64)  # expand the ranges [first, last] without a Python loop
    heads = np.cumsum(counts)[:-1]
    steps[0] = first[0]
    steps[heads] = first[1:] - last[:-1]
    return np.unique(np.cumsum(steps))


def match(stamps: np.ndarray, grid: np.ndarray, policy: AlignPolicy, tolerance_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """Pick one message per grid time. stamps (M,) int64 ns in any order, grid (N,) int64 ns.

    Returns (index (N,) int64 into `stamps`, -1 where none; ok (N,) bool = within tolerance).
    `nearest`: the closest stamp (ties go to the earlier one); `hold`: the last stamp at or
    before the grid time. A message counts only when |grid - stamp| <= tolerance_ns.
    """
    if policy not in ALIGN_POLICIES:
        raise ValueError(f"align policy {policy!r}; known: {', '.join(ALIGN_POLICIES)}")
    stamps = np.asarray(stamps, np.int64)
    grid = np.asarray(grid, np.int64)
    n = grid.shape[0]
    if stamps.size == 0:
        return np.full(n, -1, np.int64), np.zeros(n, bool)
    order = np.argsort(stamps, kind="stable")
    s = stamps[order]
    after = np.searchsorted(s, grid, side="right")  # first stamp > grid
    before = after - 1  # last stamp <= grid
    if policy == "hold":
        pick = before
    else:
        nxt = np.minimum(after, s.size - 1)
        prev = np.maximum(before, 0)
        d_prev = np.where(before >= 0, grid - s[prev], np.iinfo(np.int64).max)
        d_next = np.where(after < s.size, s[nxt] - grid, np.iinfo(np.int64).max)
        pick = np.where(d_next < d_prev, nxt, before)
    have = pick >= 0
    index = np.full(n, -1, np.int64)
    index[have] = order[pick[have]]
    ok = have.copy()
    ok[have] = np.abs(grid[have] - stamps[index[have]]) <= tolerance_ns
    return index, ok


@dataclass
class Alignment:
    """The result of `align`. Arrays cover the kept frames only (n = grid_ns.shape[0])."""

    grid_ns: np.ndarray  # (n,) int64 ns, the kept grid times
    n_grid: int  # grid frames before dropping
    index: dict[str, np.ndarray]  # topic -> (n,) int64 message index (into that topic's stamps), -1 = none
    valid: dict[str, np.ndarray]  # topic -> (n,) bool, a message within tolerance
    dropped_by: dict[str, int] = field(default_factory=dict)  # required topic -> grid frames it missed
    fps: float = 0.0
    policy: str = "nearest"
    tolerance_ns: int = 0

    @property
    def n_frames(self) -> int:
        return int(self.grid_ns.shape[0])

    @property
    def dropped(self) -> int:
        return self.n_grid - self.n_frames

    def describe(self) -> str:
        by = ", ".join(f"{t}: {k}" for t, k in sorted(self.dropped_by.items()) if k)
        return (
            f"aligned at {self.fps:g} fps ({self.policy}, tolerance {self.tolerance_ns / 1e6:g} ms): kept {self.n_frames} "
            f"of {self.n_grid} grid frames, dropped {self.dropped}" + (f" (outside tolerance: {by})" if by else "")
        )


def align(
    stamps: Mapping[str, np.ndarray],
    fps: float,
    policy: AlignPolicy,
    tolerance_ns: int,
    required: Collection[str],
    *,
    span: Collection[str] = (),
    window: Window | None = None,
) -> Alignment:
    """Align every topic of `stamps` (topic -> (M,) int64 ns) onto one grid at `fps`.

    The grid spans the `required` topics (required state/action sources and camera views); a grid
    frame is kept only when every required topic has a message within tolerance. The other
    topics are sampled on the kept frames and may miss (valid False). With no required topic
    the grid spans the `span` topics and keeps the frames where any of them has a message.
    `window`: only messages stamped inside it set the grid's range (a segment between gaps).
    Raises GridTooLong when more than MAX_GRID_FRAMES frames could be kept (a tolerance that bridges a clock jump).
    """
    grid_topics = list(required) or list(span)
    missing = [t for t in grid_topics if t not in stamps]
    if missing:
        raise KeyError(f"no stamps for required topic(s) {', '.join(missing)}")
    start, n = _grid_span({t: stamps[t] for t in grid_topics}, fps, window)
    # Only grid frames near a message of every required topic can be kept: build those, never
    # the whole span (memory follows the messages even across a 20-day clock jump).
    near = {}
    for t in grid_topics:
        try:
            near[t] = _near_frames(stamps[t], start, n, fps, policy, tolerance_ns)
        except GridTooLong as err:
            k = err.args[0]
            raise GridTooLong(
                f"{k} grid frames ({k / fps:.0f} s at {fps:g} fps) lie within the tolerance of a message of {t}, more than "
                f"{MAX_GRID_FRAMES} (rule: one episode is at most that long; a tolerance that bridges a clock jump would fill it "
                "with repeated messages)"
            ) from None
    if not grid_topics:
        frames = np.arange(n)
    else:
        frames = functools.reduce(np.intersect1d if required else np.union1d, near.values())
    grid = _at(start, fps, frames)
    matched = {t: match(s, grid, policy, tolerance_ns) for t, s in stamps.items()}
    if required:
        keep = np.logical_and.reduce([matched[t][1] for t in required])
    else:
        keep = np.logical_or.reduce([matched[t][1] for t in grid_topics]) if grid_topics else np.ones(grid.shape[0], bool)
    dropped_by = {}
    for t in required:
        covered = int(match(stamps[t], _at(start, fps, near[t]), policy, tolerance_ns)[1].sum())
        dropped_by[t] = n - covered
    return Alignment(
        grid_ns=grid[keep],
        n_grid=n,
        index={t: idx[keep] for t, (idx, _) in matched.items()},
        valid={t: ok[keep] for t, (_, ok) in matched.items()},
        dropped_by=dropped_by,
        fps=float(fps),
        policy=policy,
        tolerance_ns=int(tolerance_ns),
    )


# -- gaps and clock jumps ---------------------------------------------------------------------


@dataclass(frozen=True)
class Gap:
    """A silence of one topic: its last message before (`start_ns`) and first after (`end_ns`)."""

    topic: str
    start_ns: int
    end_ns: int


def find_gaps(stamps: Mapping[str, np.ndarray], max_gap_ns: int, window: Window | None = None) -> list[Gap]:
    """Every silence longer than `max_gap_ns` of any topic of `stamps`, inside the topics' common
    range (latest first .. earliest last stamp, within `window`), in time order."""
    rng = common_range(stamps, window)
    if rng is None or rng[1] < rng[0]:
        return []
    lo, hi = rng
    gaps = []
    for t, s in stamps.items():
        s = np.unique(in_window(s, window))
        at = np.flatnonzero(np.diff(s) > max_gap_ns)
        gaps += [Gap(t, int(s[i]), int(s[i + 1])) for i in at if s[i + 1] > lo and s[i] < hi]
    return sorted(gaps, key=lambda g: (g.start_ns, g.end_ns, g.topic))


def between_gaps(gaps: Sequence[Gap], lo: int, hi: int) -> list[Window]:
    """The windows of [lo, hi] outside every gap (gaps are open intervals; overlapping ones merge)."""
    pieces, at = [], lo
    for g in sorted(gaps, key=lambda g: g.start_ns):
        if g.start_ns >= at:
            pieces.append((at, min(g.start_ns, hi)))
        at = max(at, g.end_ns)
    if at <= hi:
        pieces.append((at, hi))
    return [(a, b) for a, b in pieces if a <= b]


def backward_jump(stamps: np.ndarray, max_step_ns: int) -> tuple[int, int, int] | None:
    """The first message stamped more than `max_step_ns` before an earlier message of the same
    topic, in recording order: (its index, the latest earlier stamp, its stamp); None when the
    clock only runs forward (small reorderings within `max_step_ns` are jitter, not a jump)."""
    s = np.asarray(stamps, np.int64)
    if s.size < 2:
        return None
    latest = np.maximum.accumulate(s)
    back = latest[:-1] - s[1:] > max_step_ns
    if not back.any():
        return None
    i = int(np.argmax(back)) + 1
    return i, int(latest[i - 1]), int(s[i])


def sample(values: np.ndarray, index: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Rows of `values` (M, k) at the aligned message indices -> (n, k) float64, NaN where not valid."""
    values = np.asarray(values, np.float64).reshape(len(values), -1)
    out = np.full((index.shape[0], values.shape[1]), np.nan)
    out[valid] = values[index[valid]]
    return out


# -- image decoding ---------------------------------------------------------------------------

COLOR_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8")
DEPTH_ENCODINGS = ("16UC1", "32FC1")  # REP 118: uint16 millimetres, float32 metres
_CHANNELS = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1, "8UC1": 1, "8UC3": 3, "16UC1": 1, "mono16": 1, "32FC1": 1}
_ITEMSIZE = {"16UC1": 2, "mono16": 2, "32FC1": 4}


def _to_view(img: np.ndarray, kind: str, modality: str, where: str) -> np.ndarray:
    """A decoded colour ('rgb' (H, W, 3) / 'gray' (H, W)) or depth ('depth' (H, W) uint16 mm) image for a view."""
    if modality == "rgb":
        if kind == "depth":
            raise FrameSourceError(f"{where}: a depth image (uint16 / float depth) cannot fill an rgb view")
        if kind == "gray":
            img = np.repeat(img[:, :, None], 3, axis=2)
        return np.ascontiguousarray(img, dtype=np.uint8)
    if modality == "depth":
        if kind != "depth":
            raise FrameSourceError(f"{where}: an 8-bit colour image cannot fill a depth view (expected 16UC1 mm or 32FC1 m)")
        return np.ascontiguousarray(img, dtype=np.uint16)[:, :, None]
    raise FrameSourceError(f"{where}: views of modality {modality!r} are not supported from ROS images (rgb, depth)")


def metres_to_mm(depth_m: np.ndarray) -> np.ndarray:
    """(H, W) float depth in metres -> uint16 millimetres; NaN, inf, <= 0 and > 65.535 m become 0 (no reading)."""
    d = np.asarray(depth_m, np.float64) * 1000.0
    ok = np.isfinite(d) & (d > 0) & (d <= DEPTH_MAX_MM)
    return np.where(ok, np.round(np.where(ok, d, 0.0)), 0).astype(np.uint16)


def decode_image(
    encoding: str, height: int, width: int, step: int, data: Any, is_bigendian: bool, modality: str, where: str
) -> np.ndarray:
    """A sensor_msgs/Image payload -> (H, W, 3) uint8 RGB or (H, W, 1) uint16 mm (by the view's modality).

    Supported: rgb8, bgr8, rgba8, bgra8, mono8 (grey, repeated to 3 channels), 16UC1 (depth mm),
    32FC1 (depth m, converted to mm). Rows may be padded (step >= width * pixel size).
    """
    if encoding not in _CHANNELS or encoding in ("8UC1", "8UC3", "mono16"):
        known = ", ".join(COLOR_ENCODINGS + DEPTH_ENCODINGS)
        raise FrameSourceError(f"{where}: unsupported image encoding {encoding!r} (supported: {known})")
    ch = _CHANNELS[encoding]
    itemsize = _ITEMSIZE.get(encoding, 1)
    row = width * ch * itemsize
    buf = np.frombuffer(memoryview(data).cast("B"), np.uint8) if not isinstance(data, np.ndarray) else data.reshape(-1).view(np.uint8)
    if height <= 0 or width <= 0:
        raise FrameSourceError(f"{where}: empty image ({height}x{width} {encoding})")
    if step < row:
        raise FrameSourceError(f"{where}: step {step} < {row} bytes per row for {width} px of {encoding}")
    if buf.size < step * (height - 1) + row:
        raise FrameSourceError(
            f"{where}: image data truncated: {height}x{width} {encoding} with step {step} needs {step * height} bytes, "
            f"message has {buf.size}"
        )
    rows = np.lib.stride_tricks.as_strided(buf, shape=(height, row), strides=(step, 1))
    if itemsize == 1:
        img = rows.reshape(height, width, ch)
    else:
        dt = np.dtype({"16UC1": "u2", "32FC1": "f4"}[encoding]).newbyteorder(">" if is_bigendian else "<")
        img = np.ascontiguousarray(rows).view(dt).reshape(height, width)
    if encoding in ("rgb8", "rgba8"):
        return _to_view(img[:, :, :3], "rgb", modality, where)
    if encoding in ("bgr8", "bgra8"):
        return _to_view(img[:, :, 2::-1], "rgb", modality, where)
    if encoding == "mono8":
        return _to_view(img[:, :, 0], "gray", modality, where)
    if encoding == "16UC1":
        return _to_view(img.astype(np.uint16), "depth", modality, where)
    return _to_view(metres_to_mm(img), "depth", modality, where)  # 32FC1


def decode_compressed(fmt: str, data: Any, modality: str, where: str) -> np.ndarray:
    """A sensor_msgs/CompressedImage payload (JPEG / PNG, or `compressedDepth` PNG) -> frame for the view.

    `format` is e.g. "jpeg", "png", "bgr8; jpeg compressed bgr8", "16UC1; compressedDepth png".
    compressedDepth carries a 12-byte header before the PNG: int32 format, float32 depthQuantA, depthQuantB;
    16UC1 PNGs are millimetres, 32FC1 ones hold quantized inverse depth (depth = A / (v - B) metres).
    The image header is checked before decoding (rhinovla_data.sources.image_header): a declared
    size over the cap is refused, and a depth view takes 16-bit PNGs only (an 8-bit one holds no mm).
    """
    buf = np.frombuffer(memoryview(data).cast("B"), np.uint8) if not isinstance(data, np.ndarray) else data.reshape(-1).view(np.uint8)
    quant = None
    if "compresseddepth" in fmt.lower():
        if buf.size < 12:
            raise FrameSourceError(f"{where}: compressedDepth payload of {buf.size} bytes has no 12-byte header")
        quant = np.frombuffer(buf[4:12].tobytes(), "<f4")
        buf = buf[12:]
    # the header first: a declared size over the cap is never decoded; a depth view needs 16 bits
    img, _ = image_header.decode(buf.tobytes(), where, what=f"compressed image ({fmt!r}, {buf.size} bytes)",
                                 bits=16 if modality == "depth" else None)
    if quant is not None:
        if "32FC1" in fmt:
            v = img.astype(np.float64)
            with np.errstate(divide="ignore", invalid="ignore"):
                depth_m = np.where(v > 0, quant[0] / (v - quant[1]), np.nan)
            return _to_view(metres_to_mm(depth_m), "depth", modality, where)
        return _to_view(img.astype(np.uint16), "depth", modality, where)
    if img.dtype == np.uint16 and img.ndim == 2:
        return _to_view(img, "depth", modality, where)  # 16-bit single-channel PNG: depth in mm
    if img.dtype != np.uint8:
        raise FrameSourceError(f"{where}: compressed image decodes to {img.dtype} {img.shape}, expected 8-bit colour or 16-bit depth")
    if img.ndim == 2:
        return _to_view(img, "gray", modality, where)
    code = cv2.COLOR_BGRA2RGB if img.shape[2] == 4 else cv2.COLOR_BGR2RGB
    return _to_view(cv2.cvtColor(img, code), "rgb", modality, where)


# -- frames ------------------------------------------------------------------------------------


@dataclass
class MessageFrames:
    """A FrameSource over the image messages aligned to an episode's frames.

    payloads: the distinct messages used (any objects `decode` understands); order (n,) int: the
    payload shown at each frame (a message repeats when the grid is faster than the camera).
    Decoding happens on demand, so only one decoded image per view is held at a time.
    """

    path: str
    payloads: Sequence[Any]
    order: np.ndarray
    decode: Callable[[Any], np.ndarray]
    _first: np.ndarray | None = field(default=None, init=False, repr=False)

    def _image(self, k: int) -> np.ndarray:
        img = self.decode(self.payloads[k])
        if img.ndim != 3:
            raise FrameSourceError(f"{self.path}: decoded image has shape {img.shape}, expected (H, W, C)")
        return img

    def probe(self) -> Probe:
        if len(self.order) == 0:
            raise FrameSourceError(f"{self.path}: no frames")
        if self._first is None:
            self._first = self._image(int(self.order[0]))
        h, w, c = self._first.shape
        return Probe(len(self.order), h, w, c, str(self._first.dtype))

    def frames(self) -> Iterator[np.ndarray]:
        shape = dtype = None
        last_k, last = -1, None
        for i, k in enumerate(self.order):
            k = int(k)
            if k != last_k:
                last, last_k = self._image(k), k
                if shape is None:
                    shape, dtype = last.shape, last.dtype
                elif last.shape != shape or last.dtype != dtype:
                    raise FrameSourceError(
                        f"{self.path}: frame {i} is {last.shape} {last.dtype}, earlier frames are {shape} {dtype} (image size changed)"
                    )
            yield last
