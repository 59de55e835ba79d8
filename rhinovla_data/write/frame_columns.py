"""Add or replace per-frame columns in every data file of a finished LeRobot v3.0 dataset.

Used for lerobot's language columns (write/language.py); `with_columns` / `without_columns` /
`write_by_episode` also build the reference trainer's copy (tools/reference_copy.py). Files are
rewritten one row group per episode, as lerobot writes them, each to a temp file renamed over the old one; the `huggingface` schema metadata that
`datasets` stored is kept and extended; info.json declares the new features last.
"""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from rhinovla_data.contract.atomic import staging_dir, write_json_atomic


def set_frame_columns(root: str | Path, columns, features: dict[str, dict]) -> None:
    """Add or replace per-frame columns in every data file and declare them in info.json.

    `columns(table) -> {name: array of table.num_rows}` is called per data file. Files are
    rewritten one row group per episode (as lerobot writes them) via a temp file renamed over
    the old one; info.json is written last.
    """
    root = Path(root)
    for f in sorted((root / "data").glob("chunk-*/file-*.parquet")):
        table = pq.read_table(f)
        write_by_episode(with_columns(table, columns(table)), f)
    info_path = root / "meta" / "info.json"
    info = json.loads(info_path.read_text(encoding="utf-8"))
    info["features"].update(features)
    write_json_atomic(info_path, info)


def with_columns(table: pa.Table, new: dict[str, pa.Array]) -> pa.Table:
    """`table` with `new` columns added last (replacing any of the same name), declared in its `huggingface` metadata."""
    keep = [n for n in table.column_names if n not in new]
    out = pa.Table.from_arrays([table.column(n) for n in keep] + list(new.values()), names=keep + list(new))
    return out.replace_schema_metadata(hf_metadata(table.schema.metadata, out.schema, list(new)))


def without_columns(table: pa.Table, names: list[str]) -> pa.Table:
    """`table` without the columns `names` (absent ones ignored), dropped from its `huggingface` metadata too."""
    gone = [n for n in names if n in table.column_names]
    out = table.drop_columns(gone)
    meta = table.schema.metadata
    if not gone or not meta or b"huggingface" not in meta:
        return out
    doc = json.loads(meta[b"huggingface"])
    feats = doc.get("info", {}).get("features", {})
    for n in gone:
        feats.pop(n, None)
    return out.replace_schema_metadata({**meta, b"huggingface": json.dumps(doc).encode()})


def hf_metadata(meta: dict | None, schema: pa.Schema, new: list[str]) -> dict | None:
    """The file's `huggingface` schema metadata (written by datasets) with the new columns' features
    added (`datasets.Features.from_arrow_schema(...).to_dict()`, restated in write/lerobot_format.hf_feature)."""
    from rhinovla_data.write.lerobot_format import hf_feature

    if not meta or b"huggingface" not in meta:
        return meta
    doc = json.loads(meta[b"huggingface"])
    feats = doc.setdefault("info", {}).setdefault("features", {})
    feats.update({n: hf_feature(schema.field(n).type) for n in new})
    return {**meta, b"huggingface": json.dumps(doc).encode()}


def write_by_episode(table: pa.Table, path: Path) -> None:
    """One row group per episode (as lerobot writes them), via a temp file renamed over `path`."""
    ep = table.column("episode_index").to_pylist()
    starts = [i for i in range(len(ep)) if i == 0 or ep[i] != ep[i - 1]] + [len(ep)]
    tmp = staging_dir(path, "columns")
    with pq.ParquetWriter(tmp, table.schema, compression="snappy", use_dictionary=True) as w:
        for a, b in zip(starts[:-1], starts[1:], strict=True):
            w.write_table(table.slice(a, b - a))
    tmp.replace(path)
