"""How the one-worker conversion's threads share 2 cores: f1 (bench/convert.py) under other thread
settings, against the verified floors, in one process.

    uv run python bench/pipeline.py                  # writes bench/results/pipeline.md
    uv run python bench/pipeline.py --rounds 8 --variants f1,ahead2,checks3

Every variant converts the same generated raw tree as bench/convert.py (8 AgiBot episodes x 150
frames x 3 colour cameras 480x640 AV1) with `converters.agibot.convert`, 1 worker, the file-level
writer; only one setting differs from the default:

  f1       the default: 2 check threads (one per core) x 1 decoder thread each, 1 episode loaded ahead
  ahead2   2 episodes loaded ahead (shards._Loader.AHEAD), so the checks queue never runs dry
  checks3  3 check threads (more checks at once than cores, as cfloor runs them)
  dec2     2 decoder threads per check (FFmpeg's frame threads, which never need the GIL)
  dec0     the decoder's own thread count
  cfloor, dfloor: bench/convert.py's verified floors

The rounds interleave the variants, in one process (imports paid once, before any clock; unlike
bench/convert.py, which starts a process per method). Reported per variant: the best and median
wall seconds, the median CPU seconds of the process, and the median voluntary context switches
(ru_nvcsw: a thread sleeping on a lock, most of them the GIL handed between threads).
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import shutil
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

VARIANTS = {
    "f1": "default: 2 check threads x 1 decoder thread, 1 episode loaded ahead",
    "ahead2": "2 episodes loaded ahead",
    "checks3": "3 check threads",
    "dec2": "2 decoder threads per check",
    "dec0": "the decoder's own thread count per check",
    "cfloor": "floor + copy checks (bench/convert.py)",
    "dfloor": "floor + decode every copied frame (bench/convert.py)",
}


@contextmanager
def setting(variant: str) -> Iterator[None]:
    """The variant's one change to the default, undone afterwards."""
    from rhinovla_data.write import encoding, shards, threads

    saved = shards._Loader.AHEAD, threads.ROLE_THREADS["check"], encoding.check_threads
    if variant == "ahead2":
        shards._Loader.AHEAD = 2
    elif variant == "checks3":
        threads.ROLE_THREADS["check"] = 3
    elif variant in ("dec2", "dec0"):
        encoding.check_threads = lambda _views, n=int(variant[-1]): n
    try:
        yield
    finally:
        shards._Loader.AHEAD, threads.ROLE_THREADS["check"], encoding.check_threads = saved


def runner(variant: str, raw: Path, mapping: Path) -> Callable[[Path], None]:
    import convert as bench

    if variant in ("cfloor", "dfloor"):
        return lambda out: bench._floor(raw, out, {"cfloor": "stats", "dfloor": "decode"}[variant])
    return lambda out: bench._ours(raw, out, mapping, 1, "file")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=int, default=8)
    p.add_argument("--frames", type=int, default=150)
    p.add_argument("--rounds", type=int, default=6)
    p.add_argument("--variants", default=",".join(VARIANTS))
    p.add_argument("--results", default=str(ROOT / "bench" / "results" / "pipeline.md"))
    args = p.parse_args()

    import convert as bench

    from converters.fixtures.agibot import RawEpisode, write_raw_tree

    bench.import_methods()  # every module a variant imports lazily, before any clock

    variants = args.variants.split(",")
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown:
        raise SystemExit(f"unknown variants {unknown}; choose from {list(VARIANTS)}")
    started = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    loads = [os.getloadavg()[0]]
    runs: dict[str, list[tuple[float, float, int]]] = {v: [] for v in variants}
    with tempfile.TemporaryDirectory(prefix="rhinovla-pipeline-") as tmp:
        tmp = Path(tmp)
        eps = [RawEpisode(episode_id=900000 + i, n_frames=args.frames, height=480, width=640, depth=False) for i in range(args.episodes)]
        raw = write_raw_tree(tmp / "raw", eps)
        mapping = bench.bench_mapping(tmp)
        for rnd in range(args.rounds):
            for v in variants:
                out = tmp / f"out_{v}_{rnd}"
                run = runner(v, raw, mapping)
                with setting(v):
                    u0, c0, t0 = resource.getrusage(resource.RUSAGE_SELF), time.process_time(), time.perf_counter()
                    run(out)
                    wall, cpu, u1 = time.perf_counter() - t0, time.process_time() - c0, resource.getrusage(resource.RUSAGE_SELF)
                runs[v].append((wall, cpu, u1.ru_nvcsw - u0.ru_nvcsw))
                shutil.rmtree(out, ignore_errors=True)
                print(v, rnd, f"{wall:.3f} s, {cpu:.2f} CPU s, {u1.ru_nvcsw - u0.ru_nvcsw} voluntary switches", flush=True)
            loads.append(os.getloadavg()[0])

    def med(v: str, i: int) -> float:
        return statistics.median(r[i] for r in runs[v])

    best = {v: min(r[0] for r in rs) for v, rs in runs.items()}
    lines = [
        "# The one-worker conversion's threads on 2 cores",
        "",
        (f"`uv run python bench/pipeline.py --rounds {args.rounds} --variants {args.variants}` ({started}; {os.cpu_count()} cores, "
         f"{platform.machine()}, Python {platform.python_version()}; load average (1 min) {', '.join(f'{x:.1f}' for x in loads)} at the start and after each round)."),
        f"{args.episodes} AgiBot episodes x {args.frames} frames x 3 colour cameras 480x640 AV1; {args.rounds} interleaved rounds in one process.",
        "",
        "| variant | what | best s | median s | median CPU s | median voluntary switches | best vs f1 | best / cfloor | best / dfloor |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    def rel(v: str, ref: str) -> str:
        return f"{best[v] / best[ref]:.2f}" if ref in best else "-"

    for v in variants:
        lines.append(f"| {v} | {VARIANTS[v]} | {best[v]:.3f} | {med(v, 0):.3f} | {med(v, 1):.2f} | {med(v, 2):,.0f} | {rel(v, 'f1')} | {rel(v, 'cfloor')} | {rel(v, 'dfloor')} |")
    lines += ["", "Rounds (wall s): " + "; ".join(f"{v} {' / '.join(f'{r[0]:.2f}' for r in rs)}" for v, rs in runs.items()) + "."]
    Path(args.results).write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
