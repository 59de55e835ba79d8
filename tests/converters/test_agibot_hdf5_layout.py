"""HDF5 fields whose shape is not the layout the mapping reads, or longer than the episode (issue 29
sections 3 and 4).

- A (T, 14, 2) field was flattened to 28 columns and read as 14 joints (max error 6.25): every
  part the AgiBot mapping reads (arm joints, effectors, head, waist, the action parts, the base
  velocity) written with an extra axis must quarantine the episode (required entry) or mask the
  entry with a warning (optional one), naming field and shape; never be read.
- An 8e6-row timestamp beside a 12-row state was read whole (3 GB at real widths): the timestamp
  is capped by the state's rows, and every other per-frame field and index array by the
  episode's length, from the declared shapes before anything is read.
Raw inputs: converters/fixtures/agibot.py (AgiBot World Beta layout, its sources in its docstring).
"""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from converters.agibot import convert
from converters.fixtures.agibot import small_episode, write_raw_tree
from rhinovla_data.contract.mapping import robot_mappings
from rhinovla_data.write.shards import RunOptions

QUIET = RunOptions(progress=False)
H5 = "proprio_stats/327/{eid}/proprio_stats.h5"


def _required(field: str) -> bool:
    m = robot_mappings()["agibot_g1"]
    return any(e.required for e in (*m.state, *m.action) if any(s.field == field for s in e.sources))


FIELDS = [
    "state/joint/position", "state/effector/position", "state/head/position", "state/waist/position",
    "action/joint/position", "action/effector/position", "action/head/position", "action/waist/position", "action/robot/velocity",
]


def _rewrite(raw, eid: int, key: str, make) -> tuple[tuple, ...]:
    with h5py.File(raw / H5.format(eid=eid), "a") as f:
        old = f[key][()]
        del f[key]
        new = make(old)
        f.create_dataset(key, data=new) if isinstance(new, np.ndarray) else f.create_dataset(key, **new)
    return old.shape


@pytest.mark.parametrize("field", FIELDS)
@pytest.mark.parametrize("extra", [(2,), (1, 3)], ids=["pairs", "two more axes"])
def test_a_field_with_more_axes_than_frames_x_columns_is_never_flattened(tmp_path, field, extra):
    raw = write_raw_tree(tmp_path / "raw", [small_episode(9401), small_episode(9402)])
    shape = _rewrite(raw, 9402, field, lambda a: np.repeat(a.reshape(*a.shape, *([1] * len(extra))), int(np.prod(extra)), axis=-1).reshape(*a.shape, *extra))
    summary = convert(raw, tmp_path / "out", options=QUIET)
    new_shape = (*shape, *extra)
    why = f"field {field}: shape {new_shape} has {len(new_shape)} axes; the mapping reads columns of a (frames,) or (frames, columns) field"
    if _required(field):
        [q] = summary.quarantined
        assert q.episode == "task_327/episode_9402" and why in " ".join(q.reasons)
    else:
        assert summary.episodes == 2 and not summary.quarantined
        from rhinovla_data.contract.sidecar import read_sidecar

        warnings = [w for e in read_sidecar(tmp_path / "out", episodes=True)["episodes"] for w in e.get("warnings", [])]
        assert any(why in w and "masked" in w for w in warnings), warnings


def test_the_assembler_refuses_extra_axes_for_any_source():
    """The rule lives in write/assemble.py, shared by every converter (HDF5, parquet, TFRecord, bags)."""
    from rhinovla_data.write.assemble import assemble

    m = robot_mappings()["agibot_g1"]
    n = 6
    good = {s.field: np.zeros((n, 14)) for e in (*m.state, *m.action) for s in e.sources}
    for shape in [(n, 7, 2), (n, 14, 1), (n, 2, 7, 1)]:
        fields = {**good, "state/joint/position": np.zeros(shape)}
        _, problems = assemble(m, fields.get, n)
        assert any(f"shape {shape} has {len(shape)} axes" in p for p in problems), (shape, problems)


LONG = 8_000_000


def _long(old: np.ndarray) -> dict:
    """A dataset declaring LONG rows (chunked, nothing written: the file stays small, as in the attack)."""
    return {"shape": (LONG, *old.shape[1:]), "dtype": old.dtype, "chunks": True}


