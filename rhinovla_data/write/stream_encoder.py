"""lerobot 0.6's streaming video encoder (`StreamingVideoEncoder`, `_CameraEncoderThread`) without
importing lerobot (write/lerobot_format.py says why): a thread per view encodes the frames it is
fed through PyAV with the view's encoder settings (sources/media.py `EncoderSettings`, or lerobot's
own configs: the same fields) and computes lerobot's image statistics of the frames it encoded
(`RunningQuantileStats` over each frame downsampled as lerobot downsamples). Depth frames are
quantized to lerobot's 12-bit codes (`quantize_depth`, lerobot's depth_utils) first.

Differences from lerobot's (no byte of output changes): RGB frames go to PyAV with
`VideoFrame.from_ndarray(..., "rgb24")` (lerobot: through a PIL image into the same rgb24 frame),
and libav's log callback is left as the caller set it (lerobot restores FFmpeg's default after
every file). tests/rhinovla_data/write/test_lerobot_format.py encodes the same frames with both
and compares the decoded frames, the stream parameters and the statistics.
"""

from __future__ import annotations

import contextlib
import logging
import math
import queue
import shutil
import tempfile
import threading
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from rhinovla_data.sources.media import DepthEncoderSettings, EncoderSettings, threaded_codec_options
from rhinovla_data.write.lerobot_format import RunningQuantileStats, auto_downsample_height_width

log = logging.getLogger(__name__)

DEPTH_QMAX = (1 << 12) - 1  # lerobot's 12-bit depth codes
MM_PER_METRE = 1000.0


def quantize_depth(depth: np.ndarray, depth_min: float, depth_max: float, shift: float, use_log: bool) -> np.ndarray:
    """lerobot's quantize_depth (video_backend=None): depth (H, W[, 1]) in mm (integers) or m
    (floats) -> uint16 codes in [0, DEPTH_QMAX], log-spaced by default."""
    if depth.ndim == 3 and depth.shape[0] == 1:
        depth = depth[0]
    elif depth.ndim == 3 and depth.shape[-1] == 1:
        depth = depth[..., 0]
    metres = np.issubdtype(depth.dtype, np.floating)
    d = depth.astype(np.float32, order="K")
    if metres:
        lo, hi, sh = np.float32(depth_min), np.float32(depth_max), np.float32(shift)
    else:
        lo, hi, sh = np.float32(depth_min * MM_PER_METRE), np.float32(depth_max * MM_PER_METRE), np.float32(shift * MM_PER_METRE)
    if use_log:
        if depth_min + shift <= 0:
            raise ValueError(f"depth_min + shift must be positive for logarithmic quantization, got {depth_min} + {shift}")
        log_lo, log_hi = math.log(float(lo + sh)), math.log(float(hi + sh))  # Python floats: the float32 math stays float32
        norm = (np.log(d + sh) - log_lo) / (log_hi - log_lo)
    else:
        norm = (d - lo) / (hi - lo)
    return np.rint(norm * DEPTH_QMAX).clip(0, DEPTH_QMAX).astype(np.uint16, copy=False)


def _depth_frame(codes: np.ndarray, pix_fmt: str):
    """lerobot's: the codes as a 16-bit frame (from_ndarray, then the rows written past the padding)."""
    import av

    frame = av.VideoFrame.from_ndarray(codes, format=pix_fmt)
    plane = frame.planes[0]
    height, width = codes.shape
    dst = np.frombuffer(plane, dtype=np.uint16).reshape(height, plane.line_size // 2)
    dst[:, :width] = codes
    return frame


class _EncoderThread(threading.Thread):
    """lerobot's _CameraEncoderThread: frames from a queue into one mp4, stats to the result queue."""

    def __init__(self, path: Path, fps: int, settings: Any, frames: queue.Queue, results: queue.Queue, stop: threading.Event,
                 encoder_threads: int | None):
        super().__init__(daemon=True)
        self.path, self.fps, self.settings = path, fps, settings
        self.is_depth = hasattr(settings, "depth_min")  # ours or lerobot's DepthEncoderConfig
        self.frames, self.results, self.stop, self.encoder_threads = frames, results, stop, encoder_threads

    def run(self) -> None:
        import av

        container = stream = None
        stats, count = RunningQuantileStats(), 0
        s = self.settings
        try:
            while True:
                try:
                    data = self.frames.get(timeout=1)
                except queue.Empty:
                    if self.stop.is_set():
                        break
                    continue
                if data is None:  # the end of the episode
                    break
                if data.ndim == 3 and data.shape[0] in (1, 3):
                    data = data.transpose(1, 2, 0)  # CHW -> HWC
                if not self.is_depth and data.dtype != np.uint8:
                    data = (data * 255).astype(np.uint8)
                if container is None:
                    height, width = data.shape[:2]
                    self.path.parent.mkdir(parents=True, exist_ok=True)
                    container = av.open(str(self.path), "w")
                    options = threaded_codec_options(s, s.get_codec_options(self.encoder_threads, as_strings=True))
                    stream = container.add_stream(s.vcodec, self.fps, options=options)
                    stream.pix_fmt = s.pix_fmt
                    stream.width, stream.height = width, height
                    stream.time_base = Fraction(1, self.fps)
                if self.is_depth:  # the codes as a gray12le frame whatever the stream's pix_fmt, as lerobot's
                    frame = _depth_frame(quantize_depth(data, s.depth_min, s.depth_max, s.shift, s.use_log), "gray12le")
                else:
                    frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(data), format="rgb24")
                frame.pts, frame.time_base = count, Fraction(1, self.fps)
                for packet in stream.encode(frame):
                    container.mux(packet)
                small = auto_downsample_height_width(data.transpose(2, 0, 1))
                stats.update(small.transpose(1, 2, 0).reshape(-1, small.shape[0]))
                count += 1
            if stream is not None:
                for packet in stream.encode():
                    container.mux(packet)
            if container is not None:
                container.close()
            self.results.put(("ok", stats.get_statistics() if count >= 2 else None))
        except Exception as err:  # noqa: BLE001 - reported to the feeding thread, as lerobot's does
            log.error("encoder thread error: %s", err)
            if container is not None:
                with contextlib.suppress(Exception):
                    container.close()
            self.results.put(("error", str(err)))


