"""Rename features in place across every file of a LeRobot v3.0 dataset (the mask-name migration).

A feature name lives in five places: `meta/info.json` features, the data parquet columns and
the `huggingface` feature schema stored in their metadata, the per-episode stats columns of
`meta/episodes/*.parquet` (`stats/<name>/<stat>`), and `meta/stats.json`. Each file is rewritten
to a temp file and renamed over the old one (row groups, compression and metadata kept), so a
killed migration leaves every file either old or new: readers accept both names
(`contract.columns.resolve`) and running the migration again finishes it.
"""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from rhinovla_data.contract.atomic import staging_dir, write_json_atomic
from rhinovla_data.contract.columns import LEGACY_MASKS

HF_META = b"huggingface"


def _rename_parquet(path: Path, rename) -> bool:
    """Rewrite one parquet file with columns renamed by `rename(name) -> name`; False if nothing changed."""
    pf = pq.ParquetFile(path)
    names = pf.schema_arrow.names
    new = [rename(n) for n in names]
    if new == names:
        return False
    meta = dict(pf.schema_arrow.metadata or {})
    if HF_META in meta:
        doc = json.loads(meta[HF_META])
        feats = doc.get("info", {}).get("features", {})
        doc["info"]["features"] = {rename(k): v for k, v in feats.items()}
        meta[HF_META] = json.dumps(doc).encode()
    compression = pf.metadata.row_group(0).column(0).compression.lower() if pf.metadata.num_row_groups else "snappy"
    schema = pf.schema_arrow
    out_schema = pa.schema([schema.field(i).with_name(n) for i, n in enumerate(new)], metadata=meta)
    tmp = staging_dir(path, "migrate")
    with pq.ParquetWriter(tmp, out_schema, compression=compression) as w:
        for g in range(pf.metadata.num_row_groups):
            w.write_table(pa.Table.from_arrays(pf.read_row_group(g).columns, schema=out_schema))  # same types, new names
    tmp.replace(path)
    return True


def rename_features(root: str | Path, mapping: dict[str, str]) -> list[str]:
    """Rename features `old -> new` in every file of the dataset at `root`; returns the files rewritten."""
    root = Path(root)

    def column(name: str) -> str:
        if name in mapping:
            return mapping[name]
        if name.startswith("stats/"):  # meta/episodes: stats/<feature>/<stat>
            feature, _, stat = name[len("stats/"):].rpartition("/")
            if feature in mapping:
                return f"stats/{mapping[feature]}/{stat}"
        return name

    written = []
    for f in sorted((root / "data").glob("chunk-*/file-*.parquet")) + sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet")):
        if _rename_parquet(f, column):
            written.append(str(f.relative_to(root)))
    for name in ("meta/stats.json", "meta/info.json"):  # info.json last: it declares the features
        path = root / name
        if not path.is_file():
            continue
        doc = json.loads(path.read_text(encoding="utf-8"))
        block = doc["features"] if name.endswith("info.json") else doc
        if any(k in mapping for k in block):
            renamed = {mapping.get(k, k): v for k, v in block.items()}
            if name.endswith("info.json"):
                doc["features"] = renamed
            else:
                doc = renamed
            write_json_atomic(path, doc)
            written.append(name)
    return written


def migrate_mask_names(root: str | Path) -> list[str]:
    """`observation.state_mask` / `action_mask` -> `mask.state` / `mask.action` (SPEC section 3)."""
    return rename_features(root, LEGACY_MASKS)
