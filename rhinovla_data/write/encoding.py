"""Video output for conversion: stream-copy (remux) source mp4s, or encode frames without loss.

lerobot's StreamingVideoEncoder (restated in write/stream_encoder.py) is built for live recording:
when its queue is full it DROPS frames. A converter must never drop a frame, so `ConversionEncoder`
blocks instead. It also
stream-copies views whose source is already an mp4 lerobot can decode, so the common case
(AgiBot's AV1 camera files) is written without decoding or re-encoding a single frame; lerobot
still concatenates the per-episode files into its v3.0 shared mp4s and records the
from/to timestamps, exactly as for files it encoded itself.

Every copied stream is still DECODED once, on a thread per view while the episode's other views
encode: that proves every frame decodes (a corrupt frame quarantines the episode before anything
is written) and gives the view the image statistics lerobot's streaming encoder computes for
the frames it encodes (per channel, over every frame downsampled as lerobot does; exact from a
256-bin count, `image_stats.Uint8ChannelStats`, where lerobot's running histograms approximate them), so
meta/stats.json has an entry for every camera, copied or encoded.
"""

from __future__ import annotations

import concurrent.futures as cf
import json
import queue
import tempfile
import threading
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import BinaryIO

import av
import numpy as np

from rhinovla_data.contract.inputs import InputError, require_regular
from rhinovla_data.sources.frames import settled
from rhinovla_data.sources.media import core_share
from rhinovla_data.sources.stream_facts import stream_facts
from rhinovla_data.write.image_stats import DownsampledRGB, Uint8ChannelStats
from rhinovla_data.write.lerobot_format import RunningQuantileStats, auto_downsample_height_width
from rhinovla_data.write.stream_encoder import StreamingEncoder
from rhinovla_data.write.threads import submit

# Codecs lerobot's decoders (PyAV / torchcodec) read; a stream in one of these can be copied.
REMUXABLE_CODECS = frozenset({"av1", "h264", "hevc", "vp9", "mpeg4"})
# info.json video keys that describe an encoder run, not the stream; wrong for copied streams.
ENCODER_ONLY_INFO = ("video.g", "video.crf", "video.preset", "video.fast_decode", "video.extra_options", "video.video_backend")


class RemuxError(Exception):
    """A source stream cannot be copied into the dataset; the message says why."""


@dataclass(frozen=True)
class StreamSignature:
    """What must be identical for stream-copied episodes to concatenate into one mp4."""

    codec: str
    width: int
    height: int
    pix_fmt: str
    fps: Fraction

    def __str__(self) -> str:
        return f"{self.codec} {self.width}x{self.height} {self.pix_fmt} {float(self.fps):g} fps"


def stream_signature(path: str | Path) -> tuple[StreamSignature, int]:
    """(signature, frame count) of the first video stream of an mp4. Raises RemuxError."""
    try:
        require_regular(path, "video file")  # a FIFO would block PyAV's open forever
    except InputError as err:
        raise RemuxError(str(err)) from None
    try:
        f = stream_facts(path)  # read once per file (the view's probe asked already)
    except (av.error.FFmpegError, OSError, IndexError, ValueError) as err:
        raise RemuxError(f"{path}: cannot read the stream ({err})") from err
    return StreamSignature(f.codec, f.width, f.height, f.pix_fmt, f.rate or Fraction(0)), f.frames


def check_remuxable(path: str | Path, fps: int, n_frames: int, reference: StreamSignature | None) -> StreamSignature:
    """Can this mp4 be copied as the episode's view? Returns its signature or raises RemuxError."""
    sig, n = stream_signature(path)
    if sig.codec not in REMUXABLE_CODECS:
        raise RemuxError(f"{path}: codec {sig.codec} is not one lerobot decodes ({', '.join(sorted(REMUXABLE_CODECS))})")
    if sig.fps != fps:
        raise RemuxError(f"{path}: {float(sig.fps):g} fps, the dataset is {fps} fps")
    if n != n_frames:
        raise RemuxError(f"{path}: frame count mismatch: video has {n} frames, proprio has {n_frames}")
    if reference is not None and sig != reference:
        raise RemuxError(f"{path}: stream {sig} differs from the dataset's {reference} (stream copy needs identical streams; use --reencode)")
    return sig


