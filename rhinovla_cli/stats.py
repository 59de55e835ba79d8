"""`rhinovla-stats DATASET_DIR ...`: recompute the masked normalization statistics of datasets.

Streams the parquet files (exact quantiles, bounded memory; see rhinovla_data/check/stats.py) and
writes them into the sidecar meta/rhinovla.json and, mask-aware, into lerobot's meta/stats.json
(state and action), atomically (temp file + os.replace). With
--export-reference also writes meta/norm.json and meta/native72.yaml for the public RhinoVLA
reference trainer.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from rhinovla_cli.common import add_log_level, setup_logging, stops_on_signals
from rhinovla_cli.table import format_table
from rhinovla_data.contract.atomic import write_text_atomic
from rhinovla_data.contract.errors import RhinoVLAError
from rhinovla_data.contract.sidecar import EPISODES, SIDECAR, migrate_episodes, read_sidecar

EPILOG = """examples:
  rhinovla-stats out/g1
  rhinovla-stats out/g1 out/g1_dex --export-reference
  rhinovla-stats --export-reference --mix configs/mix.yaml --out out/reference   # one shared norm.json + trainer config
  rhinovla-stats out/old_dataset --migrate       # mask names of datasets written before the rename
  lerobot-edit-dataset --repo_id rhinovla/g1 --root out/g1 --new_root out/g1_cut --operation.type delete_episodes --operation.episode_indices "[0]"
  rhinovla-stats out/g1_cut --rebuild            # lerobot's edit tools drop meta/rhinovla.json: rebuild it

Exit status 0 only when every dataset's statistics were written."""


def recompute(root: Path, *, export_reference: bool = False, horizon: int = 30, image_size: int = 256, migrate: bool = False,
              rebuild: bool = False, robot: str | None = None) -> dict:
    """Recompute one dataset's stats into its sidecar; returns a summary row as a dict."""
    # pyarrow, and lerobot for --rebuild: imported only when a dataset is processed, so --help stays fast
    from rhinovla_data.tools.migrate import migrate_mask_names
    from rhinovla_data.tools.reference import export_dataset
    from rhinovla_data.check.stats import dataset_norm_stats, sidecar_stats, write_masked_lerobot_stats
    from rhinovla_data.write.writer import rebuild_sidecar

    root = Path(root)
    path = root / SIDECAR
    migrated = migrate_mask_names(root) if migrate else []
    moved = migrate and (root / SIDECAR).is_file() and migrate_episodes(root)  # rhinovla-sidecar/1: episodes out of the sidecar
    if rebuild:
        rebuild_sidecar(root, robot)
    sidecar = read_sidecar(root, rule="rhinovla-stats updates the sidecar of a converted dataset; convert it first")
    iid = sidecar.get("instance_id")
    if not isinstance(iid, int):
        raise RhinoVLAError(f"{path}: instance_id {iid!r} is not an integer")
    t0 = time.perf_counter()
    full = dataset_norm_stats(root)
    write_masked_lerobot_stats(root, full)  # lerobot's own meta/stats.json, mask-aware
    stats = sidecar_stats(full)
    seconds = time.perf_counter() - t0
    old = (sidecar.get("norm_stats") or {}).get(str(iid))
    sidecar.setdefault("norm_stats", {})[str(iid)] = stats
    # active slots follow the data too (a stale list would disagree with the stats)
    sidecar["active_state_slots"] = [d for d, n in enumerate(stats["state"]["count"]) if n]
    sidecar["active_action_slots"] = [d for d, n in enumerate(stats["action"]["count"]) if n]
    write_text_atomic(path, json.dumps(sidecar, indent=1))
    written = [SIDECAR, "meta/stats.json"] + ([f"{len(migrated)} files with renamed masks"] if migrated else []) + ([EPISODES] if moved else [])
    if export_reference:
        written += export_dataset(root, sidecar, stats, horizon=horizon, image_size=image_size)
    return {
        "dataset": str(root),
        "frames": max(stats["state"]["count"] + stats["action"]["count"] + [0]),
        "state slots": len(sidecar["active_state_slots"]),
        "action slots": len(sidecar["active_action_slots"]),
        "changed": "yes" if old != stats else "no",
        "seconds": f"{seconds:.2f}",
        "written": ", ".join(written),
    }


def _export_mix(args: argparse.Namespace) -> int:
    from rhinovla_cli.demos import build_demo
    from rhinovla_data.tools.reference import export_mixture
    from rhinovla_data.train.mixture import load_mixture

    if not args.export_reference or args.datasets:
        print("error: --mix goes with --export-reference and no DATASET_DIR", file=sys.stderr)
        return 2
    try:
        mix = load_mixture(args.mix, builder=build_demo, data_dir=args.data_dir)
        written = export_mixture(mix, Path(args.out), image_size=args.image_size)
    except RhinoVLAError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(format_table(["what", "file"], [[k, str(v)] for k, v in written.items()]))
    print(f"reference trainer: point its config at {written['config']} (datasets.vla_data); every dataset shares {written['norm']}")
    return 0


@stops_on_signals
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="rhinovla-stats", description=__doc__, epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("datasets", nargs="*", metavar="DATASET_DIR")
    p.add_argument("--mix", metavar="MIX.yaml", help="with --export-reference: export a whole mixture for the reference trainer "
                   "(ONE shared norm.json, a native72 mapping per dataset, the trainer's mixture config block)")
    p.add_argument("--out", metavar="DIR", default="out/reference", help="with --mix: where the export goes (default out/reference)")
    p.add_argument("--data-dir", default=None, help="with --mix: root of the mixture's relative dataset paths")
    p.add_argument("--migrate", action="store_true", help="rename the masks of a dataset written before SPEC 3's rename "
                   "(observation.state_mask / action_mask -> mask.state / mask.action) in every file, move a rhinovla-sidecar/1 "
                   "episode list into meta/rhinovla_episodes.jsonl, then recompute")
    p.add_argument("--rebuild", action="store_true", help="rebuild meta/rhinovla.json of a dataset edited by lerobot's tools "
                   "(delete episodes, split, merge drop it) from the data and the mapping recorded in meta/info.json")
    p.add_argument("--robot", metavar="NAME|FILE.yaml", help="with --rebuild: the mapping, when info.json records none")
    p.add_argument("--export-reference", action="store_true", help="also write meta/norm.json and meta/native72.yaml for the reference trainer")
    p.add_argument("--horizon", type=int, default=30, help="action_horizon written into the reference mapping (default 30)")
    p.add_argument("--image-size", type=int, default=256, help="image_size written into the reference mapping (default 256)")
    add_log_level(p, default="info")
    args = p.parse_args(argv)
    setup_logging(args.log_level, fmt="%(message)s")
    if args.mix:
        return _export_mix(args)
    if not args.datasets:
        p.error("give DATASET_DIR..., or --export-reference --mix MIX.yaml")
    rows, ok = [], True
    for d in args.datasets:
        try:
            rows.append(recompute(Path(d), export_reference=args.export_reference, horizon=args.horizon, image_size=args.image_size,
                                  migrate=args.migrate, rebuild=args.rebuild, robot=args.robot))
        except (RhinoVLAError, OSError) as err:
            print(f"error: {err}", file=sys.stderr)
            ok = False
    if rows:
        print(format_table(list(rows[0]), [list(r.values()) for r in rows]))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
