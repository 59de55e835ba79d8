"""Conversion throughput: the usual lerobot loops vs ours vs the floor, on one generated raw AgiBot tree.

    uv run python bench/convert.py --episodes 8 --frames 150    # writes bench/results/convert.md
    uv run python bench/convert.py --episodes 20 --frames 600 --height 480 --width 640

Methods (each runs in its own process, on the same raw tree, in the same run):
  a     baseline lerobot loop: decode every source frame, add_frame per frame (PNG staging),
        save_episode (re-encode, lerobot's default libsvtav1), finalize
  b     any4lerobot-style: source mp4s copied unchanged, add_frame per frame for the numeric columns
  l1    ours with --writer lerobot, 1 worker: stream copy, every episode through lerobot's save_episode
  f1    ours (file-level writer, the default), 1 worker: every dataset file written once
  f2    ours (file-level writer), 2 workers: two shard processes, merged in one streaming pass (write/merge.py)
  floor HDF5 read of every proprio dataset + PyAV remux of every camera mp4 into one mp4 per
        camera, nothing else (no mapping, no checks, no decode, no parquet)
  dfloor the floor + every source frame decoded (PyAV, an episode's 3 mp4s at once, decoder
        threads as ours sets them): the least a copy verified by decoding costs (issue 17 item 1)
  cfloor the floor + our copy check of every source mp4 (encoding.CopiedStreamCheck: decode +
        lerobot's image statistics, exact), 3 at once: the least any converter pays that verifies
        copies by decoding and gives lerobot's image statistics; f1 / cfloor is what all the rest costs
All converting methods write the same slot arrays (the same mapping code) and every output is
validated. Ours also decodes every copied frame to verify it (issue 17 item 1); a, b and the
floor do not. Peak RSS is the largest resident set of the method's processes (the process or a
worker). Bytes written are /proc/self/io write_bytes of the bench process around each method's
process (Linux adds a reaped child's I/O, workers included, to its parent's).
The README demo (`rhinovla-convert agibot --demo`) is timed as a whole command, start-up included,
and its conversion by the seconds its summary prints (issue 27: <= 2 s on 2 idle cores).

Targets (issue 27, the decisions on issue 14: copies stay verified by decoding, lerobot's image
statistics stay exact, so f1 is measured against the verified floors of the same run):
f1 <= 1.3x cfloor, f1 <= 2.2x dfloor, bytes written <= 1.5x the output, on the best rounds; the
ratios of each round's back-to-back runs are printed beside them (this machine's speed drifts). The
issue-14 targets against the lerobot loop, any4lerobot and the unverified floor are printed as references.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from rhinovla_data.write.shards import RunOptions

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

METHODS = {
    "a": "lerobot loop (decode, add_frame, re-encode)",
    "b": "any4lerobot-style (copy mp4, add_frame numeric)",
    "l1": "ours, --writer lerobot, 1 worker",
    "f1": "ours, file-level writer, 1 worker",
    "f2": "ours, file-level writer, 2 workers",
    "floor": "floor: HDF5 read + remux",
    "dfloor": "floor + decode every copied frame",
    "cfloor": "floor + copy checks (decode + lerobot image stats)",
}
FLOORS = ("floor", "dfloor", "cfloor")


def bench_mapping(tmp: Path) -> Path:
    """agibot_g1 without the depth view: the benchmark is about the 3 colour cameras."""
    from rhinovla_data.contract.schema import schema_dir

    doc = yaml.safe_load((schema_dir() / "robots" / "agibot_g1.yaml").read_text())
    doc["robot"] = "agibot_g1_bench"
    doc["instance_id"] = 99
    doc["views"] = [v for v in doc["views"] if v["modality"] == "rgb"]
    path = tmp / "agibot_g1_bench.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def _lerobot_loop(raw: Path, out: Path, mapping_path: Path, copy_videos: bool) -> int:
    """Methods a and b: the per-frame LeRobotDataset API, as published converters use it."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from converters.agibot import discover, load_episode
    from rhinovla_data.contract.mapping import load_robot_mapping
    from rhinovla_data.sources.frames import VideoFile
    from rhinovla_data.sources.media import quiet_media_logs
    from rhinovla_data.write.encoding import ConversionEncoder, mark_stream_copied
    from rhinovla_data.write.writer import contract_features, write_sidecar

    quiet_media_logs()
    mapping = load_robot_mapping(mapping_path)
    refs, _ = discover(raw)
    ds, frames, episodes = None, 0, []
    for ref in refs:
        ep = load_episode(raw, ref, mapping)
        if ds is None:
            probes = {v.spec.key: v.source.probe() for v in ep.views}
            ds = LeRobotDataset.create("bench/x", fps=mapping.fps, features=contract_features(mapping, probes), root=out, robot_type=mapping.robot)
            if copy_videos:
                enc = ConversionEncoder(mapping.fps)
                ds.writer._streaming_encoder = enc
        a = ep.arrays
        iters = {} if copy_videos else {v.spec.key: iter(v.source.frames()) for v in ep.views}
        if copy_videos:
            # any4lerobot copies the files unchecked: no decode (ours decodes every copied frame to verify it)
            enc.remux_next({v.spec.key: v.source.path for v in ep.views if isinstance(v.source, VideoFile)}, None)
        for i in range(ep.n_frames):
            frame = {
                "observation.state": a.state[i], "mask.state": a.state_mask[i],
                "action": a.action[i], "mask.action": a.action_mask[i],
                "instance_id": np.array([mapping.instance_id], dtype=np.int64), "task": ep.task,
            }
            for key, it in iters.items():
                frame[key] = next(it)
            if copy_videos:  # numeric columns only; the video features are given as copied files
                for v in ep.views:
                    frame[v.spec.key] = None
                _add_numeric_frame(ds, frame)
            else:
                ds.add_frame(frame)
        ds.save_episode()
        frames += ep.n_frames
        episodes.append({"episode_index": len(episodes), "source": ep.source_id, "length": ep.n_frames, "task": ep.task,
                         "subtasks": [s.as_dict() for s in ep.subtasks], "warnings": ep.warnings + a.warnings})
    ds.finalize()
    if copy_videos:
        mark_stream_copied(out / "meta" / "info.json", list(ds.meta.video_keys))
    write_sidecar(out, mapping, episodes, 0)  # the same sidecar as ours, so every output validates
    return frames