def presentation_start(stream, first_packet) -> int:
    """When a video stream's first frame is shown, in its time_base: the stream's start_time, else
    the first packet's pts. Not its first dts: with B-frames that is earlier (see remux)."""
    if stream.start_time is not None:
        return int(stream.start_time)
    return int(first_packet.pts if first_packet.pts is not None else first_packet.dts)


def stream_duration(stream, container) -> Fraction:
    """Seconds of a video stream, as lerobot's `get_video_duration_in_s` reads them."""
    if stream.duration is not None:
        return Fraction(stream.duration) * stream.time_base
    return Fraction(container.duration, 1_000_000)


def remux(src: str | Path, dst: str | Path | BinaryIO, packets: range | None = None) -> None:
    """Copy the first video stream of `src` into a new mp4 at `dst`, the first frame shown at time 0.

    The shift is the stream's presentation start, not its first dts: a stream with B-frames
    (x265, x264 above `ultrafast`) decodes ahead of display, so its first dts is negative (-2
    frames for x265's defaults) and a dts shift would show frame 0 at 2 / fps, where lerobot
    (tolerance_s 1e-4) no longer finds it. The muxer keeps the negative dts (an edit list).
    dst: a path or a writable binary file. packets: only the packets at these positions of the
    stream's decode order (a span that starts at a keyframe, rhinovla_data.tools.video_span: shifted
    by its first dts, which that module accounts for)."""
    target = str(dst) if isinstance(dst, (str, Path)) else dst
    with av.open(str(src)) as inp, av.open(target, "w", format="mp4") as out:
        s_in = inp.streams.video[0]
        s_out = out.add_stream_from_template(s_in, opaque=True)
        offset = None
        i = -1
        for packet in inp.demux(s_in):
            if packet.dts is None:  # the demuxer's flush packet
                continue
            i += 1
            if packets is not None and i not in packets:
                if i >= packets.stop:
                    break
                continue
            if offset is None:
                offset = presentation_start(s_in, packet) if packets is None else packet.dts
            packet.dts -= offset
            if packet.pts is not None:
                packet.pts -= offset
            packet.stream = s_out
            out.mux(packet)


def check_threads(views: int) -> int:
    """Decoder threads of each of `views` copy checks running at once: one each when the views alone
    fill the cores (decoder threads cost ~2x the CPU per frame here), else 0 (the decoder's own choice)."""
    return 1 if views >= core_share() else 0


@dataclass
class Demuxed:
    """The packets of a checked mp4's video stream, in file order (the demuxer's flush packet left
    out), and what muxing them after other files needs: its time base, when its first frame is
    shown (`presentation_start`) and its duration (lerobot's `get_video_duration_in_s`)."""

    packets: list
    time_base: Fraction
    start: int
    duration: Fraction

    @classmethod
    def of(cls, stream, container, packets: list) -> Demuxed:
        """`packets` of `stream` with its facts, read while `container` is open."""
        start = presentation_start(stream, packets[0]) if packets else 0
        return cls(packets, stream.time_base, start, stream_duration(stream, container))


KEEP_PACKETS_BYTES = 16 << 20  # a checked mp4 up to this size hands its packets to the muxer (not demuxed twice); held: <= 2 episodes of them