@pytest.mark.parametrize("key", ["timestamp", "state/joint/position", "state/head/position", "action/joint/position", "action/joint/index", "action/waist/index"])
def test_a_field_declaring_millions_of_rows_is_not_read(tmp_path, key):
    raw = write_raw_tree(tmp_path / "raw", [small_episode(9411), small_episode(9412)])
    _rewrite(raw, 9412, key, _long)
    summary = convert(raw, tmp_path / "out", options=QUIET)
    assert summary.episodes >= 1
    if key == "timestamp" or _required(key):
        text = " ".join(r for q in summary.quarantined for r in q.reasons)
        rows = f"declares {LONG} rows, the episode has 12 frames; not read" in text
        bytes_ = f"field {key}: declares shape ({LONG}," in text and "file can hold; not read" in text  # a wide one fails the byte cap first
        assert rows or bytes_, text
    else:  # an optional field is masked, a dense action's index array left unread: the reason is a warning
        from rhinovla_data.contract.sidecar import read_sidecar

        warnings = [w for e in read_sidecar(tmp_path / "out", episodes=True)["episodes"] for w in e.get("warnings", [])]
        assert any(f"declares {LONG} rows" in w or f"declares shape ({LONG}," in w for w in warnings), warnings


def _a2d_pair(root, layout: str):
    """Two A2D episodes (converters/fixtures/agibot.py), the second one's HDF5 file returned."""
    from converters.fixtures.agibot import A2DEpisode, write_a2d_episode

    for eid in (12052401, 12052402):
        write_a2d_episode(root, A2DEpisode(eid, h5_layout=layout, action_copy=False, subtasks=()))
    (h5,) = [p for p in root.rglob("aligned_joints.h5") if "12052402" in str(p)]
    return h5


def _null(f, key: str, frame: str | None) -> None:
    g = f[frame] if frame else f
    del g[key]
    g.create_dataset(key, data=h5py.Empty("f8"))


def _reshaped(f, key: str, frame: str | None) -> None:
    old = f[frame][key][()]
    del f[frame][key]
    f[frame].create_dataset(key, data=np.zeros(np.shape(old) + (2,)))


def _missing(f, key: str, frame: str | None) -> None:
    del f[frame][key]


MALFORMED = {  # fault -> (layouts, change, what the reason says)
    "no dataspace": (("arrays", "frames"), _null, "is an HDF5 dataset without a dataspace (h5py.Empty: no values); not read"),
    "a frame of another shape": (("frames",), _reshaped, "frame 3 has shape"),
    "a frame without the field": (("frames",), _missing, "frame 3 has no dataset"),
}


@pytest.mark.parametrize("field", ["state/joint/position", "action/robot/velocity"], ids=["required", "optional"])
@pytest.mark.parametrize("layout, fault", [(lay, k) for k, (lays, _, _) in MALFORMED.items() for lay in lays])
def test_a_malformed_hdf5_field_is_refused_by_name_never_a_crash(tmp_path, field, layout, fault):
    """Every member of the class, in both AgiBot HDF5 layouts: a required field quarantines its
    episode only, an optional one is masked with a warning; the reason names field, fault and rule."""
    _, change, says = MALFORMED[fault]
    root = tmp_path / "a2d"
    h5 = _a2d_pair(root, layout)
    with h5py.File(h5, "a") as f:
        change(f, field, "3" if layout == "frames" else None)  # frame 3 of one group per frame; the array itself
    summary = convert(root, tmp_path / "out", options=QUIET)
    assert _required("state/joint/position") and not _required("action/robot/velocity")
    reasons = [r for q in summary.quarantined for r in q.reasons]
    if field == "state/joint/position":
        [q] = summary.quarantined
        assert "12052402" in q.episode and summary.episodes == 1, q
        assert any(f"field {field}: {says}" in r and "(rule: " in r for r in reasons), reasons
    else:
        from rhinovla_data.contract.sidecar import read_sidecar

        assert summary.episodes == 2 and not summary.quarantined, reasons
        warnings = [w for e in read_sidecar(tmp_path / "out", episodes=True)["episodes"] for w in e.get("warnings", [])]
        assert any(f"field {field}: {says}" in w for w in warnings), warnings
        assert any(field in w and "masked" in w for w in warnings), warnings


@pytest.mark.parametrize("layout", ["arrays", "frames"])
def test_the_getter_reads_the_arrays_h5pys_high_level_api_reads(tmp_path, layout):
    """Every field of both AgiBot HDF5 layouts the getter serves (whole arrays; one group per
    frame, A2D) equals the high-level read."""
    from converters.agibot import _h5_getter
    from converters.fixtures.agibot import A2DEpisode, write_a2d_episode

    root = tmp_path / "a2d"
    write_a2d_episode(root, A2DEpisode(12052353, h5_layout=layout))
    (h5,) = root.rglob("*.h5")
    with h5py.File(h5, "r") as f:
        get = _h5_getter(f, {})[0]
        frames = sorted((k for k in f if k.isdigit()), key=int)
        fields = []
        (f[frames[0]] if frames else f).visititems(lambda n, o: fields.append(n) if isinstance(o, h5py.Dataset) else None)
        assert len(fields) >= 5
        for key in fields:
            want = np.stack([f[k][key][()] for k in frames]) if frames else f[key][()]
            got = get(key)
            assert got.dtype == want.dtype and got.shape == want.shape and got.tobytes() == want.tobytes(), key
