"""Loader benchmark: our MixtureDataset vs plain LeRobotDataset, same DataLoader, same indices.

    uv run python bench/loader.py                      # writes bench/results/loader.md
    uv run python bench/loader.py --batches 20 --data-dir /tmp/rhinovla-data --out /tmp/loader.md

Both sides read the 3-dataset demo mixture of configs/mix.yaml (built on first use) through a
torch DataLoader with the same batch size, workers, MixtureSampler seed and the same shared
post-processing (normalize, loss mask/weights, cv2 resize to image_size, prompt, collate); only
the reading differs: plain `LeRobotDataset(..., delta_timestamps=...)[i]` vs ours (numpy
columns in memory + PyAV decode of just the requested frames from kept-open containers).
Every batch of both runs is hashed and the hashes must be equal (identical content), or the
bench fails. Samples/s is measured after `--warmup` batches; latency is the wait for each batch.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from rhinovla_cli.demos import build_demo  # noqa: E402
from rhinovla_data.sources.media import video_backend  # noqa: E402
from rhinovla_data.train.loader import LeRobotMixtureDataset, MixtureDataset, collate  # noqa: E402
from rhinovla_data.train.mixture import load_mixture  # noqa: E402
from rhinovla_data.train.sampler import MixtureSampler  # noqa: E402


def digest(batch: dict) -> str:
    h = hashlib.sha256()
    for k in sorted(batch):
        v = batch[k]
        if k == "images":
            for key in sorted(v):
                h.update(key.encode())
                h.update(v[key].contiguous().numpy().tobytes())
        elif isinstance(v, torch.Tensor):
            h.update(k.encode())
            h.update(v.contiguous().numpy().tobytes())
        else:
            h.update(repr(v).encode())
    return h.hexdigest()


def run(ds, mix, args) -> dict:
    n = (args.warmup + args.batches) * args.batch_size
    sampler = MixtureSampler(mix.sizes, mix.alpha, [d.weight for d in mix.datasets], seed=args.seed, num_samples=n)
    loader = DataLoader(ds, batch_size=args.batch_size, sampler=sampler, num_workers=args.workers, collate_fn=collate)
    waits, hashes = [], []
    last = time.perf_counter()
    for batch in loader:
        waits.append(time.perf_counter() - last)
        hashes.append(digest(batch))
        last = time.perf_counter()  # exclude our hashing from the next wait
    measured = waits[args.warmup:]
    busy = sum(measured)  # wall time spent waiting for the measured batches
    return {
        "samples_per_s": len(measured) * args.batch_size / busy,
        "p50_ms": 1000 * statistics.median(measured),
        "p95_ms": 1000 * float(np.percentile(measured, 95)),
        "first_batch_s": waits[0],
        "hashes": hashes,
    }


def machine_facts() -> list[str]:
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import av
    import lerobot

    return [
        f"CPU: {cpu}, {os.cpu_count()} logical cores visible; load average at start {os.getloadavg()[0]:.1f}",
        f"{platform.system()} {platform.release()}, Python {platform.python_version()}, torch {torch.__version__}, "
        f"lerobot {getattr(lerobot, '__version__', '?')}, PyAV {av.__version__}, numpy {np.__version__}",
        f"lerobot video backend: {video_backend()} (torchcodec needs system FFmpeg libraries)",
    ]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--mix", default=str(REPO / "configs" / "mix.yaml"))
    p.add_argument("--data-dir", default=None, help="where the demo datasets live / are built (default: a temp dir)")
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--batches", type=int, default=30, help="measured batches per loader")
    p.add_argument("--warmup", type=int, default=3, help="batches not measured (worker start-up, first opens)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--views", nargs="+", default=None, help="override the mixture's views (e.g. add head_depth)")
    p.add_argument("--no-like-for-like", action="store_true", help="skip the second run that decodes every video feature on both sides")
    p.add_argument("--out", default=str(REPO / "bench" / "results" / "loader.md"))
    args = p.parse_args(argv)
    facts = machine_facts()
    tmp = None
    data_dir = args.data_dir
    if data_dir is None:
        tmp = tempfile.TemporaryDirectory(prefix="rhinovla-bench-")
        data_dir = tmp.name
    overrides = {"views": args.views} if args.views else None
    mix = load_mixture(args.mix, builder=build_demo, data_dir=data_dir, overrides=overrides)
    configs = [("as configured", mix)]
    every = list(dict.fromkeys(k for d in mix.datasets for k in d.view_map))
    if not args.no_like_for_like and set(every) != set(mix.views):
        configs.append(("every video feature (like-for-like decoding)", load_mixture(args.mix, data_dir=data_dir, overrides={"views": every})))

    sections, ok = [], True
    for title, m in configs:
        print(f"[{title}] mixture: {[d.name for d in m.datasets]} sizes {m.sizes}, views {list(m.views)}, "
              f"H={m.horizon}, image {m.image_size}", flush=True)
        results = {}
        for name, make in (("ours (MixtureDataset)", lambda m=m: MixtureDataset(m)), ("baseline (LeRobotDataset)", lambda m=m: LeRobotMixtureDataset(m))):
            results[name] = r = run(make(), m, args)
            print(f"  {name}: {r['samples_per_s']:.1f} samples/s, p50 {r['p50_ms']:.1f} ms, p95 {r['p95_ms']:.1f} ms", flush=True)
        ours, base = results["ours (MixtureDataset)"], results["baseline (LeRobotDataset)"]
        identical = ours["hashes"] == base["hashes"]
        ok &= identical
        ratio = ours["samples_per_s"] / base["samples_per_s"]
        print(f"  ratio {ratio:.2f}x, identical {identical}", flush=True)
        sections += [
            f"## Views: {title}",
            "",
            f"{len(m.views)} views: {', '.join(v.removeprefix('observation.images.') for v in m.views)}.",
            "",
            "| loader | samples/s | p50 batch latency (ms) | p95 batch latency (ms) | first batch (s) |",
            "|---|---|---|---|---|",
            *[f"| {k} | {r['samples_per_s']:.1f} | {r['p50_ms']:.1f} | {r['p95_ms']:.1f} | {r['first_batch_s']:.2f} |" for k, r in results.items()],
            "",
            f"Throughput ratio ours / baseline: **{ratio:.2f}x** (target >= 2x); p50 latency ratio baseline / ours: "
            f"{base['p50_ms'] / ours['p50_ms']:.2f}x. Identical content: {'yes' if identical else 'NO'} "
            f"(sha256 of every collated batch, {len(ours['hashes'])} batches, compared pairwise).",
            "",
        ]
    load_end = os.getloadavg()[0]
    cmd = "uv run python bench/loader.py " + " ".join(argv if argv is not None else sys.argv[1:])
    lines = [
        "# Loader benchmark",
        "",
        f"Command: `{cmd.strip()}`",
        "",
        f"Mixture: {len(mix.datasets)} demo datasets of `configs/mix.yaml` ({', '.join(f'{d.name} N={d.samples}' for d in mix.datasets)}; "
        f"source frames 64x80), horizon {mix.horizon}, image_size {mix.image_size}, batch {args.batch_size}, "
        f"{args.workers} DataLoader workers, {args.batches} measured batches after {args.warmup} warm-up batches, "
        f"MixtureSampler seed {args.seed}. Both loaders run in this one process, one after the other.",
        "",
        "Machine:",
        *[f"- {f}" for f in facts],
        f"- load average at end {load_end:.1f} (the machine is shared; other jobs inflate both sides' latencies)",
        "",
        *sections,
        "Both sides share the DataLoader, sampler, post-processing (normalize, masks, cv2 resize, prompt) and",
        "collate; the difference is reading. The baseline's `LeRobotDataset.__getitem__` decodes every video",
        "feature of the dataset whatever the mixture asks for (in the first table also `head_depth`), opens each",
        "mp4 anew per sample (with a thread pool per sample) and gathers the 30-step action chunk from the Arrow",
        "table; ours slices in-memory numpy columns and decodes only the requested views from kept-open PyAV",
        "containers (one decoder thread each), with lerobot's seek and nearest-frame choice. The second table",
        "decodes the same streams on both sides, so it isolates that part of the gain.",
    ]
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out}")
    if tmp is not None:
        tmp.cleanup()
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
