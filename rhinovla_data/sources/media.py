"""Process-wide settings for the native media libraries (FFmpeg via PyAV, SVT-AV1, x265).

The encoders print configuration banners to stderr on every file; a converter writing
thousands of episodes must not. Errors still come through (as exceptions). The encoder settings of
the views a conversion encodes (lerobot's VideoEncoderConfig fields, `EncoderSettings`) live here too.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
import logging
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any, ClassVar

_verbose = False
_core_share: int | None = None  # the cores this process's media work may use (set in a worker), None: all


def set_core_share(cores: int | None) -> None:
    """This process's share of the machine: a worker of a W-worker run gets cores / W (workers.py).
    Encoders and decoders that size their threads by the machine's cores (x265's pool, the copy
    checks) then use the share, so W workers side by side do not each start a thread per core."""
    global _core_share
    _core_share = None if cores is None else max(1, int(cores))


@contextlib.contextmanager
def core_share_of(cores: int | None) -> Iterator[None]:
    """`set_core_share(cores)` for the block, the share before it restored after."""
    global _core_share
    before = _core_share
    set_core_share(cores)
    try:
        yield
    finally:
        _core_share = before


def core_share() -> int:
    """The cores this process's media work may use: its share, else every core."""
    return _core_share or max(1, os.cpu_count() or 1)


def threaded_codec_options(settings: EncoderSettings, options: dict[str, str]) -> dict[str, str]:
    """The codec options of an encode in this process: x265's thread pool held to the process's share
    when it has one (`pools=N`; lerobot's `threads` does not reach x265). Never recorded in info.json:
    a thread count changes the bitstream, not the decoded codes (x265 lossless)."""
    if _core_share is None or settings.vcodec not in ("hevc", "libx265"):
        return options
    params = options.get("x265-params", "")
    return {**options, "x265-params": f"{params}:pools={_core_share}" if params else f"pools={_core_share}"}


def quiet_media_logs(verbose: bool | None = None) -> None:
    """Keep libav/SVT-AV1 chatter off stderr (errors reach us as exceptions); `verbose` lets libav talk.

    Both PyAV's callback and libav's own level are set: lerobot restores FFmpeg's default
    callback after its encodes (its writer and reader), which then prints everything at or below
    libav's level.
    """
    import av

    global _verbose
    if verbose is not None:
        _verbose = verbose
    os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1: errors only
    av.logging.set_level(av.logging.INFO if _verbose else av.logging.ERROR)
    av.logging.set_libav_level(av.logging.INFO if _verbose else av.logging.FATAL)
    # PyAV hands libav's errors to the "libav" logger as well as to the exception it raises (with
    # "last error log"): the exception is the report (a quarantined episode names the file and error)
    logging.getLogger("libav").setLevel(logging.INFO if _verbose else logging.CRITICAL)
    # lerobot logs torchcodec's 100-line loader traceback as a warning when it probes a backend
    # itself; our code always names the backend (video_backend()), so the probe says nothing new.
    logging.getLogger("lerobot.utils.import_utils").setLevel(logging.DEBUG if _verbose else logging.ERROR)


DEPTH_PRESET = "ultrafast"  # x265 preset of depth views (lossless: the decoded codes do not depend on it)
# x265 search limits of depth views: 16x16 coding units only (ctu=16, min-cu-size=16), full-RD mode
# decisions off (rd=1), one reference frame and one merge candidate. Lossless, so the decoded codes are
# the same; on 480x640 depth ~1.6-1.8x fewer CPU-seconds per frame than ultrafast's 64..8 CU search,
# for ~2% larger files (bench/results/depth.md).
DEPTH_X265_PARAMS = "lossless=1:log-level=error:bframes=0:ctu=16:min-cu-size=16:rd=1:ref=1:max-merge=1"


