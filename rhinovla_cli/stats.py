"""`rhinovla-stats DATASET_DIR ...`: recompute the masked normalization statistics of datasets.

Streams the parquet files (exact quantiles, bounded memory; see rhinovla_data/check/stats.py) and
writes them into the sidecar meta/rhinovla.json and, mask-aware, into lerobot's meta/stats.json
and the per-episode statistics of meta/episodes (state and action), atomically (temp file +
os.replace). With --export-reference also writes,
under --out, the public RhinoVLA reference trainer's copy of each dataset (what its lerobot
0.5.1 opens: no lerobot 0.6 language columns, a valid_chunk_start column, sub-tasks in
meta/episode_segments.parquet, videos hard-linked) with its meta/norm.json and meta/native72.yaml.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from rhinovla_cli.common import add_log_level, add_repo_id, dataset_dirs, setup_logging, stops_on_signals
from rhinovla_cli.table import format_table
from rhinovla_data.contract.atomic import write_text_atomic
from rhinovla_data.contract.errors import RhinoVLAError
from rhinovla_data.contract.sidecar import EPISODES, SIDECAR, migrate_episodes, read_sidecar

EPILOG = """examples:
  rhinovla-stats out/g1
  rhinovla-stats --repo-id rhinovla/g1                           # $HF_LEROBOT_HOME/rhinovla/g1
  rhinovla-stats out/g1 out/g1_dex --export-reference --out out/reference   # out/reference/g1/, out/reference/g1_dex/
  rhinovla-stats --export-reference --mix configs/mix.yaml --out out/reference   # one shared norm.json + trainer config
  rhinovla-stats --export-reference --mix configs/mix.yaml --leave-out-unusable  # without datasets shorter than the horizon
  rhinovla-stats out/old_dataset --migrate       # mask names of datasets written before the rename
  lerobot-edit-dataset --repo_id rhinovla/g1 --root out/g1 --new_root out/g1_cut --operation.type delete_episodes --operation.episode_indices "[0]"
  rhinovla-stats out/g1_cut --rebuild            # lerobot's edit tools drop meta/rhinovla.json: rebuild it

Exit status 0 only when every dataset's statistics (and export) were written; 1 when one failed;
2 for usage errors: a DATASET_DIR that does not exist, an export the reference trainer would
refuse (no valid chunk start at the horizon, a delta mixture of different slot sets)."""


def recompute(root: Path, *, export_reference: bool = False, horizon: int = 30, image_size: int = 256, migrate: bool = False,
              rebuild: bool = False, robot: str | None = None, out: Path = Path("out/reference")) -> dict:
    """Recompute one dataset's stats into its sidecar; returns a summary row as a dict."""
    # pyarrow, and lerobot for --rebuild: imported only when a dataset is processed, so --help stays fast
    from rhinovla_data.tools.migrate import migrate_mask_names
    from rhinovla_data.tools.reference import export_dataset
    from rhinovla_data.check.stats import dataset_norm_stats, sidecar_stats, write_masked_lerobot_stats
    from rhinovla_data.write.episode_stats import refresh_episode_stats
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
    episodes = refresh_episode_stats(root)  # meta/episodes state / action stats mask-aware (datasets written before they were)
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
    written = [SIDECAR, "meta/stats.json", f"meta/episodes ({episodes} episodes' stats)"] + ([f"{len(migrated)} files with renamed masks"] if migrated else []) + ([EPISODES] if moved else [])
    if export_reference:
        written += export_dataset(root, sidecar, stats, Path(out) / root.name, horizon=horizon, image_size=image_size)
    _seal(root, rebuilt=rebuild, rewrote_data=migrate)  # an export writes a copy under --out, not into DATASET_DIR
    return {
        "dataset": str(root),
        "frames": max(stats["state"]["count"] + stats["action"]["count"] + [0]),
        "state slots": len(sidecar["active_state_slots"]),
        "action slots": len(sidecar["active_action_slots"]),
        "changed": "yes" if old != stats else "no",
        "seconds": f"{seconds:.2f}",
        "written": ", ".join(written),
    }


def _seal(root: Path, *, rebuilt: bool, rewrote_data: bool) -> None:
    """Last: keep the integrity manifest current with what this command wrote (contract/manifest.py).
    --rebuild writes a whole one (a lerobot edit dropped it); otherwise the files it rewrote are
    re-hashed and the rest keep their recorded hashes (an earlier edit elsewhere stays visible)."""
    from rhinovla_data.contract.manifest import refresh_manifest, write_manifest

    if rebuilt:
        write_manifest(root)
    else:
        refresh_manifest(root, ["data", "meta"] if rewrote_data else ["meta"])  # the sidecar, stats.json, meta/episodes' stats