def _add_numeric_frame(ds, frame: dict) -> None:
    """add_frame for the numeric columns while lerobot's video features come from copied files."""
    w = ds.writer
    if w.episode_buffer is None:
        w.episode_buffer = w._create_episode_buffer()
    buf = w.episode_buffer
    i = buf["size"]
    if i == 0:
        w._streaming_encoder.start_episode(video_keys=list(ds.meta.video_keys), temp_dir=w._root)
    buf["frame_index"].append(i)
    buf["timestamp"].append(i / ds.meta.fps)
    buf["task"].append(frame.pop("task"))
    for k, v in frame.items():
        buf[k].append(v)
    buf["size"] += 1


def _ours(raw: Path, out: Path, mapping_path: Path, workers: int, writer: str) -> int:
    from converters.agibot import convert

    summary = convert(raw, out, str(mapping_path), options=RunOptions(workers=workers, progress=False, writer=writer))
    return summary.frames


def _floor(raw: Path, out: Path, check: str | None = None) -> int:
    """Read every HDF5 dataset of every episode, remux every camera's mp4s into one file per camera.

    check "decode": every source frame decoded too; "stats": our copy check of every source mp4
    (decode + lerobot's image statistics); an episode's mp4s on threads at once, as ours does."""
    from concurrent.futures import ThreadPoolExecutor

    import h5py

    from rhinovla_data.write.encoding import check_threads
    from rhinovla_data.write.file_writer import concat_mp4

    frames, videos = 0, {}
    pool = ThreadPoolExecutor(3) if check else None
    for h5 in sorted((raw / "proprio_stats").glob("*/*/proprio_stats.h5")):
        with h5py.File(h5, "r") as f:
            arrays = []
            f.visititems(lambda _n, obj: arrays.append(obj[()]) if isinstance(obj, h5py.Dataset) else None)
        task, ep = h5.parent.parent.name, h5.parent.name
        mp4s = sorted((raw / "observations" / task / ep / "videos").glob("*.mp4"))
        for m in mp4s:
            videos.setdefault(m.stem, []).append(m)
        n = _frames(mp4s[0])
        frames += n
        if check:
            threads = check_threads(len(mp4s))  # as ours decodes them
            runs = [pool.submit(_decode if check == "decode" else _checked, str(m), n, threads) for m in mp4s]
            if not all(r.result() for r in runs):
                raise SystemExit(f"{task}/{ep}: a copied mp4 failed its {check} check")
    if pool is not None:
        pool.shutdown()
    out.mkdir(parents=True)
    for cam, paths in videos.items():
        concat_mp4(paths, out / f"{cam}.mp4")
    return frames