@dataclass
class EncoderSettings:
    """lerobot 0.6's VideoEncoderConfig (RGBEncoderConfig defaults), without importing lerobot: the same
    fields in the same order (meta/info.json records them as `video.<field>`) and the same
    `get_codec_options`; `to_lerobot()` gives lerobot's own (its writer takes only that).
    tests/rhinovla_data/write/test_lerobot_format.py compares both."""

    vcodec: str = "libsvtav1"
    pix_fmt: str = "yuv420p"
    g: int | None = 2
    crf: int | float | None = 30
    preset: int | str | None = None
    fast_decode: int = 0
    video_backend: str = "pyav"
    extra_options: dict[str, Any] = field(default_factory=dict)

    is_depth: ClassVar[bool] = False

    def __post_init__(self) -> None:
        self.vcodec = {"av1": "libsvtav1"}.get(self.vcodec, self.vcodec)
        if self.preset is None and self.vcodec == "libsvtav1":
            self.preset = 12  # lerobot's LIBSVTAV1_DEFAULT_PRESET

    def get_codec_options(self, encoder_threads: int | None = None, as_strings: bool = False) -> dict[str, Any]:
        """The codec's options (lerobot's translation of the fields; extra_options never override them)."""
        opts: dict[str, Any] = {}

        def put(key: str, value: Any) -> None:
            if value is not None:
                opts[key] = str(value) if as_strings else value

        put("g", self.g)
        if self.vcodec == "libsvtav1":
            put("crf", self.crf)
            put("preset", self.preset)
            parts = [f"fast-decode={max(0, min(2, self.fast_decode))}"] if self.fast_decode is not None else []
            if encoder_threads is not None:
                parts.append(f"lp={encoder_threads}")
            if parts:
                put("svtav1-params", ":".join(parts))
        elif self.vcodec in ("h264", "hevc"):
            put("crf", self.crf)
            put("preset", self.preset)
            if self.fast_decode:
                put("tune", "fastdecode")
            put("threads", encoder_threads)
        elif self.vcodec == "libaom-av1":
            put("crf", self.crf)
            put("preset", self.preset)
            if encoder_threads is not None:
                put("threads", encoder_threads)
                put("row-mt", 1)
        else:
            raise ValueError(f"codec {self.vcodec}: only libsvtav1, h264, hevc and libaom-av1 are written here")
        for k, v in self.extra_options.items():
            if k not in opts:
                put(k, v)
        return opts

    def to_lerobot(self):
        from lerobot.configs.video import RGBEncoderConfig

        return RGBEncoderConfig(**dataclasses.asdict(self))


@dataclass
class DepthEncoderSettings(EncoderSettings):
    """lerobot's DepthEncoderConfig: 12-bit HEVC and the depth quantizer's parameters (metres)."""

    vcodec: str = "hevc"
    pix_fmt: str = "gray12le"
    extra_options: dict[str, Any] = field(default_factory=lambda: {"x265-params": "lossless=1"})
    depth_min: float = 0.01
    depth_max: float = 10.0
    shift: float = 3.5
    use_log: bool = True

    is_depth: ClassVar[bool] = True

    def to_lerobot(self):
        from lerobot.configs.video import DepthEncoderConfig

        return DepthEncoderConfig(**dataclasses.asdict(self))


def depth_encoder() -> DepthEncoderSettings:
    """lerobot's lossless 12-bit HEVC depth encoder, with x265's banner silenced.

    No B-frames: episodes are concatenated into shared mp4s, and a stream whose decode order
    runs ahead of its display order (dts < pts) cannot follow an episode shorter than that
    delay (a 1- or 2-frame episode) without non-increasing timestamps (issue 17 item 3).

    Preset ultrafast and DEPTH_X265_PARAMS: lossless means every preset and search limit decodes to
    the same 12-bit codes, so a wider search only buys a few % smaller files for several times the
    encoder time, and x265 is almost all of a depth conversion (bench/depth.py; issue 14 item 2).
    """
    return DepthEncoderSettings(preset=DEPTH_PRESET, extra_options={"x265-params": DEPTH_X265_PARAMS})


def rgb_encoder() -> EncoderSettings:
    """lerobot's rgb_encoder_defaults(): SVT-AV1 preset 12, crf 30, GOP 2, yuv420p."""
    return EncoderSettings()


def video_backend() -> str:
    """The decoder lerobot should use: torchcodec when its FFmpeg libraries load, else PyAV.

    Chosen here, silently, because lerobot's own probe logs a full traceback when the system
    FFmpeg shared libraries that torchcodec needs are absent (the common case on CPU boxes).
    """
    try:
        importlib.import_module("torchcodec.decoders")
        return "torchcodec"
    except (ImportError, OSError, RuntimeError):
        logging.getLogger(__name__).debug("torchcodec unavailable, decoding with PyAV")
        return "pyav"
