"""Real bags nobody here wrote (../shared/data/real, each folder's PROVENANCE.md), converted with
mappings written in tests/converters/data/ as a new user would, through the CLI; every slot value
is checked against the source messages read independently with rosbags (max abs error).

- prismax_airbot_mcap: three bare ROS 2 .mcap files (no metadata.yaml), JointState at ~50 Hz; the
  *_lead topics are malformed CDR (masked, the action derived from the next follow state).
- cdrr_ros2_db3: a ROS 2 sqlite3 bag without stored message definitions, std_msgs/Int32 without
  headers (log time), 7 recorder stalls of 1.5-2.0 s: split into 8 episodes, never spliced.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import pyarrow.parquet as pq

from rhinovla_cli.convert import main as convert_main
from rhinovla_data.contract.schema import slot_space
from rhinovla_data.contract.sidecar import read_sidecar
from rhinovla_data.check.validate import validate_dataset

S = slot_space()
DATA = Path(__file__).resolve().parent / "data"
ARM_NAMES = ["shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll", "gripper"]
TOL_NS = 50_000_000  # the converter's default --tolerance-ms


def _episodes(out: Path) -> dict[int, dict[str, np.ndarray]]:
    """The contract columns per episode_index, read from the dataset's parquet files with pyarrow
    (lerobot's torch-formatted reader takes minutes on 10^4 rows; the validator checks the layout)."""
    cols = ("episode_index", "observation.state", "action", "mask.action")
    tables = [pq.read_table(f, columns=list(cols)) for f in sorted((out / "data").rglob("*.parquet"))]
    data = {c: np.concatenate([np.stack(t.column(c).to_numpy(zero_copy_only=False)) if c != "episode_index"
                               else t.column(c).to_numpy() for t in tables]) for c in cols}
    return {int(e): {c: v[data["episode_index"] == e] for c, v in data.items()} for e in np.unique(data["episode_index"])}


def _read(bag: Path, topics: list[str], header: bool) -> dict[str, list[tuple[int, object]]]:
    """(stamp ns, message) per topic, with rosbags alone (header.stamp or log time)."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    out: dict[str, list] = {t: [] for t in topics}
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as r:
        for c, log_ns, raw in r.messages(connections=[c for c in r.connections if c.topic in topics]):
            m = r.deserialize(raw, c.msgtype)
            ns = m.header.stamp.sec * 10**9 + m.header.stamp.nanosec if header else log_ns
            out[c.topic].append((int(ns), m))
    return out


def _nearest(s: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Index of the stamp of sorted `s` nearest each time of `g` (a tie goes to the earlier one)."""
    after = np.clip(np.searchsorted(s, g), 1, len(s) - 1)
    before = after - 1
    return np.where(np.abs(s[after] - g) < np.abs(g - s[before]), after, before)


def _nearest_grid(stamps: dict[str, np.ndarray], fps: int, lo: int, hi: int) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Nearest alignment over [lo, hi], written here from the README's rule and independent of
    rhinovla_data.sources.ros: a grid at `fps` from the latest first to the earliest last stamp,
    the frames where every topic has a message within tolerance, and per topic the index of the
    message each kept frame shows."""
    assert all((np.diff(s) >= 0).all() for s in stamps.values())
    inside = {t: s[(s >= lo) & (s <= hi)] for t, s in stamps.items()}
    start = max(int(s.min()) for s in inside.values())
    end = min(int(s.max()) for s in inside.values())
    n = int((end - start) * fps // 10**9) + 1
    grid = start + np.round(np.arange(n) * 1e9 / fps).astype(np.int64)
    grid = grid[grid <= end]
    picks = {t: _nearest(s, grid) for t, s in stamps.items()}
    ok = np.logical_and.reduce([np.abs(stamps[t][i] - grid) <= TOL_NS for t, i in picks.items()])
    return grid[ok], {t: i[ok] for t, i in picks.items()}


def _convert(src: Path, out: Path, mapping: str, task: str) -> tuple[Path, Path, int]:
    """The command a new user runs: rhinovla-convert rosbag SRC --mapping MAP --task TEXT --out OUT."""
    rc = convert_main(["rosbag", str(src), "--mapping", str(DATA / mapping), "--task", task, "--out", str(out), "--quiet"])
    return src, out, rc


def _written(converted: tuple[Path, Path, int]) -> list[dict]:
    """The sidecar episodes of a conversion that exited 0 and whose dataset validates."""
    _, out, rc = converted
    assert rc == 0
    report = validate_dataset(out)
    assert report.ok, report.format()
    return read_sidecar(out, episodes=True)["episodes"]


@pytest.fixture(scope="module")
def prismax(real_data, tmp_path_factory):
    return _convert(real_data / "prismax_airbot_mcap", tmp_path_factory.mktemp("prismax") / "out", "prismax_airbot.yaml", "assemble a work station")


def test_prismax_bare_mcap_files_convert_and_validate(prismax):
    eps = _written(prismax)
    assert sorted(e["source"] for e in eps) == ["0", "100", "50"]
    for e in eps:
        lead = [w for w in e["warnings"] if "_lead/joint_states message 0: does not decode as sensor_msgs/msg/JointState" in w]
        assert len(lead) == 2 and all("CDR message size mismatch" in w and "the action derived from the next state" in w for w in lead)
        assert e["metadata"]["dropped_frames"] == 0


def test_prismax_slots_are_the_follow_messages(prismax):
    src, out, _ = prismax
    by_index = _episodes(out)
    side = read_sidecar(out, episodes=True)
    topics = {side_: f"/robot/arm_{side_}_follow/joint_states" for side_ in ("left", "right")}
    worst = 0.0
    for e in side["episodes"]:
        msgs = _read(src / f"{e['source']}.mcap", list(topics.values()), header=True)
        stamps = {t: np.array([s for s, _ in v], np.int64) for t, v in msgs.items()}
        kept, picks = _nearest_grid(stamps, 30, -(2**62), 2**62)
        a = by_index[e["episode_index"]]
        assert len(kept) == e["length"] == len(a["observation.state"])
        for arm, side_ in ((0, "left"), (1, "right")):
            t = topics[side_]
            rows = [dict(zip(msgs[t][i][1].name, msgs[t][i][1].position, strict=True)) for i in picks[t]]
            joints = np.array([[r[n] for n in ARM_NAMES] for r in rows])
            closed = 1.0 - np.array([r["gripper_finger"] for r in rows]) / 0.07
            cols = [S.index(f"arm{arm}_joint{j}") for j in range(6)]
            g = S.index(f"gripper_{arm}")
            worst = max(worst, float(np.abs(a["observation.state"][:, cols] - joints).max()),
                        float(np.abs(a["observation.state"][:, g] - closed).max()))
            # the lead topics do not decode: action[t] = state[t+1], the last frame masked
            np.testing.assert_array_equal(a["action"][:-1, cols + [g]], a["observation.state"][1:, cols + [g]])
            assert a["mask.action"][:-1, cols + [g]].all() and not a["mask.action"][-1].any()
    print(f"prismax max slot error {worst:.3g}")
    assert worst < 1e-6, worst  # float32 storage of float64 radians


@pytest.fixture(scope="module")
def cdrr(real_data, tmp_path_factory):
    return _convert(real_data / "cdrr_ros2_db3", tmp_path_factory.mktemp("cdrr") / "out", "cdrr_rehab.yaml", "follow the reference trajectory")


def test_cdrr_sqlite3_bag_is_split_at_its_gaps(cdrr):
    eps = _written(cdrr)
    assert [e["source"] for e in eps] == [f"cdrr_2025_01_12/segment_{k:02d}" for k in range(8)]
    assert all(e["metadata"]["segment"]["count"] == 8 for e in eps)
    assert "split at 7 gap(s) longer than --max-gap-ms 500 (longest 1.97 s)" in eps[0]["warnings"][0]
    # segments are disjoint and ordered; the time between them is a recorder stall (> 1.4 s)
    bounds = [(e["metadata"]["segment"]["start_ns"], e["metadata"]["segment"]["end_ns"]) for e in eps]
    assert all(b1 < a2 and (a2 - b1) > 1.4e9 for (_, b1), (a2, _) in zip(bounds, bounds[1:]))


def test_cdrr_slots_are_the_messages_of_each_segment(cdrr):
    src, out, _ = cdrr
    by_index = _episodes(out)
    side = read_sidecar(out, episodes=True)
    msgs = _read(src / "cdrr_2025_01_12", ["/mes_pos", "/ref_pos"], header=False)
    stamps = {t: np.array([s for s, _ in v], np.int64) for t, v in msgs.items()}
    worst, frames = 0.0, 0
    for e in side["episodes"]:
        seg = e["metadata"]["segment"]
        kept, picks = _nearest_grid(stamps, 10, seg["start_ns"], seg["end_ns"])
        a = by_index[e["episode_index"]]
        assert len(kept) == e["length"]
        # no two consecutive frames are further apart than the gap limit: nothing spliced across a gap
        assert np.diff(kept).max(initial=0) <= 500e6
        col = S.index("arm0_joint0")
        mes = np.array([msgs["/mes_pos"][i][1].data for i in picks["/mes_pos"]]) / 1000.0
        ref = np.array([msgs["/ref_pos"][i][1].data for i in picks["/ref_pos"]]) / 1000.0
        worst = max(worst, float(np.abs(a["observation.state"][:, col] - mes).max()), float(np.abs(a["action"][:, col] - ref).max()))
        frames += len(kept)
    assert frames == 1968
    print(f"cdrr max slot error {worst:.3g}")
    assert worst < 1e-6, worst
