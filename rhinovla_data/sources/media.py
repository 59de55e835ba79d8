"""Process-wide settings for the native media libraries (FFmpeg via PyAV, SVT-AV1, x265).

The encoders print configuration banners to stderr on every file; a converter writing
thousands of episodes must not. Errors still come through.
"""

from __future__ import annotations

import importlib
import logging
import os

_verbose = False


def quiet_media_logs(verbose: bool | None = None) -> None:
    """Keep libav/SVT-AV1 chatter off stderr (errors reach us as exceptions); `verbose` lets libav talk.

    Both PyAV's callback and libav's own level are set: lerobot restores FFmpeg's default
    callback after its encodes, which then prints everything at or below libav's level.
    """
    import av

    global _verbose
    if verbose is not None:
        _verbose = verbose
    os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1: errors only
    av.logging.set_level(av.logging.INFO if _verbose else av.logging.ERROR)
    av.logging.set_libav_level(av.logging.INFO if _verbose else av.logging.FATAL)
    # lerobot logs torchcodec's 100-line loader traceback as a warning when it probes a backend
    # itself; our code always names the backend (video_backend()), so the probe says nothing new.
    logging.getLogger("lerobot.utils.import_utils").setLevel(logging.DEBUG if _verbose else logging.ERROR)


DEPTH_PRESET = "ultrafast"  # x265 preset of depth views (lossless: the decoded codes do not depend on it)
# x265 search limits of depth views: 16x16 coding units only (ctu=16, min-cu-size=16), full-RD mode
# decisions off (rd=1), one reference frame and one merge candidate. Lossless, so the decoded codes are
# the same; on 480x640 depth ~1.6-1.8x fewer CPU-seconds per frame than ultrafast's 64..8 CU search,
# for ~2% larger files (bench/results/depth.md).
DEPTH_X265_PARAMS = "lossless=1:log-level=error:bframes=0:ctu=16:min-cu-size=16:rd=1:ref=1:max-merge=1"


def depth_encoder():
    """lerobot's lossless 12-bit HEVC depth encoder, with x265's banner silenced.

    No B-frames: episodes are concatenated into shared mp4s, and a stream whose decode order
    runs ahead of its display order (dts < pts) cannot follow an episode shorter than that
    delay (a 1- or 2-frame episode) without non-increasing timestamps (issue 17 item 3).

    Preset ultrafast and DEPTH_X265_PARAMS: lossless means every preset and search limit decodes to
    the same 12-bit codes, so a wider search only buys a few % smaller files for several times the
    encoder time, and x265 is almost all of a depth conversion (bench/depth.py; issue 14 item 2).
    """
    from lerobot.configs.video import DepthEncoderConfig

    return DepthEncoderConfig(preset=DEPTH_PRESET, extra_options={"x265-params": DEPTH_X265_PARAMS})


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
