"""Depth views: PNGs decoded in parallel, encoded lossless on lerobot's 12-bit codes, read back by lerobot.

The error a depth view carries is lerobot's log quantization alone (x265 is lossless on the codes,
whatever its preset): at most half a quantum, (z + shift) * ln((max + shift) / (min + shift)) / 4095 / 2,
i.e. 0.58 mm at 10 mm to 2.22 mm at 10 m, plus lerobot's rounding to whole mm (issue 14 item 2).
"""

from __future__ import annotations

import math
import threading

import cv2
import numpy as np
import pytest

from rhinovla_data.sources import frames as frames_mod
from rhinovla_data.sources.frames import FrameSourceError, PngSequence, decoded_ahead
from rhinovla_data.sources.media import depth_encoder, quiet_media_logs
from rhinovla_data.write.encoding import ConversionEncoder

KEY = "observation.images.head_depth"
FPS = 30


def _depth(i: int, h: int = 48, w: int = 64) -> np.ndarray:
    """A receding plane with a box, noise and holes; values across the whole 10 mm - 10 m range and beyond."""
    rng = np.random.default_rng(i)
    yy, xx = np.mgrid[0:h, 0:w]
    z = 400.0 + 150.0 * xx + 20.0 * yy + rng.normal(0, 3, (h, w))  # 400 mm .. ~10.9 m
    z[10:20, 10 + i : 22 + i] = 12.0 + i  # a near box, at the bottom of the range
    z[rng.random((h, w)) < 0.05] = 0  # no reading
    return np.clip(np.rint(z), 0, 65535).astype(np.uint16)


@pytest.fixture()
def pngs(tmp_path):
    n = 12
    for i in range(n):
        cv2.imwrite(str(tmp_path / f"head_depth_{i:06d}.png"), _depth(i))
    return PngSequence(str(tmp_path), "head_depth_{frame:06d}.png", n)


def test_parallel_png_decode_is_the_sequential_decode(pngs, monkeypatch):
    seq = [pngs._read(i) for i in range(pngs.n)]
    monkeypatch.setattr(frames_mod, "DECODE_THREADS", 3)
    par = list(pngs.frames())
    assert len(par) == pngs.n and all(a.dtype == np.uint16 and np.array_equal(a, b) for a, b in zip(par, seq, strict=True))


def test_decoded_ahead_keeps_order_errors_in_place_and_cancels_on_early_stop():
    started = []
    lock = threading.Lock()

    def read(i: int) -> int:
        with lock:
            started.append(i)
        if i == 5:
            raise FrameSourceError(f"frame {i}: fails to decode")
        return i * 10

    got = []
    with pytest.raises(FrameSourceError, match="frame 5"):
        for v in decoded_ahead(read, range(100), threads=2, ahead=3):
            got.append(v)
    assert got == [0, 10, 20, 30, 40]  # everything before the bad frame, in order
    assert max(started) < 5 + 3 + 1  # never more than `ahead` frames read beyond the consumer
    it = decoded_ahead(lambda i: i, range(1000), threads=2, ahead=4)
    assert [next(it) for _ in range(3)] == [0, 1, 2]
    it.close()  # a cut: the rest is never read
    assert list(decoded_ahead(lambda i: i, range(4), threads=1)) == [0, 1, 2, 3]


def test_depth_view_reads_back_through_lerobot_within_half_a_quantum(pngs, tmp_path):
    from lerobot.datasets.depth_utils import dequantize_depth, quantize_depth
    from lerobot.datasets.video_utils import decode_video_frames

    quiet_media_logs()
    cfg = depth_encoder()
    enc = ConversionEncoder(FPS, depth_encoder=cfg)
    enc.remux_next({}, None)
    enc.start_episode([KEY], tmp_path, [KEY])
    for img in pngs.frames():
        enc.feed_frame(KEY, img)
    path, stats = enc.finish_episode()[KEY]
    assert stats is not None and stats["count"][0] > 0

    codes = decode_video_frames(path, [i / FPS for i in range(pngs.n)], 1e-4, backend="pyav", is_depth=True).numpy()[:, 0]
    assert codes.shape == (pngs.n, 48, 64)
    q = dict(depth_min=cfg.depth_min, depth_max=cfg.depth_max, shift=cfg.shift, use_log=cfg.use_log)
    span = math.log((cfg.depth_max + cfg.shift) / (cfg.depth_min + cfg.shift))
    lo, hi = cfg.depth_min * 1000, cfg.depth_max * 1000
    worst = 0.0
    for i in range(pngs.n):
        src = _depth(i)
        assert np.array_equal(codes[i], quantize_depth(src, video_backend=None, **q))  # lossless on the 12-bit codes
        mm = np.asarray(dequantize_depth(codes[i], output_unit="mm", **q), dtype=np.float64).reshape(src.shape)
        inside = (src >= lo) & (src <= hi)
        bound = (src[inside] + cfg.shift * 1000) * span / 4095 / 2 + 0.5  # half a quantum + the rounding to mm
        err = np.abs(mm[inside] - src[inside])
        assert (err <= bound + 1e-6).all(), float((err - bound).max())
        worst = max(worst, float(err.max()))
        assert (mm[src == 0] == lo).all()  # no reading comes back as depth_min (lerobot clips)
        assert (mm[src > hi] == hi).all()  # beyond the range: depth_max
    assert 0 < worst <= (hi + cfg.shift * 1000) * span / 4095 / 2 + 0.5  # <= 2.72 mm anywhere in range


@pytest.mark.parametrize("share", [1, 2])
def test_a_workers_x265_pool_is_its_share_of_the_cores_and_the_codes_do_not_change(pngs, tmp_path, monkeypatch, share):
    """A worker's depth encoder runs x265's pool at the worker's share of the cores (`pools=N`, which
    lerobot's `threads` does not reach), unrecorded in info.json's encoder settings; the decoded codes
    are those of the encode without a share (lossless)."""
    import av

    from rhinovla_data.sources import media

    quiet_media_logs()
    cfg = depth_encoder()
    recorded = dict(cfg.extra_options)
    opts = cfg.get_codec_options(None, as_strings=True)
    assert media.threaded_codec_options(cfg, opts) == opts  # no share: lerobot's options as they are
    codes = {}
    for run, cores in (("all", None), ("share", share)):
        media.set_core_share(cores)
        try:
            if cores is not None:
                assert media.threaded_codec_options(cfg, opts)["x265-params"] == f"{opts['x265-params']}:pools={share}"
                assert media.threaded_codec_options(media.rgb_encoder(), {"g": "2"}) == {"g": "2"}  # x265 only
            (tmp_path / run).mkdir()
            enc = ConversionEncoder(FPS, depth_encoder=cfg)
            enc.remux_next({}, None)
            enc.start_episode([KEY], tmp_path / run, [KEY])
            for img in pngs.frames():
                enc.feed_frame(KEY, img)
            path, _ = enc.finish_episode()[KEY]
        finally:
            media.set_core_share(None)
        with av.open(str(path)) as c:
            codes[run] = np.stack([f.to_ndarray() for f in c.decode(c.streams.video[0])])
    assert cfg.extra_options == recorded  # what info.json records
    assert codes["all"].shape[0] == pngs.n and np.array_equal(codes["share"], codes["all"])
