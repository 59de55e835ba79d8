"""`rhinovla-stats DATASET_DIR ...`: recompute the masked normalization statistics of datasets.

Streams the parquet files (exact quantiles, bounded memory; see rhinovla_data/write/stats.py) and
writes them into the sidecar meta/rhinovla.json atomically (temp file + os.replace). With
--export-reference also writes meta/norm.json and meta/native72.yaml for the public RhinoVLA
reference trainer.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

import yaml

from rhinovla_cli.table import format_table
from rhinovla_data.contract.atomic import write_text_atomic
from rhinovla_data.contract.errors import RhinoVLAError
from rhinovla_data.contract.sidecar import SIDECAR, read_sidecar
from rhinovla_data.tools.reference import reference_mapping, reference_norm
from rhinovla_data.write.stats import stream_norm_stats

NORM_JSON = "meta/norm.json"
MAPPING_YAML = "meta/native72.yaml"

EPILOG = """examples:
  rhinovla-stats out/g1
  rhinovla-stats out/g1 out/g1_dex --export-reference

Exit status 0 only when every dataset's statistics were written."""


def recompute(root: Path, *, export_reference: bool = False, horizon: int = 30, image_size: int = 256) -> dict:
    """Recompute one dataset's stats into its sidecar; returns a summary row as a dict."""
    root = Path(root)
    path = root / SIDECAR
    sidecar = read_sidecar(root, rule="rhinovla-stats updates the sidecar of a converted dataset; convert it first")
    iid = sidecar.get("instance_id")
    if not isinstance(iid, int):
        raise RhinoVLAError(f"{path}: instance_id {iid!r} is not an integer")
    t0 = time.perf_counter()
    stats = stream_norm_stats(root)
    seconds = time.perf_counter() - t0
    old = (sidecar.get("norm_stats") or {}).get(str(iid))
    sidecar.setdefault("norm_stats", {})[str(iid)] = stats
    # active slots follow the data too (a stale list would disagree with the stats)
    sidecar["active_state_slots"] = [d for d, n in enumerate(stats["state"]["count"]) if n]
    sidecar["active_action_slots"] = [d for d, n in enumerate(stats["action"]["count"]) if n]
    write_text_atomic(path, json.dumps(sidecar, indent=1))
    written = [SIDECAR]
    if export_reference:
        norm = reference_norm(stats, robot=str(sidecar.get("robot")), instance_id=iid, dataset=root.name)
        write_text_atomic(root / NORM_JSON, json.dumps(norm, indent=1))
        mapping = reference_mapping(sidecar, root, horizon=horizon, image_size=image_size)
        write_text_atomic(root / MAPPING_YAML, yaml.safe_dump(mapping, sort_keys=False))
        written += [NORM_JSON, MAPPING_YAML]
    return {
        "dataset": str(root),
        "frames": max(stats["state"]["count"] + stats["action"]["count"] + [0]),
        "state slots": len(sidecar["active_state_slots"]),
        "action slots": len(sidecar["active_action_slots"]),
        "changed": "yes" if old != stats else "no",
        "seconds": f"{seconds:.2f}",
        "written": ", ".join(written),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="rhinovla-stats", description=__doc__, epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("datasets", nargs="+", metavar="DATASET_DIR")
    p.add_argument("--export-reference", action="store_true", help=f"also write {NORM_JSON} and {MAPPING_YAML} for the reference trainer")
    p.add_argument("--horizon", type=int, default=30, help="action_horizon written into the reference mapping (default 30)")
    p.add_argument("--image-size", type=int, default=256, help="image_size written into the reference mapping (default 256)")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    rows, ok = [], True
    for d in args.datasets:
        try:
            rows.append(recompute(Path(d), export_reference=args.export_reference, horizon=args.horizon, image_size=args.image_size))
        except (RhinoVLAError, OSError) as err:
            print(f"error: {err}", file=sys.stderr)
            ok = False
    if rows:
        print(format_table(list(rows[0]), [list(r.values()) for r in rows]))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
