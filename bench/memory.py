"""Peak memory of conversion and validation at 8, 64 and 256 episodes: it must not grow with the dataset.

    uv run python bench/memory.py                      # writes bench/results/memory.md
    uv run python bench/memory.py --sizes 8 64 256 --frames 150

Each measurement runs in a fresh process and reports its peak resident set (`ru_maxrss`, the
kernel's high-water mark of the whole process) and the peak of its anonymous memory (RssAnon of
/proc/self/status, sampled every 2 ms by a thread: the heap, without the file-backed pages of
mapped libraries and memory-mapped arrow files, which the kernel can drop). In the same run, the floor: a process that only
imports what conversion and validation import (torch, lerobot, PyAV, pyarrow) and does nothing.
Conversion is `converters.agibot.convert` (1 worker, in process) of a generated raw AgiBot tree
(3 rgb cameras + head depth, `--frames` frames of 96x128 per episode); validation is
`validate_dataset` on its output, in the default mode (what the --overwrite gate runs: the first
and last frame of every episode decoded by our own reader on a fixed pool, LeRobotDataset on a
sample of 3 episodes), with `decode_frames=False` and with `full=True` (every frame decoded,
every file hashed).
Also reported: the size of meta/rhinovla.json (constant: the per-episode entries live in
meta/rhinovla_episodes.jsonl, read line by line).
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _peak_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux


class AnonPeak:
    """The highest RssAnon (MiB) seen by a sampling thread while the block runs."""

    def __enter__(self) -> AnonPeak:
        import threading

        self.peak, self._stop = self.now(), threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.wait(0.002):
            self.peak = max(self.peak, self.now())

    def __exit__(self, *_exc) -> None:
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, self.now())

    @staticmethod
    def now() -> float:
        line = next(x for x in Path("/proc/self/status").read_text().splitlines() if x.startswith("RssAnon:"))
        return int(line.split()[1]) / 1024


def child(what: str, raw: str, out: str) -> dict:
    t0 = time.perf_counter()
    import av  # noqa: F401  (the floor imports what the others import)
    import lerobot.datasets.lerobot_dataset  # noqa: F401
    import pyarrow.parquet  # noqa: F401
    import torch  # noqa: F401

    from converters.agibot import convert
    from rhinovla_data.check.validate import validate_dataset
    from rhinovla_data.write.shards import RunOptions

    result: dict = {}
    with AnonPeak() as anon:
        if what == "convert":
            s = convert(raw, out, options=RunOptions(progress=False))
            result = {"episodes": s.episodes, "frames": s.frames}
        elif what in ("validate", "validate_full", "validate_nodecode"):
            r = validate_dataset(out, full=what == "validate_full", decode_frames=what != "validate_nodecode")
            assert r.ok, r.format()
            result = {"episodes": r.episodes, "frames": r.frames}
    return {**result, "peak_mib": _peak_mib(), "anon_mib": anon.peak, "seconds": time.perf_counter() - t0}


def run_child(what: str, raw: Path, out: Path) -> dict:
    r = subprocess.run([sys.executable, __file__, "--child", what, str(raw), str(out)], capture_output=True, text=True, cwd=ROOT)
    if r.returncode != 0:
        raise SystemExit(f"{what} failed:\n{r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sizes", type=int, nargs="+", default=[8, 64, 256])
    p.add_argument("--frames", type=int, default=150)
    p.add_argument("--child", nargs=3, metavar=("WHAT", "RAW", "OUT"), help=argparse.SUPPRESS)
    p.add_argument("--results", default=str(ROOT / "bench" / "results" / "memory.md"))
    args = p.parse_args()
    if args.child:
        print(json.dumps(child(*args.child)))
        return

    from converters.fixtures.agibot import RawEpisode, write_raw_tree
    from rhinovla_data.contract.sidecar import EPISODES, SIDECAR

    rows = []
    with tempfile.TemporaryDirectory(prefix="rhinovla-bench-memory-") as tmp:
        tmp = Path(tmp)
        floor = run_child("floor", tmp, tmp)
        for n in args.sizes:
            raw = write_raw_tree(tmp / f"raw{n}", [RawEpisode(7000 + i, n_frames=args.frames, height=96, width=128) for i in range(n)])
            out = tmp / f"out{n}"
            conv = run_child("convert", raw, out)
            val = run_child("validate", raw, out)
            nodecode = run_child("validate_nodecode", raw, out)
            full = run_child("validate_full", raw, out)
            rows.append({"episodes": n, "frames": conv["frames"], "convert": conv, "validate": val, "validate_nodecode": nodecode, "validate_full": full,
                         "sidecar_bytes": (out / SIDECAR).stat().st_size, "episodes_file_bytes": (out / EPISODES).stat().st_size})
            print(f"{n} episodes: convert {conv['peak_mib']:.0f} MiB, validate {val['peak_mib']:.0f} MiB, full {full['peak_mib']:.0f} MiB", flush=True)

    first, last = rows[0], rows[-1]
    lines = [
        "# Peak memory of conversion and validation vs dataset size",
        "",
        f"`uv run python bench/memory.py --sizes {' '.join(map(str, args.sizes))} --frames {args.frames}` on "
        f"{platform.machine()} / {platform.python_version()}, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.",
        "One fresh process per cell; each cell: peak RSS (`ru_maxrss`) / peak anonymous memory (RssAnon, sampled). "
        f"Floor: the same imports, no work: **{floor['peak_mib']:.0f} / {floor['anon_mib']:.0f} MiB**.",
        "",
        "| episodes | frames | convert MiB | validate MiB | validate --no-decode MiB | validate --full MiB | meta/rhinovla.json bytes | meta/rhinovla_episodes.jsonl bytes |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        cells = " | ".join(f"{r[k]['peak_mib']:.0f} / {r[k]['anon_mib']:.0f}" for k in ("convert", "validate", "validate_nodecode", "validate_full"))
        lines.append(f"| {r['episodes']} | {r['frames']} | {cells} | {r['sidecar_bytes']} | {r['episodes_file_bytes']} |")
    if len(rows) > 2:
        mid = rows[-2]
        lines += ["", f"Growth from {mid['episodes']} to {last['episodes']} episodes ({last['episodes'] / mid['episodes']:.0f}x the data), "
                  "peak RSS / peak anonymous: " + ", ".join(
                      f"{name} {last[k]['peak_mib'] - mid[k]['peak_mib']:+.0f} / {last[k]['anon_mib'] - mid[k]['anon_mib']:+.0f} MiB"
                      for name, k in (("convert", "convert"), ("validate", "validate"), ("validate --no-decode", "validate_nodecode"),
                                      ("validate --full", "validate_full"))) + "."]
    lines += [
        "",
        f"Growth from {first['episodes']} to {last['episodes']} episodes ({last['episodes'] / first['episodes']:.0f}x the data): "
        f"convert {last['convert']['peak_mib'] - first['convert']['peak_mib']:+.0f} MiB, "
        f"validate {last['validate']['peak_mib'] - first['validate']['peak_mib']:+.0f} MiB, "
        f"validate --no-decode {last['validate_nodecode']['peak_mib'] - first['validate_nodecode']['peak_mib']:+.0f} MiB, "
        f"validate --full {last['validate_full']['peak_mib'] - first['validate_full']['peak_mib']:+.0f} MiB; "
        f"above the import floor at {last['episodes']} episodes: convert {last['convert']['peak_mib'] - floor['peak_mib']:+.0f} MiB, "
        f"validate {last['validate']['peak_mib'] - floor['peak_mib']:+.0f} MiB.",
        f"The sidecar stays {first['sidecar_bytes']} -> {last['sidecar_bytes']} bytes; the per-episode entries "
        "(a few hundred bytes each) are on disk in the episodes file and streamed line by line.",
        "Seconds per cell (imports included): " + "; ".join(
            f"{r['episodes']} ep: convert {r['convert']['seconds']:.1f}, validate {r['validate']['seconds']:.1f}, full {r['validate_full']['seconds']:.1f}"
            for r in rows) + ".",
    ]
    Path(args.results).write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
