"""Validation rules on the video files, read through our own frame reader (PyAV) on a fixed pool.

Per video file (one mp4 holds a run of episodes of one view), from meta/episodes (streamed):

- it opens, at the dataset's fps, its stream's size, pixel format and frame count are what
  info.json declares for the feature (shape, video.height/width/channels, depth) and what its
  episodes span ("video streams match info.json"); each episode's span is its length / fps;
- default mode: the first and last frame of every episode decode at the timestamps
  LeRobotDataset will ask for, within lerobot's `tolerance_s`, at the declared size;
- full mode: every frame decodes (a frame lost to a corrupt packet mid-GOP is named with its
  episode and frame), at the declared size, and each episode's pixels match its image
  statistics (check/pixels.py).

Files are checked on a pool of DECODE_THREADS threads created once per validation, each decoding
with a single-threaded decoder (lerobot's reader starts a new thread pool per item, and their
arenas kept what they freed: the validator's memory grew with the dataset); at most
2 x DECODE_THREADS files are in flight, so memory is flat in the number of files and episodes.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from rhinovla_data.check.meta import FPS_DATA, TOLERANCE_S, episode_rows
from rhinovla_data.check.pixels import EpisodePixels, pixel_problems
from rhinovla_data.check.report import ValidationReport
from rhinovla_data.contract.columns import DEPTH_UNIT

VIDEO_OPENS = "video files open"
STREAMS = "video streams match info.json"
SPANS = "video spans match episodes"
FIRST_LAST = "first and last frames decode"
DECODES = "every video frame decodes"
PIXEL_STATS = "image stats match the pixels"
DECODE_THREADS = 2
PIXEL_KEYS = ("mean", "std", "count")


@dataclass
class Episode:
    index: int
    start: float | None  # from_timestamp (s) in the file
    length: int | None
    stored: dict[str, Any] = field(default_factory=dict)  # its image statistics in meta/episodes (full mode)


@dataclass
class View:
    """What the checks of one video feature need from info.json and the sidecar."""

    key: str
    shape: tuple[int, int, int] | None  # (H, W, C) declared
    depth: bool
    info: dict[str, Any]


@dataclass
class FileResult:
    """The violations one file gave (added to the report on the main thread) and what it decoded."""

    problems: list[tuple[str, str, str]] = field(default_factory=list)
    misses: list[tuple[str, np.ndarray, Any]] = field(default_factory=list)  # (rule, hits, describe) for add_many
    frames: int = 0  # frames decoded
    header_frames: int | None = None  # the frame count the stream's header declares
    span: int | None = None  # the frames this run of episodes spans
    decoded_all: int | None = None  # full mode: frames that decoded (None: decoding stopped early)

    def add(self, rule: str, where: str, detail: str) -> None:
        self.problems.append((rule, where, detail))


def _groups(root: Path, key: str, full: bool) -> Iterator[tuple[tuple[Any, Any], list[Episode]]]:
    """((chunk, file), episodes) per run of episodes stored in one file."""
    base = f"videos/{key}"
    cols = ["episode_index", "length", f"{base}/chunk_index", f"{base}/file_index", f"{base}/from_timestamp"]
    stats = [f"stats/{key}/{s}" for s in PIXEL_KEYS] if full else []
    current, eps = None, []
    for row in episode_rows(root, cols + stats):
        where = (row.get(cols[2]), row.get(cols[3]))
        if where != current and eps:
            yield current, eps
            eps = []
        current = where
        stored = {s: row[f"stats/{key}/{s}"] for s in PIXEL_KEYS if row.get(f"stats/{key}/{s}") is not None}
        eps.append(Episode(row.get("episode_index"), row.get(cols[4]), row.get("length"), stored))
    if eps:
        yield current, eps


def view_of(key: str, ft: dict[str, Any], modality: str | None) -> View:
    shape = ft.get("shape")
    shape = tuple(int(x) for x in shape) if isinstance(shape, list) and len(shape) == 3 and all(type(x) is int for x in shape) else None
    info = ft.get("info") if isinstance(ft.get("info"), dict) else {}
    depth = bool(info.get("is_depth_map")) or modality == "depth"
    return View(key, shape, depth, info)


def check_view_declarations(report: ValidationReport, view: View, modality: str | None) -> None:
    """info.json's declaration of one video feature agrees with itself and with the sidecar's modality."""
    where = f"meta/info.json features.{view.key}"
    if view.shape is None:
        report.add(STREAMS, f"{where}.shape", "expected [height, width, channels]")
        return
    h, w, c = view.shape
    for name, want in (("video.height", h), ("video.width", w), ("video.channels", c)):
        gray_as_rgb = name == "video.channels" and view.info.get(name) == 1 and c == 3 and _gray(view.info.get("video.pix_fmt"))
        if name in view.info and view.info[name] != want and not gray_as_rgb:  # lerobot's decoders give a gray stream as RGB
            report.add(STREAMS, f"{where}.info.{name}", f"{view.info[name]!r}, the feature's shape says {want}")
    if modality is not None:
        want_c = 1 if modality == "depth" else 3
        if c != want_c:
            report.add(STREAMS, f"{where}.shape", f"{c} channels, a {modality} view (sidecar view map) has {want_c}")
        if bool(view.info.get("is_depth_map")) != (modality == "depth"):
            report.add(STREAMS, f"{where}.info.is_depth_map", f"{view.info.get('is_depth_map')!r}, the sidecar's view map says {modality}")
    if view.depth and view.info.get("depth_unit") != DEPTH_UNIT:
        report.add(STREAMS, f"{where}.info.depth_unit", f"{view.info.get('depth_unit')!r}, depth views hold uint16 {DEPTH_UNIT} (SPEC section 3; "
                   "lerobot scales the frames by it)")


def _gray(pix_fmt) -> bool:
    return isinstance(pix_fmt, str) and pix_fmt.startswith("gray")


def _stream_problems(res: FileResult, rel: str, stream, view: View, fps: int | None, eps: list[Episode]) -> None:
    """Header checks of one file's stream; notes its declared frame count and the frames its episodes span."""
    rate = stream.average_rate or stream.guessed_rate
    if fps is not None and rate is not None and rate != fps:
        res.add(FPS_DATA, rel, f"the stream runs at {float(rate):g} fps, the dataset at {fps}")
    cc = stream.codec_context
    if view.shape is not None and (cc.height, cc.width) != view.shape[:2]:
        res.add(STREAMS, rel, f"frames are {cc.height}x{cc.width}, meta/info.json declares {view.key} {view.shape[0]}x{view.shape[1]}")
    fmt = cc.pix_fmt or ""
    if view.shape is not None and fmt and view.shape[2] == 1 and not _gray(fmt):  # a gray stream in an RGB view decodes as RGB
        res.add(STREAMS, rel, f"pixel format {fmt}, meta/info.json declares {view.shape[2]} channel(s) for {view.key}")
    if view.depth and fmt and not fmt.startswith("gray"):
        res.add(STREAMS, rel, f"pixel format {fmt} in depth view {view.key} (lerobot's depth codec stores gray12le)")
    res.header_frames = int(stream.frames) if stream.frames else None
    if fps is not None and all(e.start is not None and e.length is not None for e in eps):
        res.span = max(round(float(e.start) * fps) + int(e.length) for e in eps)


