"""Do workers pay off? Worker start cost, 1 vs 2 workers, and the per-core rates a cluster projection needs.

    uv run python bench/workers.py                                   # writes bench/results/workers.md
    uv run python bench/workers.py --sizes 8,32 --frames 150 --depth-episodes 2

Measured in ONE run, each configuration in its own process on the same generated raw AgiBot tree
(3 colour cameras 480x640, the fixture generator of converters.fixtures.agibot):
  start   time until both of 2 workers can run a shard (their imports done): `spawn` (every
          worker imports torch + lerobot + the converter), `forkserver` with those modules
          preloaded once in the server, and `auto` (the default: forks of this process, which has
          imported them; rhinovla_data.write.workers)
  convert whole-conversion wall time (convert() call, worker start and merge included;
          interpreter start and the main process's imports excluded) for 1 worker (in process),
          2 workers from the preloaded fork server, 2 workers forked from this process, at each size
  rates   CPU seconds of the 1-worker run (all its threads): frames per core-second for rgb and
          for rgb + head depth (PNG frames -> lerobot's depth encoder), the merge's share, peak
          RSS, output bytes per frame; they feed the AgiBot World Beta projection.
  depth   the rgb + head depth tree converted with 1 and with 2 workers (depth is encoded in the
          workers, shard by shard, so it spreads over cores like the rest), and with 1 worker held
          to 1 core: on 2 cores one worker's x265 frame threads already fill both, so scaling with
          cores shows as 2 workers on 2 cores against 1 worker on 1.
  finish  bench/merge.py's finish of --finish-shards shards (serial, a 2-worker pool, a 2-node Ray
          cluster) and its projection to AgiBot World Beta, in this run, beside the conversion's:
          target (issue 27) the finish <= 10% of the wall time on 64 nodes x 32 cores.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

# AgiBot World Beta, as published (AgiBot World Colosseo, arXiv:2503.06669): ~1,001,552 trajectories,
# ~2,976 hours of 30 fps recordings -> ~321 frames per trajectory on average; 3 colour cameras + head depth.
BETA_EPISODES = 1_001_552
BETA_HOURS = 2976.4
FPS = 30


def bench_mapping(tmp: Path, depth: bool) -> Path:
    """agibot_g1 with its 3 colour views (and the head depth view when `depth`)."""
    from rhinovla_data.contract.schema import schema_dir

    doc = yaml.safe_load((schema_dir() / "robots" / "agibot_g1.yaml").read_text())
    doc["robot"] = "agibot_g1_workers_bench"
    doc["instance_id"] = 98
    doc["views"] = [v for v in doc["views"] if v["modality"] == "rgb" or depth]
    path = tmp / f"agibot_g1_bench_{'depth' if depth else 'rgb'}.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def probe(_task) -> tuple[int, float]:
    """What a worker must have imported before it can convert a shard; returns (pid, ready time).

    The heavy modules are imported lazily by the writer today, so a spawned worker would import
    them on its first episode; the probe imports them up front for both start methods alike."""
    import importlib

    import rhinovla_data.write.workers as workers

    for m in (*workers.HEAVY_MODULES, "rhinovla_data.write.writer", "converters.agibot"):
        importlib.import_module(m)

    ready = time.time()
    time.sleep(0.3)  # long enough that both workers get tasks
    return os.getpid(), ready


def peak_rss_mb() -> float:
    """VmHWM of this process (ru_maxrss would carry the forking parent's peak across exec)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def preimport() -> None:
    """What the main process of a real run has imported before it converts."""
    import importlib

    import rhinovla_data.write.workers as workers

    for m in (*workers.HEAVY_MODULES, "rhinovla_data.write.writer", "lerobot.datasets.aggregate", "converters.agibot"):
        importlib.import_module(m)


def child_start(method: str) -> dict:
    import rhinovla_data.write.workers as workers

    preimport()

    workers.START_METHOD = method
    t0 = time.time()
    ready: dict[int, float] = {}
    with workers.LocalPool(2, preload=["converters.agibot", "bench.workers"]) as pool:
        # isolate: only the workers run the probes (this process would otherwise convert until one is up)
        pool.run(list(range(8)), probe, lambda _t, r: ready.__setitem__(r[0], min(ready.get(r[0], r[1]), r[1])), isolate=True)
    times = sorted(v - t0 for v in ready.values())
    return {"first_s": times[0], "all_s": times[-1], "workers_seen": len(times)}


def child_convert(raw: Path, out: Path, mapping: Path, workers: int, method: str, episodes: int) -> dict:
    import rhinovla_data.write.shards as shards
    import rhinovla_data.write.workers as wk
    from converters.agibot import convert

    preimport()
    wk.START_METHOD = method
    merge_s = [0.0]
    real_merge = shards._merge

    def timed_merge(*a, **k):
        t = time.perf_counter()
        try:
            return real_merge(*a, **k)
        finally:
            merge_s[0] += time.perf_counter() - t

    shards._merge = timed_merge
    c0, t0 = cpu_s(), time.perf_counter()
    summary = convert(raw, out, str(mapping), options=shards.RunOptions(workers=workers, progress=False))
    seconds, cpu = time.perf_counter() - t0, cpu_s() - c0
    size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    return {
        "episodes": summary.episodes, "frames": summary.frames, "seconds": seconds, "cpu_s": cpu, "merge_s": merge_s[0],
        "peak_rss_mb": peak_rss_mb(), "out_bytes": size, "shards": summary.shards,
        "expected_episodes": episodes,
    }


def child_cli(method: str, argv: list[str]) -> dict:
    import rhinovla_data.write.workers as wk
    from rhinovla_cli.convert import main

    wk.START_METHOD = method
    return {"exit": main(argv)}


def run_child(*args: str, cores: set[int] | None = None) -> dict:
    """One child process (`cores`: the CPUs it may run on, its threads and workers included)."""
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, __file__, "--child", *args], capture_output=True, text=True, env={**os.environ, "SVT_LOG": "1"},
                       preexec_fn=(lambda: os.sched_setaffinity(0, cores)) if cores else None)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"child {args} failed:\n{r.stderr[-3000:]}")
    return {**json.loads(r.stdout.strip().splitlines()[-1]), "process_s": wall}


