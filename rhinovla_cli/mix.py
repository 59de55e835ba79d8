"""`rhinovla-mix MIX.yaml`: check a training mixture and show how it will be sampled.

Loads and validates the mixture file (every problem at once), builds its missing `demo:`
datasets on first use (rhinovla_cli.demos), then either prints the sampling plan (--dry-run,
--json) or also opens every dataset with the training loader and draws a few batches.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from rhinovla_cli.common import add_log_level, error_text, setup_logging, stops_on_signals, whole
from rhinovla_cli.demos import build_demo
from rhinovla_cli.table import format_table
from rhinovla_data.contract.errors import RhinoVLAError
from rhinovla_data.train.mixture import DATA_DIR_ENV, Mixture, load_mixture

EPILOG = f"""examples:
  rhinovla-mix configs/mix.yaml --dry-run
  rhinovla-mix configs/mix.yaml --json
  rhinovla-mix configs/mix.yaml --data-dir /tmp/rhinovla-data --batches 4

Relative dataset paths resolve under --data-dir, else ${DATA_DIR_ENV}, else the file's data_dir.
Exit status 0 when the mixture is valid (and, without --dry-run, its batches load); 2 when not."""


def plan_rows(mix: Mixture, epoch_samples: int | None = None) -> list[list[object]]:
    p = mix.probabilities()
    epoch = epoch_samples or sum(mix.sizes)
    return [
        [d.name, d.robot, d.instance_id, d.samples, f"{d.weight:g}", f"{pi:.4f}", f"{pi * epoch:.1f}", str(d.root)]
        for d, pi in zip(mix.datasets, p, strict=True)
    ]


def plan_json(mix: Mixture) -> dict:
    p = mix.probabilities()
    return {
        "datasets": [{"name": d.name, "root": str(d.root), "samples": d.samples, "p": float(pi)} for d, pi in zip(mix.datasets, p, strict=True)],
        "alpha": mix.alpha,
    }


def _draw(mix: Mixture, batches: int, batch_size: int, workers: int) -> list[list[object]]:
    from torch.utils.data import DataLoader

    from rhinovla_data.train.loader import MixtureDataset, collate
    from rhinovla_data.train.sampler import MixtureSampler

    ds = MixtureDataset(mix)
    sampler = MixtureSampler(mix.sizes, mix.alpha, [d.weight for d in mix.datasets], seed=mix.seed, num_samples=batches * batch_size)
    loader = DataLoader(ds, batch_size=batch_size, sampler=sampler, num_workers=workers, collate_fn=collate)
    rows, t0 = [], time.perf_counter()
    for i, b in enumerate(loader):
        shapes = ", ".join(f"{k.removeprefix('observation.images.')} {tuple(v.shape)}" for k, v in b["images"].items())
        rows.append([i, tuple(b["state"].shape), tuple(b["actions"].shape), int(b["view_mask"].sum()), shapes, f"{time.perf_counter() - t0:.2f}"])
    return rows


@stops_on_signals
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="rhinovla-mix", description=__doc__, epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("mix", metavar="MIX.yaml")
    p.add_argument("--dry-run", action="store_true", help="print N_i, p_i and expected samples per epoch, load nothing else")
    p.add_argument("--json", action="store_true", help='print {"datasets": [{name, root, samples, p}], "alpha"} and exit')
    p.add_argument("--data-dir", default=None, help=f"root of relative dataset paths (default ${DATA_DIR_ENV} or the file's data_dir)")
    p.add_argument("--epoch-samples", type=whole(1), default=None, help="samples per epoch for the expected counts (default sum N_i)")
    p.add_argument("--batches", type=whole(1), default=2, help="batches to draw without --dry-run (default 2)")
    p.add_argument("--batch-size", type=whole(1), default=8)
    p.add_argument("--workers", type=whole(0), default=0)
    add_log_level(p, default="info")
    args = p.parse_args(argv)
    setup_logging(args.log_level, fmt="%(message)s")
    import datasets

    datasets.disable_progress_bars()  # demo builds would print one bar per episode
    try:
        mix = load_mixture(args.mix, builder=build_demo, data_dir=args.data_dir)
    except RhinoVLAError as err:
        print(f"error: {error_text(err)}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(plan_json(mix), indent=1))
        return 0
    epoch = args.epoch_samples or sum(mix.sizes)
    print(f"mixture {args.mix}: {len(mix.datasets)} datasets, alpha {mix.alpha:g}, horizon {mix.horizon}, "
          f"image {mix.image_size}x{mix.image_size}, views {', '.join(v.removeprefix('observation.images.') for v in mix.views)}, "
          f"missing_view {mix.missing_view}, epoch {epoch} samples")
    print(format_table(["dataset", "robot", "instance", "N_i", "weight", "p_i", "expected/epoch", "root"], plan_rows(mix, epoch)))
    if args.dry_run:
        return 0
    try:
        rows = _draw(mix, args.batches, args.batch_size, args.workers)
    except RhinoVLAError as err:
        print(f"error: {error_text(err)}", file=sys.stderr)
        return 2
    print(format_table(["batch", "state", "actions", "views present", "images", "seconds"], rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