class CopiedStreamCheck:
    """Decode every frame of a copied mp4: count them, and accumulate their image statistics.

    `start()` runs it on one of the run's check threads (threads.submit), `join()` waits for it.
    A check that passes keeps the stream's packets (`demuxed`) when the file is at most
    KEEP_PACKETS_BYTES, so the muxer copies them without opening and demuxing it again."""

    BATCH = 32  # frames per swscale and histogram call (a few MB of kept pixels)

    def __init__(self, path: str, n_frames: int, threads: int = 0):
        self.path, self.n_frames, self.threads = path, n_frames, threads
        self.stats: dict[str, np.ndarray] | None = None
        self.error: str | None = None
        self.demuxed: Demuxed | None = None
        self._done: cf.Future | None = None

    def start(self) -> None:
        self._done = submit("check", self.run)

    def join(self) -> None:
        if self._done is not None:
            self._done.result()

    def run(self) -> None:
        tracker, n = Uint8ChannelStats(), 0
        sample = DownsampledRGB(tracker.update, self.BATCH)  # lerobot's decoding and streaming-stats downsampling
        try:
            require_regular(self.path, "video file")  # started ahead of the episode's probe: a FIFO would block here
        except InputError as err:
            self.error = str(err)
            return
        try:
            packets = [] if Path(self.path).stat().st_size <= KEEP_PACKETS_BYTES else None
            with av.open(self.path) as c:
                stream = c.streams.video[0]
                stream.thread_type = "AUTO"
                stream.codec_context.thread_count = self.threads  # 0: the decoder's own choice
                size = (stream.codec_context.height, stream.codec_context.width)  # what the container declares, and the dataset records
                with settled(stream):  # a corrupt packet stops the loop: drain the frame threads before the free (deadlock)
                    for packet in c.demux(stream):  # (what c.decode(stream) does, keeping the packets)
                        if packets is not None and packet.dts is not None:
                            packets.append(packet)
                        for frame in packet.decode():
                            size = size if all(size) else (frame.height, frame.width)  # a container that declares none
                            if (frame.height, frame.width) != size:  # a mid-file change (any codec): copied as is, it would reach training
                                self.error = (f"{self.path}: frame {n} is {frame.height}x{frame.width}, the stream declares {size[0]}x{size[1]} "
                                              "(rule: one frame size per video; a mid-file change is never copied or rescaled silently)")
                                return
                            sample.add(frame)
                            n += 1
                demuxed = Demuxed.of(stream, c, packets) if packets else None
            sample.flush()
        except (av.error.FFmpegError, OSError, ValueError) as err:
            self.error = f"{self.path}: corrupt video, decoding frame {n} failed ({err})"
            return
        if n != self.n_frames:
            self.error = f"{self.path}: corrupt or truncated video: {n} frames decode, the episode has {self.n_frames}"
        else:  # lerobot's encoder thread gives none for a 1-frame episode; its count is pixels, so one frame is enough
            self.stats, self.demuxed = tracker.get_statistics(), demuxed