def _first_last(res: FileResult, rel: str, container, stream, view: View, fps: int, eps: list[Episode]) -> None:
    """Decode the first and last frame of every episode at the timestamps LeRobotDataset asks for.

    Like lerobot's reader it seeks to the keyframe before a wanted time and decodes forward, but
    it keeps decoding instead of seeking again when no keyframe lies between the last decoded
    frame and the next wanted one (the next episode's first frame follows this one's last)."""
    import av

    wanted: dict[float, list[tuple[int, str]]] = {}
    for e in eps:
        if e.start is not None and e.length:
            for which, t in (("first", float(e.start)), ("last", float(e.start) + (int(e.length) - 1) / fps)):
                wanted.setdefault(t, []).append((e.index, which))
    if not wanted:
        return
    base = stream.time_base
    keys: list[float] = []
    try:
        keys += (float(p.pts * p.time_base) for p in container.demux(stream) if p.is_keyframe and p.pts is not None)
    except (av.error.FFmpegError, ValueError):
        pass  # a damaged file: the keyframes before the damage (the frames after it are named below)
    keys = np.array(sorted(keys))
    frames, last = None, None
    for t in sorted(wanted):
        before = keys[np.searchsorted(keys, t + TOLERANCE_S, side="right") - 1] if keys.size and keys[0] <= t + TOLERANCE_S else -np.inf
        if frames is None or last is None or last >= t - TOLERANCE_S or before > last:
            container.seek(max(0, int((t - TOLERANCE_S) / base)), stream=stream, backward=True, any_frame=False)
            frames = container.decode(stream)
        got, failed = None, None
        try:
            for frame in frames:
                if frame.time is None:
                    continue
                last = float(frame.time)
                if last >= t - TOLERANCE_S:
                    got = frame
                    break
        except (av.error.FFmpegError, ValueError) as err:  # a damaged packet: this frame is lost, the next wanted one is sought again
            failed, frames = f"{type(err).__name__}: {err}", None
        res.frames += got is not None
        for index, which in wanted[t]:
            where = f"episode {index} {which} frame ({view.key})"
            if got is None or abs(got.time - t) > TOLERANCE_S:
                near = failed or (f"nearest {got.time:.4f}s" if got is not None else "no frame at or after it")
                res.add(FIRST_LAST, where, f"no decodable frame at {t:.4f}s of {rel} ({near}); LeRobotDataset fails on it")
            elif view.shape is not None and (got.height, got.width) != view.shape[:2]:
                res.add(STREAMS, where, f"decoded {got.height}x{got.width}, meta/info.json declares {view.shape[0]}x{view.shape[1]}")