def _export_mix(args: argparse.Namespace) -> int:
    from rhinovla_cli.demos import build_demo
    from rhinovla_data.tools.reference import export_mixture
    from rhinovla_data.train.mixture import load_mixture

    if not args.export_reference or args.datasets:
        print("error: --mix goes with --export-reference and no DATASET_DIR", file=sys.stderr)
        return 2
    try:
        mix = load_mixture(args.mix, builder=build_demo, data_dir=args.data_dir)
        written = export_mixture(mix, Path(args.out), image_size=args.image_size, leave_out_unusable=args.leave_out_unusable,
                                 action_type=args.action_type)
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
    add_repo_id(p)
    p.add_argument("--mix", metavar="MIX.yaml", help="with --export-reference: export a whole mixture for the reference trainer "
                   "(ONE shared norm.json, a native72 mapping per dataset, the trainer's mixture config block)")
    p.add_argument("--out", metavar="DIR", default="out/reference", help="with --export-reference: where the export goes, one "
                   "folder per dataset (default out/reference)")
    p.add_argument("--leave-out-unusable", action="store_true", help="with --mix: leave out datasets without a valid chunk start "
                   "at the mixture's horizon (refused otherwise: the reference trainer stops on them)")
    # rhinovla_data.tools.reference.ACTION_TYPES (not imported here: --help stays fast)
    p.add_argument("--action-type", choices=("absolute_joint_position", "delta_from_current_state"), default="absolute_joint_position", help="with --mix: the trainer's action_type "
                   "(default absolute_joint_position; delta_from_current_state needs datasets of the same slot sets)")
    p.add_argument("--data-dir", default=None, help="with --mix: root of the mixture's relative dataset paths")
    p.add_argument("--migrate", action="store_true", help="rename the masks of a dataset written before SPEC 3's rename "
                   "(observation.state_mask / action_mask -> mask.state / mask.action) in every file, move a rhinovla-sidecar/1 "
                   "episode list into meta/rhinovla_episodes.jsonl, then recompute")
    p.add_argument("--rebuild", action="store_true", help="rebuild meta/rhinovla.json of a dataset edited by lerobot's tools "
                   "(delete episodes, split, merge drop it) from the data and the mapping recorded in meta/info.json")
    p.add_argument("--robot", metavar="NAME|FILE.yaml", help="with --rebuild: the mapping, when info.json records none")
    p.add_argument("--export-reference", action="store_true", help="also write a copy for the reference trainer under --out (what its lerobot 0.5.1 opens, with meta/norm.json and meta/native72.yaml)")
    p.add_argument("--horizon", type=int, default=30, help="action_horizon written into the reference mapping (default 30)")
    p.add_argument("--image-size", type=int, default=256, help="image_size written into the reference mapping (default 256)")
    add_log_level(p, default="info")
    args = p.parse_args(argv)
    setup_logging(args.log_level, fmt="%(message)s")
    if args.mix:
        if args.repo_id:
            p.error("--mix names its datasets in the mixture file, not with --repo-id")
        return _export_mix(args)
    try:
        dirs = dataset_dirs(args)
    except RhinoVLAError as err:
        p.error(str(err))
    if not dirs:
        p.error("give DATASET_DIR... or --repo-id USER/NAME, or --export-reference --mix MIX.yaml")
    missing = [d for d in dirs if not Path(d).is_dir()]
    if missing:  # a usage error, as in rhinovla-validate: nothing to compute
        for d in missing:
            print(f"error: {d}: no such directory", file=sys.stderr)
        return 2
    names = [Path(d).name for d in dirs]
    if args.export_reference and len(set(names)) < len(names):
        p.error(f"--export-reference writes --out/NAME per dataset; these share a name: {sorted({n for n in names if names.count(n) > 1})}")
    from rhinovla_data.tools.reference import ExportError

    rows, code = [], 0
    for d in dirs:
        try:
            rows.append(recompute(Path(d), export_reference=args.export_reference, horizon=args.horizon, image_size=args.image_size,
                                  migrate=args.migrate, rebuild=args.rebuild, robot=args.robot, out=Path(args.out)))
        except ExportError as err:
            print(f"error: {err}", file=sys.stderr)
            code = max(code, 2)
        except (RhinoVLAError, OSError) as err:
            print(f"error: {err}", file=sys.stderr)
            code = max(code, 1)
    if rows:
        print(format_table(list(rows[0]), [list(r.values()) for r in rows]))
    return code


if __name__ == "__main__":
    sys.exit(main())