class ConversionEncoder(StreamingEncoder):
    """lerobot's streaming encoder (write/stream_encoder.py) that never drops frames and stream-copies
    the views set by `remux_next`."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._remux: dict[str, str] = {}
        self._checks: dict[str, CopiedStreamCheck] = {}
        self._early: dict[tuple[str, str, int], CopiedStreamCheck] = {}  # (episode, mp4, frames) -> a check started ahead
        self._early_lock = threading.Lock()
        self._temp_dir: Path | None = None
        self._first: dict[str, np.ndarray | None] = {}  # frame 0 of each encoded view, while it is the only one
        self.demuxed: dict[str, Demuxed] = {}  # the copied views of the episode finish_episode gave last: their checked packets
        # True: copied views come back as their source mp4 (the file-level writer muxes them once);
        # False: as a remuxed temp copy (lerobot's writer moves or concatenates it)
        self.copy_in_place = False

    def anticipate(self, episode: str, sources: dict[str, str], n_frames: int) -> None:
        """Start the decoding checks of a coming episode's mp4s now (any thread: the loader's calls
        it), so they run while the episode before it is finished and saved; `remux_next` for that
        episode takes over those of the files it copies and drops the rest."""
        threads = check_threads(len(sources))
        with self._early_lock:
            for src in sources.values():
                if (episode, src, n_frames) not in self._early:
                    check = self._early[episode, src, n_frames] = CopiedStreamCheck(src, n_frames, threads)
                    check.start()

    def remux_next(self, sources: dict[str, str], n_frames: int | None, episode: str | None = None) -> None:
        """Views of the next episode to copy from these mp4 files instead of encoding frames.

        Their decoding check starts now (or started when the episode was loaded: `anticipate`), in
        parallel with the frames fed for the other views; `n_frames=None` copies unchecked and
        without image statistics (benchmarks of plain copying).
        """
        self._remux = dict(sources)
        threads = check_threads(len(self._remux))
        with self._early_lock:  # this episode's checks started ahead; the unused ones are dropped (they finish unread)
            early = {(s, n): c for (e, s, n), c in self._early.items() if e == episode}
            self._early = {k: c for k, c in self._early.items() if k[0] != episode}
        self._checks = {}
        if n_frames is not None:
            for k, src in self._remux.items():
                check = early.pop((src, n_frames), None)
                if check is None:
                    check = CopiedStreamCheck(src, n_frames, threads)
                    check.start()
                self._checks[k] = check

    def verify_copies(self) -> list[str]:
        """Wait for the decoding checks of this episode's copied views; returns their problems."""
        for t in self._checks.values():
            t.join()
        return [t.error for t in self._checks.values() if t.error]

    def start_episode(self, video_keys: list[str], temp_dir: Path, depth_video_keys: list[str] | None = None) -> None:
        self._temp_dir = Path(temp_dir)
        encode = [k for k in video_keys if k not in self._remux]
        super().start_episode(encode, temp_dir, [k for k in (depth_video_keys or []) if k in encode])
        self._first = {k: None for k in encode}

    def feed_frame(self, video_key: str, image: np.ndarray) -> None:
        thread = self._threads[video_key]
        while True:  # back-pressure: wait for the encoder, never drop
            if not thread.is_alive():
                return super().feed_frame(video_key, image)  # raises with the thread's error
            try:
                frame = np.ascontiguousarray(image).copy()
                self._frame_queues[video_key].put(frame, timeout=1.0)
                self._first[video_key] = frame if video_key in self._first and self._first[video_key] is None else False
                return
            except queue.Full:
                continue

    def finish_episode(self) -> dict[str, tuple[Path, dict | None]]:
        results = super().finish_episode()
        problems = self.verify_copies()
        if problems:  # the writer verifies before saving; this guards any other caller
            raise RemuxError("; ".join(problems))
        for key, (path, stats) in list(results.items()):
            frame = self._first.get(key)
            if stats is None and isinstance(frame, np.ndarray):  # a 1-frame episode: lerobot's thread gives no stats
                results[key] = (path, single_frame_stats(frame))
        self.demuxed = {}
        for key, src in self._remux.items():
            stats = self._checks[key].stats if key in self._checks else None
            if self.copy_in_place:
                results[key] = (Path(src), stats)
                if key in self._checks and self._checks[key].demuxed is not None:
                    self.demuxed[key] = self._checks[key].demuxed
                continue
            d = Path(tempfile.mkdtemp(dir=self._temp_dir))
            dst = d / f"{key}_remux.mp4"
            remux(src, dst)
            results[key] = (dst, stats)
        self._remux, self._checks, self._first = {}, {}, {}
        return results

    def cancel_episode(self) -> None:
        super().cancel_episode()
        for t in self._checks.values():
            t.join()
        self._remux, self._checks = {}, {}


def single_frame_stats(frame: np.ndarray) -> dict[str, np.ndarray]:
    """The image statistics lerobot's encoder thread computes, for an episode of one (H, W, C) frame."""
    img = frame.transpose(2, 0, 1) if frame.ndim == 3 else frame[None]
    small = auto_downsample_height_width(img)
    tracker = RunningQuantileStats()
    tracker.update(small.transpose(1, 2, 0).reshape(-1, small.shape[0]))
    return tracker.get_statistics()


def mark_copied_features(features: dict, keys: list[str]) -> None:
    """Mark these video features (an info.json `features` dict, changed in place) as copied source streams."""
    for key in keys:
        vi = features[key].setdefault("info", {})
        for k in ENCODER_ONLY_INFO:
            vi.pop(k, None)
        vi["rhinovla.stream_copied"] = True


def mark_stream_copied(info_path: Path, keys: list[str]) -> None:
    """Record in info.json that these video features hold copied source streams."""
    info = json.loads(info_path.read_text())
    mark_copied_features(info["features"], keys)
    tmp = info_path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(info, indent=4))
    tmp.replace(info_path)