def _decode(path: str, n: int, threads: int) -> bool:
    import av

    with av.open(path) as c:
        stream = c.streams.video[0]
        stream.thread_type = "AUTO"
        stream.codec_context.thread_count = threads
        return sum(1 for _ in c.decode(stream)) == n


def _checked(path: str, n: int, threads: int) -> bool:
    from rhinovla_data.write.encoding import CopiedStreamCheck

    check = CopiedStreamCheck(path, n, threads)
    check.run()
    return check.error is None and check.stats is not None


def _frames(mp4: Path) -> int:
    import av

    with av.open(str(mp4)) as c:
        return c.streams.video[0].frames


def import_methods() -> None:
    """Every module a method imports lazily, imported before its clock starts: imports are not what
    is measured (bench/startup.py and the demo row are; ours: the writer's ~20 modules, 30-40 ms)."""
    import h5py  # noqa: F401
    import lerobot.datasets.lerobot_dataset  # noqa: F401

    import converters.agibot  # noqa: F401
    import rhinovla_data.check.validate
    import rhinovla_data.write.encoding  # PyAV, cv2: the copy checks
    import rhinovla_data.write.file_writer
    import rhinovla_data.write.merge
    import rhinovla_data.write.writer  # noqa: F401


def child(args: argparse.Namespace) -> None:
    raw, out, mapping = Path(args.raw), Path(args.out), Path(args.mapping)
    import_methods()
    t0 = time.perf_counter()
    if args.child == "a":
        frames = _lerobot_loop(raw, out, mapping, copy_videos=False)
    elif args.child == "b":
        frames = _lerobot_loop(raw, out, mapping, copy_videos=True)
    elif args.child in FLOORS:
        frames = _floor(raw, out, {"floor": None, "dfloor": "decode", "cfloor": "stats"}[args.child])
    else:
        frames = _ours(raw, out, mapping, workers=int(args.child[1:]), writer={"l": "lerobot", "f": "file"}[args.child[0]])
    seconds = time.perf_counter() - t0
    # VmHWM: ru_maxrss of this process would carry the bench process's own peak across the exec;
    # workers' (forks or fork-server children) peaks come from RUSAGE_CHILDREN
    hwm = next(int(line.split()[1]) for line in Path("/proc/self/status").read_text().splitlines() if line.startswith("VmHWM:"))
    rss = max(hwm, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)
    print(json.dumps({"frames": frames, "seconds": seconds, "peak_rss_mb": rss / 1024}))


ONCE = {"a"}  # the lerobot loop takes ~100 s; one run of it is enough for a 100x comparison


def run_method(m: str, raw: Path, out: Path, mapping: Path) -> dict:
    """One method in its own process: seconds, frames, peak RSS, bytes written (workers included), output bytes."""
    io0 = io_bytes()
    r = subprocess.run(
        [sys.executable, __file__, "--child", m, "--raw", str(raw), "--out", str(out), "--mapping", str(mapping)],
        capture_output=True, text=True, env={**os.environ, "SVT_LOG": "1"},
    )
    io1 = io_bytes()
    if r.returncode != 0:
        raise SystemExit(f"method {m} failed:\n{r.stderr[-3000:]}")
    res = json.loads(r.stdout.strip().splitlines()[-1])
    res["written"] = io1["write_bytes"] - io0["write_bytes"]
    res["cancelled"] = io1["cancelled_write_bytes"] - io0["cancelled_write_bytes"]
    res["output"] = tree_bytes(out)
    return res


def _valid(out: Path, validate_dataset) -> bool:
    report = validate_dataset(out)
    if not report.ok:
        print(report.format())
    return report.ok


def io_bytes() -> dict[str, int]:
    """This process's /proc/self/io counters (reaped children, and theirs, included)."""
    with open("/proc/self/io") as f:
        return {k: int(v) for k, v in (line.split(": ") for line in f)}


def tree_bytes(root: Path) -> int:
    return sum(p.stat().st_size for p in Path(root).rglob("*") if p.is_file())


