"""ROS mechanics: time alignment (nearest / hold, tolerance, drops) and image decoding."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from rhinovla_data.sources import ros
from rhinovla_data.sources.frames import FrameSourceError

MS = 1_000_000


def ms(*values: float) -> np.ndarray:
    return (np.asarray(values, np.float64) * MS).astype(np.int64)


# -- alignment -------------------------------------------------------------------------------


def test_grid_spans_latest_first_to_earliest_last_message():
    grid = ros.time_grid({"/a": ms(0, 100, 1000), "/b": ms(50, 500, 910)}, fps=10)
    assert grid.tolist() == ms(50, 150, 250, 350, 450, 550, 650, 750, 850).tolist()
    assert ros.time_grid({"/a": ms(0, 100), "/b": ms(200, 300)}, fps=10).size == 0  # no overlap
    assert ros.time_grid({"/a": ms(0, 100), "/b": np.zeros(0, np.int64)}, fps=10).size == 0


def test_nearest_picks_the_closest_message_and_hold_the_last_one_before():
    stamps = ms(0, 40, 100)
    grid = ms(0, 30, 60, 100)
    idx, ok = ros.match(stamps, grid, "nearest", 50 * MS)
    assert idx.tolist() == [0, 1, 1, 2] and ok.all()
    idx, ok = ros.match(stamps, grid, "hold", 50 * MS)
    assert idx.tolist() == [0, 0, 1, 2] and ok.all()
    # ties go to the earlier message; stamps need not be sorted (indices refer to the input order)
    idx, _ = ros.match(ms(20, 0), ms(10), "nearest", 50 * MS)
    assert idx.tolist() == [1]


def test_tolerance_rejects_far_messages_per_policy():
    stamps = ms(0, 100)
    grid = ms(30, 70)
    _, ok_nearest = ros.match(stamps, grid, "nearest", 30 * MS)
    _, ok_hold = ros.match(stamps, grid, "hold", 30 * MS)
    assert ok_nearest.tolist() == [True, True]  # 30 ms to the message before, 30 ms to the one after
    assert ok_hold.tolist() == [True, False]  # hold only looks back: 70 ms since the last message
    idx, ok = ros.match(ms(50), ms(10), "hold", 100 * MS)  # nothing at or before the grid time
    assert idx.tolist() == [-1] and not ok.any()


def test_align_drops_frames_a_required_topic_misses_and_masks_optional_ones():
    stamps = {
        "/joints": ms(*range(0, 1001, 10)),  # 100 Hz
        "/camera": ms(0, 100, 200, 300, 700, 800, 900, 1000),  # 10 Hz with a gap between 300 and 700 ms
        "/gripper": ms(0, 500, 1000, 1500),  # optional, 2 Hz
    }
    al = ros.align(stamps, fps=10, policy="nearest", tolerance_ns=40 * MS, required=["/joints", "/camera"])
    assert al.n_grid == 11
    # 400, 500 and 600 ms have no camera message within 40 ms
    assert al.grid_ns.tolist() == ms(0, 100, 200, 300, 700, 800, 900, 1000).tolist()
    assert al.dropped == 3 and al.dropped_by == {"/joints": 0, "/camera": 3}
    assert al.valid["/joints"].all() and al.valid["/camera"].all()
    assert al.valid["/gripper"].tolist() == [True, False, False, False, False, False, False, True]
    values = np.array([[0.0], [0.5], [1.0], [1.5]])
    got = ros.sample(values, al.index["/gripper"], al.valid["/gripper"])
    assert got.shape == (8, 1) and got[0, 0] == 0.0 and got[-1, 0] == 1.0 and np.isnan(got[1:-1]).all()
    assert "kept 8 of 11 grid frames, dropped 3 (outside tolerance: /camera: 3)" in al.describe()


def test_hold_versus_nearest_on_the_same_streams():
    stamps = {"/a": ms(0, 100, 200), "/b": ms(0, 90, 200)}  # grid at 20 fps: 0, 50, 100, 150, 200 ms
    nearest = ros.align(stamps, 20, "nearest", 50 * MS, ["/a", "/b"])
    hold = ros.align(stamps, 20, "hold", 50 * MS, ["/a", "/b"])
    assert nearest.n_frames == 5 and nearest.dropped == 0
    assert nearest.index["/a"].tolist() == [0, 0, 1, 1, 2]  # 50 and 150 ms are ties: the earlier message
    assert nearest.index["/b"].tolist() == [0, 1, 1, 2, 2]  # 50 ms is 40 ms from 90; 150 ms is 50 ms from 200
    # hold looks back only: at 150 ms /b's last message (90 ms) is 60 ms old, beyond tolerance
    assert hold.grid_ns.tolist() == ms(0, 50, 100, 200).tolist()
    assert hold.dropped == 1 and hold.dropped_by == {"/a": 0, "/b": 1}
    assert hold.index["/a"].tolist() == [0, 0, 1, 2] and hold.index["/b"].tolist() == [0, 0, 1, 2]
    strict = ros.align(stamps, 20, "nearest", 20 * MS, ["/a", "/b"])
    assert strict.grid_ns.tolist() == ms(0, 100, 200).tolist() and strict.dropped_by == {"/a": 2, "/b": 2}


def _align_on_the_whole_grid(stamps, fps, policy, tol, required):
    """The definition: match every topic on every grid frame of the span, keep where all required match."""
    grid = ros.time_grid({t: stamps[t] for t in required}, fps)
    ok = {t: ros.match(stamps[t], grid, policy, tol)[1] for t in required}
    keep = np.logical_and.reduce([ok[t] for t in required]) if required else np.ones(grid.shape, bool)
    return grid[keep], grid.shape[0], {t: int((~v).sum()) for t, v in ok.items()}


@pytest.mark.parametrize("policy", ["nearest", "hold"])
@pytest.mark.parametrize("seed", range(6))
def test_alignment_built_from_messages_equals_the_whole_grid(policy, seed):
    rng = np.random.default_rng(seed)
    def topic(hz, n):  # jittered stamps with random gaps
        t = np.cumsum(rng.exponential(1e9 / hz, n)) + rng.integers(0, 5e8)
        return np.sort(t[rng.random(n) > 0.1]).astype(np.int64)
    stamps = {"/a": topic(100, 400), "/b": topic(15, 80), "/c": topic(5, 20)}
    for fps, tol in ((30, 20 * MS), (10, 60 * MS), (15, 0)):
        al = ros.align(stamps, fps, policy, tol, ["/a", "/b"])
        grid, n, dropped = _align_on_the_whole_grid(stamps, fps, policy, tol, ["/a", "/b"])
        assert al.n_grid == n and al.grid_ns.tolist() == grid.tolist() and al.dropped_by == dropped
        assert al.valid["/a"].all() and al.valid["/b"].all()


def test_a_clock_jump_does_not_grow_the_grid():
    """Issue 17 item 8: a 20-day jump in a bag made a 3.2 GB grid; memory now follows the messages."""
    import tracemalloc

    jump = 20 * 24 * 3600 * 1_000_000_000
    before, after = ms(*range(0, 10_000, 10)), ms(*range(0, 10_000, 10)) + jump
    stamps = {"/joints": np.concatenate([before, after]), "/camera": np.concatenate([before[::3], after[::3]])}
    tracemalloc.start()
    try:
        al = ros.align(stamps, 30, "nearest", 20 * MS, ["/joints", "/camera"])
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 20 << 20, f"{peak / 2**20:.0f} MiB"
    assert al.n_grid == 20 * 24 * 3600 * 30 + 300  # the span is still reported as it is
    assert 590 <= al.n_frames <= 602  # only the frames near messages survive: 10 s on each side of the jump
    assert al.dropped_by["/camera"] == al.n_grid - al.n_frames


@pytest.mark.parametrize("seed", range(5))
def test_gaps_are_the_silences_longer_than_the_limit_and_segments_lie_between_them(seed):
    """find_gaps / between_gaps against a brute-force reading of generated streams."""
    rng = np.random.default_rng(seed)
    stamps = {}
    for t in ("/a", "/b", "/c")[: int(rng.integers(1, 4))]:
        s = np.cumsum(rng.uniform(5, 60, 200)) * MS  # 5-60 ms apart
        holes = rng.choice(200, int(rng.integers(0, 4)), replace=False)
        for h in holes:
            s[h:] += int(rng.uniform(0.2, 2.0) * 1e9)  # a silence after message h - 1
        stamps[t] = s.astype(np.int64)
    limit = 500 * MS
    gaps = ros.find_gaps(stamps, limit)
    lo = max(int(s[0]) for s in stamps.values())
    hi = min(int(s[-1]) for s in stamps.values())
    want = sorted((t, int(a), int(b)) for t, s in stamps.items() for a, b in zip(s[:-1], s[1:]) if b - a > limit and b > lo and a < hi)
    assert sorted((g.topic, g.start_ns, g.end_ns) for g in gaps) == want
    pieces = ros.between_gaps(gaps, lo, hi)
    for a, b in pieces:  # no piece overlaps a silence, and each stream's steps inside it are short
        assert a <= b and not any(g.start_ns < b and g.end_ns > a for g in gaps)
        for s in stamps.values():
            inside = s[(s >= a) & (s <= b)]
            assert (np.diff(inside) <= limit).all()
    assert len(pieces) <= len(gaps) + 1 and (gaps or pieces == [(lo, hi)])


def test_backward_jumps_are_found_in_recording_order():
    assert ros.backward_jump(ms(0, 10, 20, 15, 30), 100 * MS) is None  # 5 ms of reordering is jitter
    assert ros.backward_jump(ms(0, 10, 20, 1000, 30, 40), 100 * MS) == (4, 1000 * MS, 30 * MS)
    assert ros.backward_jump(ms(5), 0) is None


def test_a_window_sets_the_grid_range_and_no_required_topic_keeps_any_frame():
    stamps = {"/a": ms(0, 100, 200, 300, 5000, 5100, 5200), "/b": ms(0, 50, 100, 150, 200, 250, 300, 5000, 5100, 5200)}
    al = ros.align(stamps, 10, "nearest", 20 * MS, ["/a"], window=(4000 * MS, 6000 * MS))
    assert al.grid_ns.tolist() == ms(5000, 5100, 5200).tolist()
    opt = ros.align(stamps, 10, "nearest", 20 * MS, [], span=["/a", "/b"], window=(0, 400 * MS))
    assert opt.grid_ns.tolist() == ms(0, 100, 200, 300).tolist() and opt.dropped_by == {}
    with pytest.raises(ros.GridTooLong, match="lie within the tolerance of a message of /a"):
        ros.align({"/a": ms(0, 10**8)}, 30, "nearest", 10**8 * MS, ["/a"])  # 3e6 frames within tolerance


def test_unknown_policy_is_rejected():
    with pytest.raises(ValueError, match="align policy 'linear'; known: nearest, hold"):
        ros.match(ms(0), ms(0), "linear", 0)


# -- images ------------------------------------------------------------------------------------


def test_raw_colour_encodings_decode_to_rgb():
    rgb = np.zeros((2, 3, 3), np.uint8)
    rgb[..., 0], rgb[..., 1], rgb[..., 2] = 10, 20, 30
    assert (ros.decode_image("rgb8", 2, 3, 9, rgb.tobytes(), False, "rgb", "t") == rgb).all()
    assert (ros.decode_image("bgr8", 2, 3, 9, rgb[..., ::-1].tobytes(), False, "rgb", "t") == rgb).all()
    rgba = np.concatenate([rgb, np.full((2, 3, 1), 255, np.uint8)], axis=2)
    assert (ros.decode_image("rgba8", 2, 3, 12, rgba.tobytes(), False, "rgb", "t") == rgb).all()
    mono = ros.decode_image("mono8", 2, 3, 3, np.full(6, 77, np.uint8), False, "rgb", "t")
    assert mono.shape == (2, 3, 3) and (mono == 77).all()
    # rows padded to 16 bytes (step > width * 3)
    padded = np.zeros((2, 16), np.uint8)
    padded[:, :9] = rgb.reshape(2, 9)
    assert (ros.decode_image("rgb8", 2, 3, 16, padded.tobytes()[:-7], False, "rgb", "t") == rgb).all()


def test_depth_encodings_decode_to_uint16_millimetres():
    mm = np.array([[0, 500], [1234, 65535]], np.uint16)
    out = ros.decode_image("16UC1", 2, 2, 4, mm.astype("<u2").tobytes(), False, "depth", "t")
    assert out.shape == (2, 2, 1) and out.dtype == np.uint16 and (out[..., 0] == mm).all()
    big = ros.decode_image("16UC1", 2, 2, 4, mm.astype(">u2").tobytes(), True, "depth", "t")
    assert (big[..., 0] == mm).all()
    metres = np.array([[0.5, np.nan], [-1.0, 70.0]], "<f4")  # NaN, negative and > 65.535 m -> 0 (no reading)
    out = ros.decode_image("32FC1", 2, 2, 8, metres.tobytes(), False, "depth", "t")
    assert out[..., 0].tolist() == [[500, 0], [0, 0]]


def test_bad_raw_images_name_the_problem():
    with pytest.raises(FrameSourceError, match=r"bag x topic /cam: image data truncated: 480x640 rgb8 with step 1920 needs 921600 bytes, message has 30"):
        ros.decode_image("rgb8", 480, 640, 1920, bytes(30), False, "rgb", "bag x topic /cam")
    with pytest.raises(FrameSourceError, match=r"unsupported image encoding 'yuv422'"):
        ros.decode_image("yuv422", 2, 2, 4, bytes(8), False, "rgb", "t")
    with pytest.raises(FrameSourceError, match="a depth image .* cannot fill an rgb view"):
        ros.decode_image("16UC1", 1, 1, 2, bytes(2), False, "rgb", "t")
    with pytest.raises(FrameSourceError, match="an 8-bit colour image cannot fill a depth view"):
        ros.decode_image("rgb8", 1, 1, 3, bytes(3), False, "depth", "t")


def test_compressed_images_decode_jpeg_png_and_compressed_depth():
    bgr = np.broadcast_to(np.array([30, 90, 200], np.uint8), (8, 8, 3)).copy()
    ok, jpg = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 100])
    out = ros.decode_compressed("jpeg", jpg.reshape(-1), "rgb", "t")
    assert out.shape == (8, 8, 3) and np.abs(out.astype(int) - [200, 90, 30]).max() <= 2
    depth = np.arange(16, dtype=np.uint16).reshape(4, 4) * 1000
    ok, png = cv2.imencode(".png", depth)
    out = ros.decode_compressed("png", png.tobytes(), "depth", "t")
    assert out.shape == (4, 4, 1) and (out[..., 0] == depth).all()
    header = np.array([0], "<i4").tobytes() + np.array([0.0, 0.0], "<f4").tobytes()
    out = ros.decode_compressed("16UC1; compressedDepth png", header + png.tobytes(), "depth", "t")
    assert (out[..., 0] == depth).all()
    with pytest.raises(FrameSourceError, match=r"t: compressed image \('jpeg', 10 bytes\) fails to decode"):
        ros.decode_compressed("jpeg", jpg.reshape(-1)[:10], "rgb", "t")


def test_message_frames_repeat_messages_and_refuse_a_size_change():
    imgs = [np.full((2, 2, 3), v, np.uint8) for v in (1, 2)] + [np.zeros((3, 2, 3), np.uint8)]
    decoded = []

    def decode(i):
        decoded.append(i)
        return imgs[i]

    src = ros.MessageFrames("bag:/cam", [0, 1, 2], np.array([0, 0, 1, 1]), decode)
    p = src.probe()
    assert (p.n_frames, p.height, p.width, p.channels, p.dtype) == (4, 2, 2, 3, "uint8")
    assert [int(f[0, 0, 0]) for f in src.frames()] == [1, 1, 2, 2]
    assert decoded.count(1) == 1  # a repeated message is decoded once
    bad = ros.MessageFrames("bag:/cam", [0, 2], np.array([0, 1]), decode)
    with pytest.raises(FrameSourceError, match=r"bag:/cam: frame 1 is \(3, 2, 3\) uint8, earlier frames are \(2, 2, 3\) uint8"):
        list(bad.frames())
