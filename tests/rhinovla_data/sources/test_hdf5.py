"""rhinovla_data.sources.hdf5: the low-level reads give what h5py's high-level `dataset[()]` and
`group.get(path)` give, for every kind of dataset an HDF5 file can hold (generated with h5py
itself: every dtype family and byte order, scalar, empty and null dataspaces, chunked,
compressed, unallocated, resizable, n-D), and paths that are absent, through a dataset, or dangling."""

from __future__ import annotations

import h5py
import numpy as np

from rhinovla_data.sources import hdf5

RNG = np.random.default_rng(27)
NUMERIC = ["?", "i1", "u1", "<i2", ">i2", "<u4", ">i8", "<u8", "<f2", ">f4", "<f8", ">f8"]


def _data(dtype: str, shape: tuple[int, ...]) -> np.ndarray:
    if dtype == "?":
        return RNG.random(shape) < 0.5
    dt = np.dtype(dtype)
    if dt.kind == "f":
        out = RNG.normal(0, 1e3, shape).astype(dt)
        if out.size:
            out.flat[0] = np.nan
        return out
    info = np.iinfo(dt)
    return RNG.integers(info.min, info.max, shape, dtype=dt.newbyteorder("="), endpoint=True).astype(dt)


def _write(f: h5py.File) -> list[str]:
    names = []
    for dt in NUMERIC:
        for shape in [(), (0,), (7,), (5, 3), (4, 0), (3, 2, 4)]:
            name = f"plain/{dt}/{'x'.join(map(str, shape)) or 'scalar'}"
            f.create_dataset(name, data=_data(dt, shape), dtype=np.dtype(dt))
            names.append(name)
    f.create_dataset("layout/chunked_gzip", data=_data("<f8", (40, 6)), chunks=(7, 2), compression="gzip", shuffle=True)
    f.create_dataset("layout/unallocated_fill", shape=(9, 2), dtype="i4", fillvalue=-3)
    f.create_dataset("layout/resizable", data=_data("<f4", (6, 2)), maxshape=(None, 2), chunks=(2, 2))
    part = f.create_dataset("layout/partly_written", shape=(10,), dtype="<u2", chunks=(3,), fillvalue=11)
    part[4:6] = [1, 2]
    f.create_dataset("other/null", data=h5py.Empty("f8"))
    f.create_dataset("other/fixed_bytes", data=np.array([b"ab", b"cde"]))
    f.create_dataset("other/vlen_str", data=["joint", "gripper"], dtype=h5py.string_dtype())
    f.create_dataset("other/scalar_str", data="left_arm", dtype=h5py.string_dtype())
    f.create_dataset("other/enum", data=np.array([0, 1, 1], "i1"), dtype=h5py.enum_dtype({"OPEN": 0, "SHUT": 1}, basetype="i1"))
    f.create_dataset("other/compound", data=np.array([(1, 2.5), (3, -1.0)], dtype=[("id", "<i4"), ("v", ">f8")]))
    f.create_dataset("other/hdf5_array", shape=(3,), dtype=np.dtype(("<f4", (2,))))  # h5py reads it as (3, 2)
    f.create_dataset("other/complex", data=np.array([1 + 2j, -3j]))
    return names + [f"layout/{k}" for k in f["layout"]] + [f"other/{k}" for k in f["other"]]


def _same(got, want) -> bool:
    if isinstance(want, h5py.Empty):
        return isinstance(got, h5py.Empty) and got.dtype == want.dtype
    if type(got) is not type(want) or np.asarray(got).dtype != np.asarray(want).dtype or np.shape(got) != np.shape(want):
        return False
    if np.asarray(want).dtype.hasobject:
        return np.asarray(got).tolist() == np.asarray(want).tolist()
    return np.asarray(got).tobytes() == np.asarray(want).tobytes()  # NaN and -0.0 compared bit for bit


def test_read_is_h5pys_whole_dataset_read_for_every_kind_of_dataset(tmp_path):
    path = tmp_path / "kinds.h5"
    with h5py.File(path, "w") as f:
        names = _write(f)
    assert len(names) > 70
    with h5py.File(path, "r") as f:
        for name in names:
            d = hdf5.node(f.id, name)
            assert hdf5.is_dataset(d) and not hdf5.is_group(d), name
            want, got = f[name][()], hdf5.read(d)
            assert _same(got, want), f"{name}: {got!r} != h5py's {want!r}"


def test_node_is_what_group_get_finds_and_none_where_it_finds_nothing(tmp_path):
    path = tmp_path / "links.h5"
    with h5py.File(path, "w") as f:
        f["state/joint/position"] = np.zeros((3, 14))
        f["0/timestamp"] = 5
        f["dangling"] = h5py.SoftLink("/nowhere")
        f["alias"] = h5py.SoftLink("/state/joint")
    with h5py.File(path, "r") as f:
        for p in ["state/joint/position", "state", "state/joint", "0", "0/timestamp", "alias/position", "alias",
                  "missing", "state/missing", "state/joint/position/below", "dangling", "0/timestamp/x"]:
            want, got = f.get(p), hdf5.node(f.id, p)
            assert (got is None) == (want is None), p
            if want is not None:
                assert hdf5.is_dataset(got) == isinstance(want, h5py.Dataset), p
                assert hdf5.is_group(got) == isinstance(want, h5py.Group), p