def _nearest(times: np.ndarray, want: np.ndarray) -> np.ndarray:
    """For each wanted time, the nearest of the sorted `times` (inf when there is none)."""
    if not times.size:
        return np.full(len(want), np.inf)
    right = np.clip(np.searchsorted(times, want), 0, times.size - 1)
    left = np.clip(right - 1, 0, times.size - 1)
    return np.where(np.abs(times[left] - want) < np.abs(times[right] - want), times[left], times[right])


def _every_frame(res: FileResult, rel: str, container, stream, view: View, fps: int | None, eps: list[Episode]) -> None:
    """Decode every frame: sizes, the frame at each episode frame's timestamp, the frame count, and
    (for episodes with stored statistics) the pixels' statistics."""
    import av

    from rhinovla_data.sources.frames import settled

    times: list[float] = []
    sizes_off = 0
    starts = np.array([float(e.start) if e.start is not None else np.inf for e in eps])
    ends = np.array([float(e.start) + int(e.length) / fps if e.start is not None and e.length and fps else -np.inf for e in eps])
    pixels: dict[int, EpisodePixels] = {}
    error = None
    try:
        with settled(stream):  # a decode error mid-file must not leave frame threads running into the free (deadlock)
            for frame in container.decode(stream):
                t = float(frame.time) if frame.time is not None else float("nan")
                times.append(t)
                if view.shape is not None and (frame.height, frame.width) != view.shape[:2]:
                    if not sizes_off:
                        res.add(STREAMS, f"{rel} frame {len(times) - 1}", f"decoded {frame.height}x{frame.width}, meta/info.json declares "
                                f"{view.shape[0]}x{view.shape[1]} for {view.key}")
                    sizes_off += 1
                    continue
                i = int(np.searchsorted(starts, t + TOLERANCE_S, side="right")) - 1
                if 0 <= i < len(eps) and t < ends[i] - TOLERANCE_S and eps[i].stored:
                    pixels.setdefault(i, EpisodePixels(view.info if view.depth else None)).add(frame)
    except (av.error.FFmpegError, OSError, ValueError, IndexError) as err:
        error = f"decoding stopped after {len(times)} frames ({type(err).__name__}: {err})"
    res.frames += len(times)
    if error:
        res.add(DECODES, rel, error)
    if error is None:
        res.decoded_all = len(times)
    decoded = np.sort(np.asarray(times))
    for i, e in enumerate(eps):
        complete = error is None
        if fps is not None and e.start is not None and e.length is not None:
            want = float(e.start) + np.arange(int(e.length)) / fps
            near = _nearest(decoded, want)
            miss = np.abs(near - want) > TOLERANCE_S
            complete &= not miss.any()
            res.misses.append((DECODES, miss, lambda k, e=e, want=want, near=near: (
                f"episode {e.index} frame {k[0]} ({view.key})",
                f"no decodable frame at {want[k[0]]:.4f}s of {rel} (nearest {near[k[0]]:.4f}s); LeRobotDataset fails on it")))
        if i in pixels and complete:  # (an episode missing frames is named by DECODES; its statistics cannot match)
            for p in pixel_problems(e.stored, pixels[i].stats(), depth=view.depth):
                res.add(PIXEL_STATS, f"meta/episodes episode {e.index} stats/{view.key}", p)


def _check_file(path: Path, rel: str, view: View, fps: int | None, eps: list[Episode], mode: str) -> FileResult:
    """Every check of one video file (runs on the pool; touches no shared state)."""
    import av

    res = FileResult()
    first = f"episode {eps[0].index}" + (f"-{eps[-1].index}" if len(eps) > 1 else "")
    try:
        with av.open(str(path)) as container:
            if not container.streams.video:
                res.add(VIDEO_OPENS, rel, f"{view.key} of {first}: no video stream")
                return res
            stream = container.streams.video[0]
            stream.thread_count = 1  # one decoding thread per file: the pool is the parallelism
            _stream_problems(res, rel, stream, view, fps, eps)
            if mode == "full":
                _every_frame(res, rel, container, stream, view, fps, eps)
            elif mode == "frames" and fps is not None:
                _first_last(res, rel, container, stream, view, fps, eps)
    except (av.error.FFmpegError, OSError, IndexError, ValueError) as err:
        res.add(VIDEO_OPENS if not res.frames else (DECODES if mode == "full" else FIRST_LAST), rel,
                f"{view.key} of {first} cannot be {'opened' if not res.frames else 'decoded'} ({type(err).__name__}: {err})")
    return res


