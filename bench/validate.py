"""Cost of `rhinovla-validate --full` (every frame of every video decoded) against the default mode
and against the floor (PyAV decoding the same mp4 files and nothing else), in one run.

    uv run python bench/validate.py                      # writes bench/results/validate.md
    uv run python bench/validate.py --episodes 8 --frames 150

The dataset: a generated raw AgiBot tree (3 rgb cameras 480x640, stream-copied AV1, and the
480x640 head depth, lossless HEVC) converted by `converters.agibot.convert`. Times exclude
imports (everything is imported before the first measurement) and are the best of `--repeat`.
"Frames" counts decoded video frames (episode frames x views).
"""

from __future__ import annotations

import argparse
import platform
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def floor_decode(root: Path) -> int:
    """Decode every frame of every mp4 of the dataset with PyAV, nothing else; returns the frame count."""
    import av

    n = 0
    for f in sorted((root / "videos").rglob("*.mp4")):
        with av.open(str(f)) as c:
            s = c.streams.video[0]
            s.thread_type = "AUTO"
            for _ in c.decode(s):
                n += 1
    return n


def best(fn, repeat: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=int, default=4)
    p.add_argument("--frames", type=int, default=60)
    p.add_argument("--repeat", type=int, default=2)
    p.add_argument("--results", default=str(ROOT / "bench" / "results" / "validate.md"))
    args = p.parse_args()

    import lerobot.datasets.lerobot_dataset  # noqa: F401  (imports out of the timings)

    from converters.agibot import convert
    from converters.fixtures.agibot import RawEpisode, write_raw_tree
    from rhinovla_data.check.validate import validate_dataset
    from rhinovla_data.write.shards import RunOptions

    with tempfile.TemporaryDirectory(prefix="rhinovla-bench-validate-") as tmp:
        tmp = Path(tmp)
        raw = write_raw_tree(tmp / "raw", [RawEpisode(8000 + i, n_frames=args.frames) for i in range(args.episodes)])
        out = tmp / "out"
        convert(raw, out, options=RunOptions(progress=False))
        floor_s, n_floor = best(lambda: floor_decode(out), args.repeat)
        default_s, rep = best(lambda: validate_dataset(out), args.repeat)
        assert rep.ok, rep.format()
        full_s, rep_full = best(lambda: validate_dataset(out, full=True), args.repeat)
        assert rep_full.ok, rep_full.format()
        decode_s = rep_full.decode_seconds
        n = rep_full.decoded_frames
        assert n == n_floor, (n, n_floor)
        frames = rep_full.frames

    per_k = lambda s: s / n * 1000  # noqa: E731
    lines = [
        "# Cost of `rhinovla-validate --full`",
        "",
        f"`uv run python bench/validate.py --episodes {args.episodes} --frames {args.frames} --repeat {args.repeat}` on "
        f"{platform.machine()} / Python {platform.python_version()}, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} "
        "(2-core machine shared with other work; best of the repeats, imports excluded).",
        f"Dataset: {args.episodes} episodes x {args.frames} frames = {frames} frames, 4 views at 480x640 "
        f"(3 rgb AV1 stream-copied + depth lossless HEVC): {n} video frames.",
        "",
        "| what | seconds | s per 1000 video frames |",
        "|---|---:|---:|",
        f"| floor: PyAV decodes every frame, nothing else | {floor_s:.2f} | {per_k(floor_s):.2f} |",
        f"| validate, default (first/last frame per episode via LeRobotDataset) | {default_s:.2f} | {per_k(default_s):.2f} |",
        f"| validate --full (whole run) | {full_s:.2f} | {per_k(full_s):.2f} |",
        f"| of which decoding every frame + per-frame timestamp check | {decode_s:.2f} | {per_k(decode_s):.2f} |",
        "",
        f"--full costs {full_s - default_s:+.2f} s over the default mode here, {per_k(full_s - default_s):.2f} s per 1000 video "
        f"frames; its decode pass is {decode_s / floor_s:.2f}x the floor.",
        "The fixture's camera frames are flat colours per frame: real camera content decodes slower (the floor "
        "moves with it; --full stays a pass of the floor's cost).",
    ]
    Path(args.results).write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