class StreamingEncoder:
    """lerobot's StreamingVideoEncoder (what a writer calls: start_episode, feed_frame,
    finish_episode -> {key: (mp4, stats)}, cancel_episode, close)."""

    def __init__(self, fps: int, rgb_encoder: Any = None, depth_encoder: Any = None, queue_maxsize: int = 30, encoder_threads: int | None = None):
        self.fps = fps
        self._rgb_encoder = rgb_encoder or EncoderSettings()
        self._depth_encoder = depth_encoder or DepthEncoderSettings()
        self._encoder_threads = encoder_threads
        self.queue_maxsize = queue_maxsize
        self._frame_queues: dict[str, queue.Queue] = {}
        self._result_queues: dict[str, queue.Queue] = {}
        self._threads: dict[str, _EncoderThread] = {}
        self._stop_events: dict[str, threading.Event] = {}
        self._video_paths: dict[str, Path] = {}
        self._episode_active = False
        self._closed = False

    def start_episode(self, video_keys: list[str], temp_dir: Path, depth_video_keys: list[str] | None = None) -> None:
        if self._episode_active:
            self.cancel_episode()
        depth = set(depth_video_keys or [])
        for key in video_keys:
            frames, results, stop = queue.Queue(maxsize=self.queue_maxsize), queue.Queue(maxsize=1), threading.Event()
            path = Path(tempfile.mkdtemp(dir=temp_dir)) / f"{key.replace('/', '_')}_streaming.mp4"
            settings = self._depth_encoder if key in depth else self._rgb_encoder
            thread = _EncoderThread(path, self.fps, settings, frames, results, stop, self._encoder_threads)
            thread.start()
            self._frame_queues[key], self._result_queues[key], self._threads[key] = frames, results, thread
            self._stop_events[key], self._video_paths[key] = stop, path
        self._episode_active = True

    def feed_frame(self, video_key: str, image: np.ndarray) -> None:
        """Queue a frame (a copy); raises when the view's thread died (its error, if it left one)."""
        if not self._episode_active:
            raise RuntimeError("No active episode. Call start_episode() first.")
        if not self._threads[video_key].is_alive():
            with contextlib.suppress(queue.Empty):
                status, msg = self._result_queues[video_key].get_nowait()
                if status == "error":
                    raise RuntimeError(f"Encoder thread for {video_key} crashed: {msg}")
            raise RuntimeError(f"Encoder thread for {video_key} is not alive")
        self._frame_queues[video_key].put(image.copy())

    def finish_episode(self) -> dict[str, tuple[Path, dict | None]]:
        if not self._episode_active:
            raise RuntimeError("No active episode to finish.")
        results: dict[str, tuple[Path, dict | None]] = {}
        for q in self._frame_queues.values():
            q.put(None)
        for key, thread in self._threads.items():
            thread.join(timeout=120)
            if thread.is_alive():
                log.error("Encoder thread for %s did not finish in time", key)
                self._stop_events[key].set()
                thread.join(timeout=5)
                results[key] = (self._video_paths[key], None)
                continue
            try:
                status, data = self._result_queues[key].get(timeout=5)
            except queue.Empty:
                log.error("No result from encoder thread for %s", key)
                results[key] = (self._video_paths[key], None)
                continue
            if status == "error":
                raise RuntimeError(f"Encoder thread for {key} failed: {data}")
            results[key] = (self._video_paths[key], data)
        self._cleanup()
        self._episode_active = False
        return results

    def cancel_episode(self) -> None:
        if not self._episode_active:
            return
        for stop in self._stop_events.values():
            stop.set()
        for key, thread in self._threads.items():
            thread.join(timeout=5)
            path = self._video_paths.get(key)
            if path is not None and path.exists():
                shutil.rmtree(str(path.parent), ignore_errors=True)
        self._cleanup()
        self._episode_active = False

    def close(self) -> None:
        if not self._closed:
            if self._episode_active:
                self.cancel_episode()
            self._closed = True

    def _cleanup(self) -> None:
        for q in self._frame_queues.values():
            with contextlib.suppress(Exception):
                while not q.empty():
                    q.get_nowait()
        for d in (self._frame_queues, self._result_queues, self._threads, self._stop_events, self._video_paths):
            d.clear()