def write_tree(root: Path, n: int, frames: int, h: int, w: int, depth: bool, first_id: int) -> Path:
    from converters.fixtures.agibot import RawEpisode, write_raw_tree

    eps = [RawEpisode(episode_id=first_id + i, n_frames=frames, height=h, width=w, depth=depth) for i in range(n)]
    return write_raw_tree(root, eps)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sizes", default="8,32", help="episode counts to convert")
    p.add_argument("--frames", type=int, default=150)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--depth-episodes", type=int, default=2)
    p.add_argument("--finish-shards", type=int, default=32, help="shards of the finish measurement (bench/merge.py)")
    p.add_argument("--finish-data-mb", type=float, default=1.0, help="its data file size limit (several output files)")
    p.add_argument("--finish-methods", default="serial,pool,ray")
    p.add_argument("--storage-gbps", type=float, default=10.0, help="shared storage bandwidth assumed for the finish (GB/s)")
    p.add_argument("--results", default=str(ROOT / "bench" / "results" / "workers.md"))
    p.add_argument("--child", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        kind, *rest = args.child
        if kind == "start":
            res = child_start(rest[0])
        elif kind == "cli":
            res = child_cli(rest[0], rest[1:])
        else:
            raw, out, mapping, workers, method, episodes = rest
            res = child_convert(Path(raw), Path(out), Path(mapping), int(workers), method, int(episodes))
        print(json.dumps(res))
        return

    from rhinovla_data.check.validate import validate_dataset

    sizes = [int(s) for s in args.sizes.split(",")]
    rows: list[tuple[str, int, dict]] = []
    with tempfile.TemporaryDirectory(prefix="rhinovla-bench-workers-") as tmp:
        tmp = Path(tmp)
        t0 = time.perf_counter()
        trees = {n: write_tree(tmp / f"raw{n}", n, args.frames, args.height, args.width, False, 910000) for n in sizes}
        depth_tree = write_tree(tmp / "raw_depth", args.depth_episodes, args.frames, args.height, args.width, True, 920000)
        gen_s = time.perf_counter() - t0
        print(f"generated in {gen_s:.0f} s", flush=True)
        start = {m: run_child("start", m) for m in ("spawn", "forkserver", "auto")}
        print("start", start, flush=True)
        rgb, dep = bench_mapping(tmp, False), bench_mapping(tmp, True)
        for n in sizes:
            for label, workers, method in (("1 worker", 1, "auto"), ("2 workers, forkserver", 2, "forkserver"), ("2 workers, forks of this process", 2, "auto")):
                out = tmp / f"out_{n}_{workers}_{method}"
                res = run_child("convert", str(trees[n]), str(out), str(rgb), str(workers), method, str(n))
                res["valid"] = validate_dataset(out).ok and res["episodes"] == n
                cli = run_child("cli", method, "agibot", str(trees[n]), "--robot", str(rgb), "--out", str(out) + "_cli",
                                "--workers", str(workers), "--quiet", "--no-validate")
                res["command_s"] = cli["process_s"]
                rows.append((label, n, res))
                print(label, n, res, flush=True)
        out = tmp / "out_depth"
        depth = run_child("convert", str(depth_tree), str(out), str(dep), "1", "auto", str(args.depth_episodes))
        depth["valid"] = validate_dataset(out).ok
        print("depth", depth, flush=True)
        depth2 = run_child("convert", str(depth_tree), str(tmp / "out_depth2"), str(dep), "2", "auto", str(args.depth_episodes))
        depth2["valid"] = validate_dataset(tmp / "out_depth2").ok
        print("depth, 2 workers", depth2, flush=True)
        depth1c = run_child("convert", str(depth_tree), str(tmp / "out_depth1c"), str(dep), "1", "auto", str(args.depth_episodes), cores={0})
        print("depth, 1 worker on 1 core", depth1c, flush=True)
        depth2["one_core"] = depth1c
        from bench.merge import finish_rates, project_finish

        finish = finish_rates(tmp / "finish", args.finish_shards, 2, args.frames, args.finish_data_mb, tuple(args.finish_methods.split(",")))
        proj = project_finish(finish, args.storage_gbps)
    Path(args.results).write_text(report(args, gen_s, start, rows, depth, depth2, finish, proj))
    print(Path(args.results).read_text())


def report(args, gen_s: float, start: dict, rows: list, depth: dict, depth2: dict, finish: dict, proj: dict) -> str:
    cmd = (f"uv run python bench/workers.py --sizes {args.sizes} --frames {args.frames} --height {args.height} --width {args.width} "
           f"--depth-episodes {args.depth_episodes} --finish-shards {args.finish_shards} --finish-data-mb {args.finish_data_mb:g}")
    L = [
        "# Workers: start cost, 1 vs 2 workers, per-core rates and the AgiBot World Beta projection",
        "",
        f"Command: `{cmd}`",
        "",
        f"Raw trees: AgiBot episodes x {args.frames} frames x 3 colour cameras {args.height}x{args.width} (generated in {gen_s:.0f} s); "
        f"depth runs add the head depth PNGs. Machine: {os.cpu_count()} cores, {platform.machine()}, Python {platform.python_version()}; "
        "the cores are shared with other engineers' jobs, so wall times are noisy (CPU seconds less so).",
        "",
        "## Worker start (2 workers, until each can run a shard)",
        "",
        "| start method | first worker ready (s) | both ready (s) |",
        "|---|---|---|",
    ]
    for m, r in start.items():
        what = {"spawn": "spawn: each worker imports torch + lerobot + converter", "forkserver": "forkserver, heavy modules preloaded once in the server",
                "auto": "auto (the default): forks of this process, which has imported them"}[m]
        L.append(f"| {what} | {r['first_s']:.1f} | {r['all_s']:.1f} |")
    L += [
        "",
        "## Whole conversion, 1 vs 2 workers",
        "",
        "convert(): wall time of the call in a process that has imported everything (worker start and merge included).",
        "Whole command: `python -m rhinovla_cli.convert agibot RAW --robot MAPPING --out OUT --workers N --quiet --no-validate`,",
        "interpreter start and imports included (what a user waits for).",
        "",
        "| episodes | workers | shards | convert() s | frames/s | merge (s) | vs 1 worker | whole command s | vs 1 worker | validates |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    base = {n: r for label, n, r in rows if label == "1 worker"}
    for label, n, r in rows:
        L.append(
            f"| {n} | {label} | {r['shards']} | {r['seconds']:.1f} | {r['frames'] / r['seconds']:.0f} | {r['merge_s']:.1f} | "
            f"{base[n]['seconds'] / r['seconds']:.2f}x | {r['command_s']:.1f} | {base[n]['command_s'] / r['command_s']:.2f}x | "
            f"{'yes' if r['valid'] else 'NO'} |"
        )
    big = base[max(base)]
    rgb_rate = big["frames"] / big["cpu_s"]  # frames (x3 cameras) per core-second, merge included
    conv_rate = big["frames"] / max(1e-9, big["cpu_s"] - big["merge_s"])
    depth_rate = depth["frames"] / depth["cpu_s"]
    bytes_rgb = big["out_bytes"] / big["frames"]
    bytes_depth = depth["out_bytes"] / depth["frames"]
    frames_total = BETA_HOURS * 3600 * FPS
    L += [
        "",
        "## Per-core rates (1 worker, in process; CPU seconds of all its threads)",
        "",
        "| input | frames | CPU s | frames per core-second | of which merge (s) | peak RSS (MB) | output bytes per frame | validates |",
        "|---|---|---|---|---|---|---|---|",
        f"| rgb, {max(base)} episodes | {big['frames']} | {big['cpu_s']:.1f} | {rgb_rate:.0f} | {big['merge_s']:.1f} | {big['peak_rss_mb']:.0f} | {bytes_rgb:.0f} | {'yes' if big['valid'] else 'NO'} |",
        f"| rgb + head depth, {args.depth_episodes} episodes | {depth['frames']} | {depth['cpu_s']:.1f} | {depth_rate:.1f} | {depth['merge_s']:.1f} | {depth['peak_rss_mb']:.0f} | {bytes_depth:.0f} | {'yes' if depth['valid'] else 'NO'} |",
        "",
        "A frame is one time step (all cameras of it). The depth rate is lerobot's depth codec (12-bit codes, lossless HEVC,",
        "x265 preset ultrafast with 16x16 coding units; bench/results/depth.md): x265 is most of it.",
        "",
        f"Depth over workers (rgb + head depth, {args.depth_episodes} episodes, one shard per episode with 2 workers): 1 worker "
        f"{depth['frames'] / depth['seconds']:.1f} frames/s, 2 workers {depth2['frames'] / depth2['seconds']:.1f} frames/s "
        f"({depth['seconds'] / depth2['seconds']:.2f}x; {depth2['shards']} shards; validates: {'yes' if depth2['valid'] else 'NO'}); "
        f"with cores: 1 worker held to 1 core (CPU affinity) {depth2['one_core']['frames'] / depth2['one_core']['seconds']:.1f} frames/s, "
        f"the 2 workers on 2 cores {depth2['one_core']['seconds'] / depth2['seconds']:.2f}x that. "
        "Each worker encodes its own shards' depth views (x265 also runs frame threads of its own inside one encode); the "
        "projection below assumes the per-core rate of the 1-worker run holds on every core of a node.",
        "",
        "## Projection: AgiBot World Beta",
        "",
        f"Inputs: {BETA_EPISODES:,} episodes, {BETA_HOURS:,} hours at {FPS} fps = {frames_total / 1e6:.0f} M time steps "
        f"(~{frames_total / BETA_EPISODES:.0f} frames per episode; figures published with the dataset, arXiv:2503.06669), "
        "3 colour cameras + head depth; the measured rates above, assumed to hold per core (conversion is per-shard and shares nothing).",
        "",
        "| what | core-hours | hours on 64 nodes x 32 cores | hours on 16 nodes x 64 cores |",
        "|---|---|---|---|",
    ]
    walls = {}
    for what, rate in (("rgb only", conv_rate), ("rgb + head depth (the dataset as published)", depth_rate)):
        ch = frames_total / rate / 3600
        walls[what] = ch / (64 * 32) * 3600
        L.append(f"| {what} | {ch:,.0f} | {ch / (64 * 32):,.1f} | {ch / (16 * 64):,.1f} |")
    out_tb_rgb, out_tb_depth = frames_total * bytes_rgb / 1e12, frames_total * bytes_depth / 1e12
    shard_eps = 16
    fin = proj["total_s"]
    L += [
        "",
        "### The finish (merge, statistics, sidecar), in parallel",
        "",
        f"bench/merge.py's measurement in this run: {finish['serial']['shards']} shards, {finish['serial']['frames']} frames, data files of "
        f"{args.finish_data_mb:g} MB:",
        "",
        "| finish | seconds | vs serial | same bytes as serial |",
        "|---|---:|---:|---|",
        *(f"| {m} | {finish[m]['seconds']:.2f} | {finish['serial']['seconds'] / finish[m]['seconds']:.2f}x | "
          f"{'yes' if finish[m]['same_as_serial'] else 'NO'} |" for m in ("serial", "pool", "ray") if m in finish),
        "",
        f"Projected for AgiBot World Beta on 64 nodes x 32 cores (bench/merge.py's model: one wave of jobs, one output file per job, "
        f"{proj['passes']} selection pass(es), the driver's serial parts, storage at {args.storage_gbps:g} GB/s assumed): **{fin:.0f} s**.",
        "",
        "| run | conversion (shards) s | finish s | wall s | finish / wall | target | measured / target | |",
        "|---|---:|---:|---:|---:|---:|---:|---|",
        *(f"| {what} | {w:,.0f} | {fin:,.0f} | {w + fin:,.0f} | {fin / (w + fin):.1%} | 10% | {fin / (w + fin) / 0.10:.2f} | "
          f"{'met' if fin / (w + fin) <= 0.10 else 'MISSED'} |" for what, w in walls.items()),
        "",
        "The dataset as published has the head depth view: its row is the one the target is about.",
        "",
        f"Output size: NOT projected from this run. The fixture's synthetic video compresses to {bytes_rgb:.0f} bytes per time step "
        f"(rgb) / {bytes_depth:.0f} (with depth), far below real footage (x {frames_total / 1e6:.0f} M steps it would claim "
        f"{out_tb_rgb:.1f} / {out_tb_depth:.1f} TB). What holds: colour views are stream-copied, so the output's rgb bytes equal the "
        "source mp4 bytes; depth is re-encoded (lossless HEVC or lerobot's depth codec); parquet adds ~1% (72-D float32 x 4 columns).",
        "",
        "Per node (32 cores = 32 workers, one shard of 16 episodes each in flight):",
        f"- memory: one worker (shards of {shard_eps} episodes) peaked at {big['peak_rss_mb']:.0f} MB (rgb) / {depth['peak_rss_mb']:.0f} MB (depth) "
        f"-> 32 x {max(big['peak_rss_mb'], depth['peak_rss_mb']) / 1024:.1f} GB = "
        f"{32 * max(big['peak_rss_mb'], depth['peak_rss_mb']) / 1024:.0f} GB, plus the page cache for the source files;",
        "- local disk: none beyond temp space (archive extractions, when the source is archives: one archive per worker); shards are "
        f"written straight to the shared work directory ({shard_eps} episodes each, the unit of --resume);",
        "- shared storage (every node mounts OUT's parent at the same path): the raw input, plus the finished shards (~ the output "
        "size: source rgb mp4 bytes + encoded depth); the merge hard-links every shard mp4 into the output and writes only the "
        "parquet files again (~1% of the output), so ~1x the output free.",
    ]
    return "\n".join(L) + "\n"


if __name__ == "__main__":
    main()