def demo_wall(tmp: Path) -> dict:
    """The README demo as a newcomer runs it: the whole command, interpreter start included, and the
    conversion's seconds as its summary table prints them (validation apart, on its own line)."""
    uv = shutil.which("uv")
    cmd = [uv, "run", "rhinovla-convert", "agibot", "--demo", "--out", str(tmp / "agibot_demo"), "--quiet"] if uv else [
        sys.executable, "-m", "rhinovla_cli.convert", "agibot", "--demo", "--out", str(tmp / "agibot_demo"), "--quiet"]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    wall = time.perf_counter() - t0
    header = next(line for line in r.stdout.splitlines() if "| robot" in line)
    row = next(line for line in r.stdout.splitlines() if "| agibot_g1" in line)
    cells = dict(zip([c.strip() for c in header.split("|")], [c.strip() for c in row.split("|")], strict=True))
    validation = next((line for line in r.stdout.splitlines() if line.startswith("validation:")), "validation: (no line)")
    return {"cmd": cmd, "wall_s": wall, "rc": r.returncode, "summary_s": float(cells["seconds"]), "validation": validation}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=int, default=8)
    p.add_argument("--frames", type=int, default=150)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--width", type=int, default=640)
    # f1 and the verified floors back to back in every round: this machine's speed drifts over tens of seconds
    p.add_argument("--methods", default="a,b,l1,f1,cfloor,dfloor,floor,f2")
    p.add_argument("--no-demo", action="store_true", help="do not time the README demo command")
    p.add_argument("--repeat", type=int, default=5, help="rounds of every method but the lerobot loop (its time: the best round; 5: this machine's slow spells last seconds)")
    p.add_argument("--results", default=str(ROOT / "bench" / "results" / "convert.md"))
    p.add_argument("--child", help=argparse.SUPPRESS)
    p.add_argument("--raw", help=argparse.SUPPRESS)
    p.add_argument("--out", help=argparse.SUPPRESS)
    p.add_argument("--mapping", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        return child(args)

    from converters.fixtures.agibot import RawEpisode, write_raw_tree
    from rhinovla_data.check.validate import validate_dataset

    started = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    loads = [os.getloadavg()]
    with tempfile.TemporaryDirectory(prefix="rhinovla-bench-") as tmp:
        tmp = Path(tmp)
        t0 = time.perf_counter()
        eps = [RawEpisode(episode_id=900000 + i, n_frames=args.frames, height=args.height, width=args.width, depth=False) for i in range(args.episodes)]
        raw = write_raw_tree(tmp / "raw", eps)
        gen_s = time.perf_counter() - t0
        mapping = bench_mapping(tmp)
        rows: dict[str, dict] = {}
        methods = args.methods.split(",")
        for rnd in range(args.repeat):  # rounds interleave the methods, so a slow spell of the machine hits them alike
            for m in methods:
                if rnd and m in ONCE:
                    continue
                res = run_method(m, raw, tmp / f"out_{m}_{rnd}", mapping)
                res["valid"] = None if m in FLOORS else _valid(tmp / f"out_{m}_{rnd}", validate_dataset)
                shutil.rmtree(tmp / f"out_{m}_{rnd}", ignore_errors=True)
                if m in rows:
                    rows[m]["runs"].append(res["seconds"])
                    rows[m]["valid"] = rows[m]["valid"] and res["valid"]
                else:
                    rows[m] = {**res, "runs": [res["seconds"]]}
                rows[m]["seconds"] = min(rows[m]["runs"])
                loads.append(os.getloadavg())
                print(m, rnd, res, flush=True)
        demo = None if args.no_demo else demo_wall(tmp)
        loads.append(os.getloadavg())
    base, any4, floor = rows.get("a"), rows.get("b"), rows.get("floor")
    total_frames = args.episodes * args.frames
    extra = "" if (args.height, args.width) == (480, 640) else f" --height {args.height} --width {args.width}"
    lines = [
        "# Conversion benchmark",
        "",
        f"Command: `uv run python bench/convert.py --episodes {args.episodes} --frames {args.frames}{extra}"
        f"{'' if args.repeat == 5 else f' --repeat {args.repeat}'}` (run {started}).",
        "",
        f"Raw tree: {args.episodes} AgiBot episodes x {args.frames} frames x 3 colour cameras {args.height}x{args.width} AV1 "
        f"({total_frames} frames per camera, {3 * total_frames} images); generated in {gen_s:.1f} s.",
        f"Machine: {os.cpu_count()} cores, {platform.processor() or platform.machine()}, Python {platform.python_version()}; the cores are shared "
        f"with other work: load average (1 min) {', '.join(f'{x[0]:.1f}' for x in loads)} (start, after each method, after the demo). "
        "Times exclude interpreter start and imports (the same for all methods); f2 includes its worker processes' start. "
        f"Each method but the lerobot loop ran {args.repeat} times, in interleaved rounds; seconds are the best round (all rounds listed), "
        "bytes and memory are from the first. frames/s counts time steps (each with 3 camera frames).",
        "",
        "| method | seconds (best) | rounds (s) | frames/s | vs (a) lerobot loop | vs (b) any4lerobot-style | x floor time | written MB (net) | output MB | written / output | peak RSS (MB) | validates |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for m, res in rows.items():
        fps = res["frames"] / res["seconds"]
        ra = f"{base['seconds'] / res['seconds']:.1f}x" if base else "-"
        rb = f"{any4['seconds'] / res['seconds']:.1f}x" if any4 else "-"
        rf = f"{res['seconds'] / floor['seconds']:.1f}" if floor else "-"
        net = res["written"] - res["cancelled"]
        valid = "-" if res["valid"] is None else ("yes" if res["valid"] else "NO")
        lines.append(
            f"| {m}: {METHODS[m]} | {res['seconds']:.2f} | {' / '.join(f'{x:.2f}' for x in res['runs'])} | {fps:.0f} | {ra} | {rb} | {rf} | "
            f"{res['written'] / 1e6:.2f} ({net / 1e6:.2f}) | "
            f"{res['output'] / 1e6:.2f} | {res['written'] / max(res['output'], 1):.2f} | {res['peak_rss_mb']:.0f} | {valid} |"
        )
    f1 = rows.get("f1")
    if f1:
        lines += ["", "Targets (issue 27) for f1, the file-level writer at 1 worker (measured / target; <= 1.00 is met):", "",
                  "| target | measured | target | measured / target | |", "|---|---:|---:|---:|---|"]
        checks = []
        for m, want in (("cfloor", 1.3), ("dfloor", 2.2)):
            if m in rows:
                checks.append((f"f1 time <= {want}x {m} ({METHODS[m]})", f1["seconds"] / rows[m]["seconds"], want))
        checks.append(("bytes written <= 1.5x the output size", f1["written"] / max(f1["output"], 1), 1.5))
        if demo:
            checks.append(("the demo's conversion (its summary seconds) <= 2 s", demo["summary_s"], 2.0))
        for what, got, want in checks:
            lines.append(f"| {what} | {got:.2f} | {want:g} | {got / want:.2f} | {'met' if got <= want else 'MISSED'} |")
        paired = [(m, [a / b for a, b in zip(f1["runs"], rows[m]["runs"])]) for m in ("cfloor", "dfloor") if m in rows]
        if paired:
            lines += ["", "The same ratios round by round (each round runs f1 and the floors back to back; the target rows above "
                      "divide the best rounds): " + "; ".join(f"f1 / {m} {' / '.join(f'{r:.2f}' for r in rs)}, median {statistics.median(rs):.2f}"
                                                              for m, rs in paired) + "."]
        lines += ["", "References (issue 14's targets, restated by issue 27 against the verified floors above):", ""]
        if base:
            lines.append(f"- f1 vs the lerobot loop: {base['seconds'] / f1['seconds']:.1f}x faster (issue 14 asked 100x)")
        if any4:
            lines.append(f"- f1 vs the any4lerobot-style loop: {any4['seconds'] / f1['seconds']:.1f}x faster (issue 14 asked 5x)")
        if floor:
            lines.append(f"- f1 time / the unverified floor: {f1['seconds'] / floor['seconds']:.1f} (issue 14 asked 3)")
    if demo:
        shown = "uv run rhinovla-convert agibot --demo --out DIR --quiet" if demo["cmd"][0].endswith("uv") else " ".join(demo["cmd"])
        lines += ["", f"README demo (`{shown}`): whole command {demo['wall_s']:.1f} s (start-up, demo generation, conversion, "
                  f"validation), exit {demo['rc']}; its summary: conversion {demo['summary_s']:.1f} s; {demo['validation']}."]
    Path(args.results).write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