def check_video_spans(report: ValidationReport, root: Path, keys: list[str], fps: int | None) -> None:
    """Each episode's from/to timestamps in each video span its length / fps (streamed)."""
    if fps is None:
        return
    for k in keys:
        for row in episode_rows(root, ["episode_index", "length", f"videos/{k}/from_timestamp", f"videos/{k}/to_timestamp"]):
            e, length = row.get("episode_index"), row.get("length")
            a, b = row.get(f"videos/{k}/from_timestamp"), row.get(f"videos/{k}/to_timestamp")
            if a is None or b is None:
                report.add(SPANS, f"episode {e} {k}", "no from/to timestamps in meta/episodes")
            elif type(length) is int and abs((b - a) - length / fps) > 1.5 / fps:
                report.add(SPANS, f"episode {e} {k}", f"video span {b - a:.3f}s != {length} frames / {fps} fps")


def _files(report: ValidationReport, root: Path, pattern: str, views: dict[str, View], mode: str) -> Iterator[tuple[str, View, str, list[Episode]]]:
    """(key, view, file path relative to root, its episodes) of every video file meta/episodes names."""
    for key, view in views.items():
        for (chunk, file), eps in _groups(root, key, mode == "full"):
            try:
                rel = pattern.format(video_key=key, chunk_index=chunk, file_index=file)
            except (KeyError, ValueError, IndexError) as err:
                report.add(VIDEO_OPENS, f"meta/info.json video_path {pattern!r}", f"cannot name the file of {key} ({err})")
                return
            yield key, view, rel, eps


def check_videos(report: ValidationReport, root: Path, info: dict[str, Any], fps: int | None, modalities: dict[str, str], *,
                 mode: str, progress: bool = False) -> None:
    """Every video file of meta/episodes (see the module doc). mode: "header" (open, stream
    headers), "frames" (and every episode's first/last frame), "full" (every frame, pixel stats)."""
    pattern = info.get("video_path")
    features = info.get("features") if isinstance(info.get("features"), dict) else {}
    views = {k: view_of(k, ft, modalities.get(k)) for k, ft in features.items() if isinstance(ft, dict) and ft.get("dtype") == "video"}
    for k, v in views.items():
        check_view_declarations(report, v, modalities.get(k))
    check_video_spans(report, root, list(views), fps)
    if not pattern or not views:
        return
    t0 = time.perf_counter()
    bar = tqdm(desc="validate: decode every frame" if mode == "full" else "validate: video files", unit="frame" if mode == "full" else "file",
               total=info.get("total_frames", 0) * len(views) if mode == "full" else None, disable=not progress, leave=False)
    pending: list[tuple[str, Future]] = []
    frames = 0
    counts: dict[str, list] = {}  # file -> [header frames, frames its episodes span, frames decoded] (a file's episodes may come in several runs)

    def collect(rel: str, f: Future) -> None:
        nonlocal frames
        res: FileResult = f.result()
        for rule, where, detail in res.problems:
            report.add(rule, where, detail)
        for rule, hits, describe in res.misses:
            report.add_many(rule, hits, describe)
        frames += res.frames
        seen = counts.setdefault(rel, [res.header_frames, res.span, res.decoded_all])
        if res.span is not None and seen[1] is not None:
            seen[1] = max(seen[1], res.span)
        bar.update(res.frames if mode == "full" else 1)

    with ThreadPoolExecutor(DECODE_THREADS, thread_name_prefix="validate-video") as pool:
        for key, view, rel, eps in _files(report, root, pattern, views, mode):
            pending.append((rel, pool.submit(_check_file, root / rel, rel, view, fps, eps, mode)))
            while len(pending) >= 2 * DECODE_THREADS:  # bounded: memory flat in the number of files
                collect(*pending.pop(0))
        for rel, f in pending:
            collect(rel, f)
    bar.close()
    for rel, (header, span, decoded) in counts.items():
        if span is not None and header is not None and header != span:
            report.add(STREAMS, rel, f"the stream declares {header} frames, its episodes span {span} (frames added, cut or replaced)")
        if span is not None and decoded is not None and decoded != span:
            report.add(DECODES, rel, f"{decoded} frames decode, its episodes span {span}")
    if mode == "full":
        report.decoded_frames += frames
        report.decode_seconds += time.perf_counter() - t0
