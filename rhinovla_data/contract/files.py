"""The files of a LeRobot v3.0 dataset: data parquet discovery and (T, D) vector columns (legacy mask names read too)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pyarrow.compute as pc
import pyarrow.parquet as pq

from rhinovla_data.contract.columns import resolve


def data_files(root: Path) -> list[Path]:
    files = sorted((Path(root) / "data").glob("chunk-*/file-*.parquet"))
    if not files:
        raise FileNotFoundError(f"{root}/data: no parquet files")
    return files


def flat_column(col) -> np.ndarray:
    """A fixed-size list column -> (n, D) numpy."""
    flat = pc.list_flatten(col).to_numpy(zero_copy_only=False)
    return flat.reshape(len(col), -1) if len(col) else flat.reshape(0, 0)


_flat = flat_column


def flat_vectors(table, columns: list[str]) -> dict[str, np.ndarray]:
    """{column: (n, D) array} of fixed-size list columns of an arrow table (legacy mask names read too)."""
    names = resolve(columns, table.column_names)
    return {c: _flat(table.column(names[c])) for c in columns}


def _names(f: Path, columns: list[str]) -> dict[str, str]:
    """Column to read for each wanted column of file `f` (legacy mask names resolved)."""
    return resolve(columns, pq.ParquetFile(f).schema_arrow.names)


def read_vector_columns(root: Path, columns: list[str]) -> dict[str, np.ndarray]:
    """Read (T, D) arrays of fixed-length list columns from a LeRobot v3.0 dataset's data files."""
    parts: dict[str, list[np.ndarray]] = {c: [] for c in columns}
    for f in data_files(root):
        names = _names(f, columns)
        table = pq.read_table(f, columns=list(names.values()))
        for c in columns:
            parts[c].append(_flat(table.column(names[c])))
    return {c: np.concatenate([p for p in parts[c] if p.size] or [np.zeros((0, 0))]) for c in columns}


def iter_vector_batches(root: Path, columns: list[str], batch_rows: int = 65536) -> Iterator[tuple[Path, int, dict[str, np.ndarray]]]:
    """(file, first row in file, {column: (n, D) array}) per record batch; bounded memory."""
    for f in data_files(root):
        for row, cols in vector_batches(f, columns, batch_rows):
            yield f, row, cols


def vector_batches(f: Path, columns: list[str], batch_rows: int = 65536) -> Iterator[tuple[int, dict[str, np.ndarray]]]:
    """(first row, {column: (n, D) array in the column's value type}) per record batch of one data file."""
    row = 0
    names = _names(f, columns)
    for batch in pq.ParquetFile(f).iter_batches(batch_size=batch_rows, columns=list(names.values())):
        yield row, {c: _flat(batch.column(names[c])) for c in columns}
        row += batch.num_rows
