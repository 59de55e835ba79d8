"""AgiBot HDF5 episode reads: h5py's low-level API (rhinovla_data/sources/hdf5.py) against its high-level one.

    uv run python bench/hdf5.py                  # writes bench/results/hdf5.md
    uv run python bench/hdf5.py --frames 554 --repeats 9

Two generated layouts (converters/fixtures/agibot.py, taken from the real files it names):
AgiBot World Beta's proprio_stats.h5 (one whole array per field) and A2D's aligned_joints.h5 of
one group per frame (one dataset per field and frame). For each, best of --repeats, one process:
  high-level  every field the agibot_g1 mapping reads, through h5py's `file.get(path)[()]` (per
              frame and stacked, for the frame groups): what the loader did before
  low-level   the same fields through sources/hdf5.py (`node` + `read`): what it does now
  load        converters.agibot.load_episode: the reads, the row caps and the slot mapping
  floor       the file's bytes read whole (os.read): no HDF5 at all
All arrays of the two reads are compared (equal, or the bench stops). h5py holds the GIL for all
of it, so in a conversion this time also stalls the copy checks beside the loader.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
import timeit
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def best(fn, repeats: int) -> float:
    fn()
    return min(timeit.repeat(fn, number=1, repeat=repeats))


def fields(mapping) -> list[str]:
    return list(dict.fromkeys(["timestamp", *(s.field for e in (*mapping.state, *mapping.action) for s in e.sources),
                               *(s.index_field for e in mapping.action for s in e.sources if s.index_field)]))


def high_level(h5: Path, keys: list[str]) -> dict:
    import h5py

    out = {}
    with h5py.File(h5, "r") as f:
        frames = sorted((k for k in f if k.isdigit()), key=int)
        for k in keys:
            if frames:
                rows = [f[fr].get(k) for fr in frames]
                if all(isinstance(r, h5py.Dataset) for r in rows):
                    out[k] = np.stack([r[()] for r in rows])
            elif isinstance(node := f.get(k), h5py.Dataset):
                out[k] = node[()]
    return out


def low_level(h5: Path, keys: list[str]) -> dict:
    import h5py

    from rhinovla_data.sources import hdf5

    out = {}
    with h5py.File(h5, "r") as f:
        groups = [hdf5.node(f.id, k) for k in sorted((k for k in f if k.isdigit()), key=int)]
        for k in keys:
            if groups:
                rows = [hdf5.node(g, k) for g in groups]
                if all(hdf5.is_dataset(r) for r in rows):
                    out[k] = np.stack([hdf5.read(r) for r in rows])
            elif hdf5.is_dataset(node := hdf5.node(f.id, k)):
                out[k] = hdf5.read(node)
    return out


def floor(h5: Path) -> int:
    fd = os.open(h5, os.O_RDONLY)
    try:
        return len(os.read(fd, os.fstat(fd).st_size))
    finally:
        os.close(fd)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300, help="frames per episode (a real A2D episode: 554)")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "hdf5.md"))
    a = ap.parse_args()

    from converters import agibot
    from converters.fixtures import agibot as fx

    mapping = agibot.get_robot_mapping("agibot_g1", agibot.NAME)
    keys = fields(mapping)
    load0 = os.getloadavg()[0]
    rows = []
    with tempfile.TemporaryDirectory(prefix="rhinovla-bench-hdf5-") as tmp:
        for layout in ("arrays", "frames"):
            root = Path(tmp) / layout
            fx.write_a2d_episode(root, fx.A2DEpisode(12052353, n_frames=a.frames, h5_layout=layout, subtasks=()))
            (h5,) = root.rglob("*.h5")
            hi, lo = high_level(h5, keys), low_level(h5, keys)
            if hi.keys() != lo.keys() or any(hi[k].dtype != lo[k].dtype or hi[k].tobytes() != lo[k].tobytes() for k in hi):
                raise SystemExit(f"{layout}: the low-level reads differ from h5py's high-level ones")
            refs, _ = agibot.discover(root, None, None)
            t = {
                "high-level": best(lambda h5=h5: high_level(h5, keys), a.repeats),
                "low-level": best(lambda h5=h5: low_level(h5, keys), a.repeats),
                "load": best(lambda root=root, ref=refs[0]: agibot.load_episode(str(root), ref, mapping), a.repeats),
                "floor": best(lambda h5=h5: floor(h5), a.repeats),
            }
            datasets = len(hi) * (a.frames if layout == "frames" else 1)
            rows.append((layout, len(hi), datasets, h5.stat().st_size, t))
            print(layout, {k: f"{v * 1e3:.2f} ms" for k, v in t.items()}, flush=True)

    names = {"arrays": "whole arrays (AgiBot World Beta proprio_stats.h5)", "frames": "one group per frame (A2D aligned_joints.h5)"}
    lines = [
        "# AgiBot HDF5 episode reads",
        "",
        (f"`uv run python bench/hdf5.py --frames {a.frames} --repeats {a.repeats}` ({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; "
         f"{os.cpu_count()} cores, load average {load0:.1f}; Python {sys.version.split()[0]})."),
        (f"One generated A2D episode of {a.frames} frames per layout (converters/fixtures/agibot.py); the {len(keys)} fields the agibot_g1 "
         "mapping reads (those present). Best of the repeats, in ms. Both reads give the same arrays (checked)."),
        "",
        "| layout | fields | datasets read | file KB | h5py high-level | ours (low-level) | high / ours | load_episode | floor (file bytes) | ours / floor |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for layout, n, datasets, size, t in rows:
        lines.append(f"| {names[layout]} | {n} | {datasets:,} | {size / 1024:.0f} | {t['high-level'] * 1e3:.2f} | {t['low-level'] * 1e3:.2f} | "
                     f"{t['high-level'] / t['low-level']:.2f}x | {t['load'] * 1e3:.2f} | {t['floor'] * 1e3:.3f} | {t['low-level'] / t['floor']:.0f}x |")
    lines += ["", ("h5py holds the GIL through every read (high- or low-level), so in a conversion this time also stalls the copy checks "
                   "running beside the loader (bench/results/pipeline.md).")]
    Path(a.out).write_text("\n".join(lines) + "\n", encoding="utf-8")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
