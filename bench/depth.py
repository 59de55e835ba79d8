"""Depth views at speed: 16-bit depth PNG sequence -> lerobot's 12-bit HEVC depth mp4 (issues 14 and 27).

    uv run python bench/depth.py                       # 200 frames 480x640, writes bench/results/depth.md
    uv run python bench/depth.py --frames 1990 --out /tmp/depth.md

Methods, on the same generated PNG frames, in the same run:
  floor     PNG decode alone (cv2.imread IMREAD_UNCHANGED), 1 thread and DECODE_THREADS threads
  before    the path as it was: frames decoded one by one (a plain loop over PngSequence._read),
            fed to ConversionEncoder with lerobot's depth encoder at x265's default preset (medium)
  ultrafast the previous release: PngSequence.frames() (files decoded DECODE_THREADS at a time,
            ahead of the encoder) fed to ConversionEncoder at preset ultrafast, x265's own CU search
  after     the same with rhinovla_data.sources.media.depth_encoder() (ultrafast + DEPTH_X265_PARAMS:
            16x16 coding units only, rd=1, one reference, one merge candidate)
  encoder   the `after` encoder alone, fed frames already in memory: the encoder's own ceiling
Target (issue 27): `after` >= 0.8x `encoder` in frames/s, in the same run (lossless 12-bit HEVC stays:
lerobot's DepthEncoderConfig default). Each encoded mp4 is decoded back through lerobot's reader (decode_video_frames, is_depth=True)
and dequantized with lerobot's dequantize_depth: the table states the max error in mm over the
pixels inside lerobot's quantization range [depth_min, depth_max], and what a 0 (no reading)
pixel comes back as. Every encoder is lossless on the 12-bit codes (max code error 0), so the
error is lerobot's log quantization alone.

The frames are synthetic (no real AgiBot depth is available to this bench): a head camera over
a table (wall, receding table plane, moving boxes), noise growing with z^2, blurred to be
spatially correlated, holes along depth edges and in blobs (~2%), rounded to mm.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import shutil
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np

from rhinovla_data.sources.frames import DECODE_THREADS, PngSequence
from rhinovla_data.sources.media import depth_encoder, quiet_media_logs

KEY = "observation.images.head_depth"
FPS = 30


def scene(i: int, height: int = 480, width: int = 640) -> np.ndarray:
    """Frame i of the synthetic head-camera depth sequence (uint16 mm, 0 = no reading)."""
    rng = np.random.default_rng(1000 + i)
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    sy, sx = height / 480, width / 640
    z = np.full((height, width), 2600.0, np.float32) + 0.4 * xx / sx  # back wall
    table = yy > 180 * sy
    z[table] = 700 + (height - yy[table]) / sy * 2.2  # table plane receding
    for k, (cx, cy, r) in enumerate(((200 + 1.5 * i % 300, 300, 60), (420, 260 + 0.7 * i % 80, 45), (330, 380, 35))):
        m = (np.abs(xx - cx * sx) < r * sx) & (np.abs(yy - cy * sy) < r * 0.8 * sy)
        z[m] = np.minimum(z[m], 550 + 60 * k + 0.3 * (yy[m] - cy * sy))  # boxes on the table
    noise = cv2.GaussianBlur(rng.normal(0, 1, (height, width)).astype(np.float32), (0, 0), 1.2) * 2.0
    z = z + noise * (z / 1000.0) ** 2 * 1.5  # stereo-like error, ~z^2
    edges = cv2.Canny(cv2.convertScaleAbs(z, alpha=0.1), 20, 60)
    holes = cv2.dilate(edges, np.ones((3, 3), np.uint8)) > 0
    holes |= cv2.GaussianBlur(rng.random((height, width)).astype(np.float32), (0, 0), 4) > 0.56
    z[holes] = 0
    return np.clip(np.rint(z), 0, 65535).astype(np.uint16)


def write_pngs(d: Path, n: int, height: int, width: int) -> PngSequence:
    d.mkdir(parents=True, exist_ok=True)
    with ThreadPoolExecutor(DECODE_THREADS) as pool:
        list(pool.map(lambda i: cv2.imwrite(str(d / f"head_depth_{i:06d}.png"), scene(i, height, width)), range(n)))
    return PngSequence(str(d), "head_depth_{frame:06d}.png", n)


def cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def encode(frames, cfg, tmp: Path) -> Path:
    """Feed frames to ConversionEncoder (the writer's encoder) for one depth view; the mp4 it wrote."""
    from rhinovla_data.write.encoding import ConversionEncoder

    enc = ConversionEncoder(FPS, depth_encoder=cfg)
    enc.remux_next({}, None)
    enc.start_episode([KEY], tmp, [KEY])
    for img in frames:
        enc.feed_frame(KEY, img)
    path, _stats = enc.finish_episode()[KEY]
    return Path(path)


def decode_error(mp4: Path, seq: PngSequence, cfg) -> dict:
    """Decode through lerobot's reader and compare with the source millimetres."""
    from lerobot.datasets.depth_utils import dequantize_depth, quantize_depth
    from lerobot.datasets.video_utils import decode_video_frames

    n = seq.n
    codes = decode_video_frames(mp4, [i / FPS for i in range(n)], 1e-4, backend="pyav", is_depth=True).numpy()[:, 0]
    q = dict(depth_min=cfg.depth_min, depth_max=cfg.depth_max, shift=cfg.shift, use_log=cfg.use_log)
    lo, hi = cfg.depth_min * 1000, cfg.depth_max * 1000
    worst, code_err, hole_as = 0.0, 0, set()
    for i, src in enumerate(seq.frames()):
        src = src[:, :, 0]
        code_err = max(code_err, int(np.abs(codes[i].astype(np.int64) - quantize_depth(src, video_backend=None, **q)).max()))
        mm = np.asarray(dequantize_depth(codes[i], output_unit="mm", **q), dtype=np.float64).reshape(src.shape)
        inside = (src >= lo) & (src <= hi)
        worst = max(worst, float(np.abs(mm[inside] - src[inside]).max()))
        hole_as |= set(np.unique(mm[src == 0]).astype(int).tolist())
    return {"max_mm": worst, "code_err": code_err, "holes_as": sorted(hole_as), "frames": int(codes.shape[0])}


def timed(fn) -> tuple[float, float]:
    t, c = time.perf_counter(), cpu_s()
    fn()
    return time.perf_counter() - t, cpu_s() - c


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "depth.md"))
    a = ap.parse_args()
    quiet_media_logs()
    from lerobot.configs.video import DepthEncoderConfig

    after_cfg = depth_encoder()
    plain = {"x265-params": "lossless=1:log-level=error:bframes=0"}  # x265's own coding-unit search
    before_cfg = DepthEncoderConfig(extra_options=plain)  # x265's default preset (medium), as at first
    ultrafast_cfg = DepthEncoderConfig(preset=after_cfg.preset, extra_options=plain)  # the preset alone (the previous release)
    tmp = Path(tempfile.mkdtemp(prefix="rhinovla-bench-depth-"))
    try:
        seq = write_pngs(tmp / "png", a.frames, a.height, a.width)
        png_kb = sum(f.stat().st_size for f in (tmp / "png").iterdir()) / a.frames / 1024
        n = a.frames
        rows, out, cpu_of = [], {}, {}

        def row(name: str, what: str, wall: float, cpu: float, mp4: Path | None = None, cfg=None) -> None:
            cpu_of[name] = cpu
            err = decode_error(mp4, seq, cfg) if mp4 else None
            size = f"{mp4.stat().st_size / n / 1024:.0f}" if mp4 else "-"
            rows.append([name, what, f"{n / wall:.1f}", f"{n / cpu:.1f}", size,
                         f"{err['max_mm']:.2f}" if err else "-", str(err["code_err"]) if err else "-"])
            out[name] = (wall, err)

        files = [str(seq._file(i)) for i in range(n)]
        w, c = timed(lambda: [cv2.imread(f, cv2.IMREAD_UNCHANGED) for f in files])
        row("floor-1", "PNG decode alone, 1 thread", w, c)
        with ThreadPoolExecutor(DECODE_THREADS) as pool:
            w, c = timed(lambda: list(pool.map(lambda f: cv2.imread(f, cv2.IMREAD_UNCHANGED), files)))
        row(f"floor-{DECODE_THREADS}", f"PNG decode alone, {DECODE_THREADS} threads", w, c)
        res = {}
        w, c = timed(lambda: res.__setitem__("before", encode((seq._read(i) for i in range(n)), before_cfg, tmp)))
        row("before", "sequential decode + x265 lossless, preset medium", w, c, res["before"], before_cfg)
        w, c = timed(lambda: res.__setitem__("ultrafast", encode(seq.frames(), ultrafast_cfg, tmp)))
        row("ultrafast", f"{DECODE_THREADS}-thread decode + x265 lossless, preset {after_cfg.preset}", w, c, res["ultrafast"], ultrafast_cfg)
        w, c = timed(lambda: res.__setitem__("after", encode(seq.frames(), after_cfg, tmp)))
        row("after", f"{DECODE_THREADS}-thread decode + x265 lossless, preset {after_cfg.preset}, {after_cfg.extra_options['x265-params'].split('bframes=0:')[-1]}",
            w, c, res["after"], after_cfg)
        frames = list(seq.frames())
        w, c = timed(lambda: res.__setitem__("encoder", encode(iter(frames), after_cfg, tmp)))
        row("encoder", "the 'after' encoder alone (frames in memory)", w, c, res["encoder"], after_cfg)
        err = out["after"][1]
        ratio = out["encoder"][0] / out["after"][0]  # throughput after / throughput of the encoder alone
        cpu_ratio = cpu_of["after"] and cpu_of["encoder"] / cpu_of["after"]
        lines = [
            "# Depth conversion throughput (issue 14 item 2)",
            "",
            f"`uv run python bench/depth.py --frames {n} --height {a.height} --width {a.width}`  ",
            f"{n} synthetic depth frames {a.height}x{a.width} uint16 mm, {png_kb:.0f} KB per PNG; "
            f"{os.cpu_count()} cores ({platform.processor() or platform.machine()}), load average before the run "
            f"{LOAD:.1f}; Python {sys.version.split()[0]}; DECODE_THREADS={DECODE_THREADS}.",
            "",
            "| method | what | frames/s (wall) | frames per CPU-second | KB/frame | max error mm | max 12-bit code error |",
            "|---|---|---|---|---|---|---|",
            *("| " + " | ".join(r) + " |" for r in rows),
            "",
            f"- **target (issue 27): the depth conversion (`after`) >= 0.8x the x265 lossless encoder alone on the same frames "
            f"(`encoder`)**: {ratio:.2f}x in frames/s (measured / target {ratio / 0.8:.2f}, {'met' if ratio >= 0.8 else 'MISSED'}); "
            f"{cpu_ratio:.2f}x in frames per CPU-second.",
            f"- after / before: {out['before'][0] / out['after'][0]:.2f}x; after / ultrafast: {out['ultrafast'][0] / out['after'][0]:.2f}x; after / floor-{DECODE_THREADS}: "
            f"{out['after'][0] / out[f'floor-{DECODE_THREADS}'][0]:.1f}x slower than decoding the PNGs alone.",
            f"- codec: HEVC (libx265) Main 12, gray12le, lossless=1 on lerobot's log-quantized 12-bit codes "
            f"(DepthEncoderConfig depth_min {after_cfg.depth_min} m, depth_max {after_cfg.depth_max} m, shift {after_cfg.shift} m, "
            f"use_log {after_cfg.use_log}), g={after_cfg.g}, no B-frames. Decoded through lerobot's decode_video_frames + "
            f"dequantize_depth: max error {err['max_mm']:.2f} mm over the pixels inside [{after_cfg.depth_min * 1000:.0f}, "
            f"{after_cfg.depth_max * 1000:.0f}] mm (half a quantum: {(after_cfg.depth_min + after_cfg.shift) * 1000 * np.log((after_cfg.depth_max + after_cfg.shift) / (after_cfg.depth_min + after_cfg.shift)) / 4095 / 2:.2f} mm at "
            f"{after_cfg.depth_min * 1000:.0f} mm up to {(after_cfg.depth_max + after_cfg.shift) * 1000 * np.log((after_cfg.depth_max + after_cfg.shift) / (after_cfg.depth_min + after_cfg.shift)) / 4095 / 2:.2f} mm at "
            f"{after_cfg.depth_max * 1000:.0f} mm, plus the mm rounding); a 0 (no reading) pixel comes back as {err['holes_as']} mm "
            "(lerobot clips to depth_min); depths beyond depth_max come back as depth_max.",
            "- 'frames per CPU-second' is the throughput per core the work would reach on an idle machine "
            "(wall numbers on this shared 2-core box move with the other processes' load).",
        ]
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text("\n".join(lines) + "\n")
        print("\n".join(lines))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


LOAD = os.getloadavg()[0]

if __name__ == "__main__":
    main()
