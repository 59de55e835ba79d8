"""The merge of finished shards: our streaming merge against lerobot's aggregate_datasets.

    uv run python bench/merge.py                                 # writes bench/results/merge.md
    uv run python bench/merge.py --shards 4 16 64 --episodes-per-shard 2 --frames 150

One shard is converted (`converters.agibot.convert`, file-level writer: 3 colour cameras +
head depth, 96x128) and copied to make N identical finished shards; then, each in a fresh
process and on the same shards:

  ours     rhinovla_data.write.merge.merge_shards: one streaming pass, each file written once
  lerobot  lerobot's aggregate_datasets(concatenate_videos=False) with shutil.copy made a hard
           link (the merge this toolkit ran before: no video byte is rewritten by either)

Reported per cell: wall seconds, bytes written (the child's own /proc/self/io write_bytes), the
output's bytes excluding the hard-linked mp4s (what a merge has to write at least), and the peak
resident set above the same process just before the merge (VmHWM). Both outputs must load in
LeRobotDataset with every episode (checked after the timing, outside it).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def vm_hwm_mib() -> float:
    line = next(x for x in Path("/proc/self/status").read_text().splitlines() if x.startswith("VmHWM:"))
    return int(line.split()[1]) / 1024


def reset_hwm() -> None:
    """Reset VmHWM to the current RSS (Linux: write 5 to clear_refs)."""
    Path("/proc/self/clear_refs").write_text("5")


def write_bytes() -> int:
    with open("/proc/self/io") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("write_bytes:"))


def child(method: str, shards_dir: str, out: str) -> dict:
    import lerobot.datasets.aggregate as aggregate

    from rhinovla_data.write.merge import merge_shards

    roots = sorted(Path(shards_dir).iterdir())
    if method == "lerobot":
        def link(src, dst, *, follow_symlinks=True):
            os.link(src, dst)
            return dst

        aggregate.shutil = type(shutil)("shutil_linking")
        aggregate.shutil.__dict__.update({**vars(shutil), "copy": link})
    reset_hwm()
    base, w0, t0 = vm_hwm_mib(), write_bytes(), time.perf_counter()
    if method == "ours":
        merge_shards(roots, Path(out), "rhinovla/merged")
    else:
        aggregate.aggregate_datasets([f"rhinovla/{p.name}" for p in roots], "rhinovla/merged", roots=roots, aggr_root=Path(out), concatenate_videos=False)
    seconds = time.perf_counter() - t0
    written, peak = write_bytes() - w0, vm_hwm_mib() - base
    return {"seconds": seconds, "written": written, "peak_above_mib": peak}


def run_child(method: str, shards_dir: Path, out: Path) -> dict:
    r = subprocess.run([sys.executable, __file__, "--child", method, str(shards_dir), str(out)], capture_output=True, text=True, cwd=ROOT)
    if r.returncode != 0:
        raise SystemExit(f"{method} failed:\n{r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def unlinked_bytes(root: Path) -> int:
    """Bytes of the output's files that are not hard links to a shard's (what the merge wrote)."""
    return sum(p.stat().st_size for p in root.rglob("*") if p.is_file() and p.stat().st_nlink == 1)


def check(out: Path, episodes: int) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("rhinovla/check", root=out, video_backend="pyav")
    assert ds.num_episodes == episodes, (out, ds.num_episodes, episodes)
    ds[len(ds) - 1]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--shards", type=int, nargs="+", default=[4, 16, 64])
    p.add_argument("--episodes-per-shard", type=int, default=2)
    p.add_argument("--frames", type=int, default=150)
    p.add_argument("--child", nargs=3, metavar=("METHOD", "SHARDS", "OUT"), help=argparse.SUPPRESS)
    p.add_argument("--results", default=str(ROOT / "bench" / "results" / "merge.md"))
    args = p.parse_args()
    if args.child:
        print(json.dumps(child(*args.child)))
        return

    from converters.agibot import convert
    from converters.fixtures.agibot import RawEpisode, write_raw_tree
    from rhinovla_data.write.shards import RunOptions

    rows = []
    with tempfile.TemporaryDirectory(prefix="rhinovla-bench-merge-") as tmp:
        tmp = Path(tmp)
        eps = [RawEpisode(7000 + i, n_frames=args.frames, height=96, width=128) for i in range(args.episodes_per_shard)]
        one = tmp / "one"
        convert(write_raw_tree(tmp / "raw", eps), one, options=RunOptions(progress=False))
        for n in args.shards:
            shards = tmp / f"shards{n}"
            for i in range(n):
                shutil.copytree(one, shards / f"shard-{i:05d}")
            row = {"shards": n, "episodes": n * args.episodes_per_shard, "frames": n * args.episodes_per_shard * args.frames}
            for method in ("ours", "lerobot"):
                out = tmp / f"{method}{n}"
                r = run_child(method, shards, out)
                r["output"] = unlinked_bytes(out)
                check(out, row["episodes"])
                row[method] = r
                shutil.rmtree(out)
            shutil.rmtree(shards)
            rows.append(row)
            print(json.dumps(row), flush=True)

    lines = [
        "# Merging finished shards: streaming merge vs lerobot's aggregate_datasets",
        "",
        f"`uv run python bench/merge.py --shards {' '.join(map(str, args.shards))} --episodes-per-shard {args.episodes_per_shard} "
        f"--frames {args.frames}` on {platform.machine()} / {platform.python_version()} ({os.cpu_count()} cores), "
        f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.",
        "Each shard: a finished dataset of the bench's AgiBot fixture (3 colour cameras stream-copied + head depth, 96x128).",
        "Both merges hard-link the shards' mp4s; written = the merge process's write_bytes; must write = the output's bytes",
        "that are not hard links; peak = VmHWM growth during the merge.",
        "",
        "| shards | episodes | ours s | lerobot s | speedup | ours written / must write | lerobot written / must write | ours peak +MiB | lerobot peak +MiB |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        o, lr = r["ours"], r["lerobot"]
        lines.append(
            f"| {r['shards']} | {r['episodes']} | {o['seconds']:.2f} | {lr['seconds']:.2f} | {lr['seconds'] / o['seconds']:.1f}x | "
            f"{o['written'] / o['output']:.2f} | {lr['written'] / lr['output']:.2f} | {o['peak_above_mib']:.0f} | {lr['peak_above_mib']:.0f} |"
        )
    first, last = rows[0], rows[-1]
    lines += [
        "",
        f"From {first['shards']} to {last['shards']} shards ({last['shards'] / first['shards']:.0f}x): ours "
        f"{last['ours']['seconds'] / first['ours']['seconds']:.1f}x the time, peak {first['ours']['peak_above_mib']:.0f} -> "
        f"{last['ours']['peak_above_mib']:.0f} MiB; lerobot {last['lerobot']['seconds'] / first['lerobot']['seconds']:.1f}x the time, "
        f"peak {first['lerobot']['peak_above_mib']:.0f} -> {last['lerobot']['peak_above_mib']:.0f} MiB.",
    ]
    Path(args.results).write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
