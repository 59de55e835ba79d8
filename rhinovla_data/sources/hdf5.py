"""HDF5 objects opened and read through h5py's low-level API.

`read(d)` is the array (or numpy scalar) h5py's `dataset[()]` gives, without the high-level
path's cost per call (Dataset wrappers, shape and dtype properties, selection parsing: ~0.15 ms
of 0.25). An AgiBot episode reads ~15 datasets; an A2D file of one group per frame, one dataset
per field and frame (thousands). h5py holds the GIL throughout, so that cost also stalls the
copy checks running beside the loader.
"""

from __future__ import annotations

import h5py  # imported where an HDF5 file is read (converters import this module there), not for --help
import numpy as np
from h5py import h5d, h5g, h5o, h5s

_PLAIN = frozenset("biuf")  # bool, integer (enums too), float: read as stored, no object conversion


def node(loc, path: str):
    """The object at `path` under `loc` (a file's or group's `.id`): a DatasetID, GroupID, ...;
    None when absent (what `h5py.Group.get` returns then)."""
    try:
        return h5o.open(loc, path.encode())
    except KeyError:
        return None


def is_dataset(obj) -> bool:
    return isinstance(obj, h5d.DatasetID)


def is_group(obj) -> bool:
    return isinstance(obj, h5g.GroupID)


def read(d, shape: tuple[int, ...] | None = None) -> np.ndarray | np.generic:
    """The whole dataset `d` (a DatasetID): equal to `h5py.Dataset(d)[()]`, value, shape and dtype.
    `shape`: `d.shape` when the caller has it (each query builds a dataspace: ~9 us)."""
    shape, dtype = shape if shape is not None else d.shape, d.dtype
    if shape is None or dtype.kind not in _PLAIN:
        return h5py.Dataset(d)[()]  # no dataspace (h5py.Empty), strings, compounds, HDF5 arrays, references
    out = np.empty(shape, dtype)
    if out.size:
        d.read(h5s.ALL, h5s.ALL, out)
    return out if out.ndim else out[()]
