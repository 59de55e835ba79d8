"""The REAL LeRobot samples of ../shared/data/real (issue 26), converted with mappings written in
tests/converters/data/real/ as a new user would (each says where every value comes from), then
validated, and every written slot checked against its source column (max abs error), computed
here with the mapping's formula written out independently of rhinovla_data.contract.units.

    bi_so101_cloth_v21         v2.1, {chunk_index} templates, video_info, [3, H, W], mpeg4, servo ticks,
                               recorded at ~18.5 Hz while declaring 20; videos only for episodes 0-2
    piper_act_v30              v3.0, lerobot's -100..100 / 0..100 normalization, two views declared, absent
    lfs_pointers_humanoid_v21  a clone without git-lfs: refused with the fix
    lerobot_v30_so101          v3.0 in radians (tests/converters/test_lerobot_family.py), drafted here
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from rhinovla_cli.convert import main as convert_main
from rhinovla_data.contract.sidecar import read_sidecar
from rhinovla_data.sources.lerobot import LeRobotSource
from rhinovla_data.check.validate import validate_dataset

REAL = Path(__file__).resolve().parents[3] / "shared" / "data" / "real"
MAPPINGS = Path(__file__).parent / "data" / "real"


def _need(name: str) -> Path:
    path = REAL / name
    if not (path / "meta" / "info.json").is_file():
        pytest.skip(f"{path} not present")
    return path


def _output(out: Path) -> dict[int, dict[str, np.ndarray]]:
    """Source episode index -> the written episode's columns."""
    t = pq.read_table(sorted((out / "data").glob("*/*.parquet"))).to_pandas().sort_values("index")
    side = read_sidecar(out, episodes=True)
    by_out = {e["episode_index"]: e["metadata"]["episode_index"] for e in side["episodes"]}
    res = {}
    for e, rows in t.groupby("episode_index"):
        res[by_out[int(e)]] = {k: np.stack(rows[k].to_numpy()) for k in ("observation.state", "mask.state", "action", "mask.action")}
    return res


def _source(root: Path) -> dict[int, dict[str, np.ndarray]]:
    with LeRobotSource(root) as src:
        names = {f: src.column_names(f) for f in ("observation.state", "action")}
        out = {}
        for ep in src.episodes:
            cols = src.episode_columns(ep)
            out[ep.index] = {f"{f}.{n}": np.asarray(cols[f], np.float64)[:, i] for f in names for i, n in enumerate(names[f])}
        return out


def _max_error(written: dict, source: dict, expect: dict[str, dict[int, tuple[str, callable]]]) -> float:
    """Max |written slot - formula(source column)| over every episode written, every mapped slot;
    also checks that exactly the mapped slots are unmasked."""
    worst = 0.0
    for ep, w in written.items():
        for kind, slots in expect.items():
            values, mask = w[kind], w[f"mask.{'state' if kind == 'observation.state' else 'action'}"]
            assert mask.all(0).nonzero()[0].tolist() == sorted(slots), (ep, kind)
            for slot, (column, formula) in slots.items():
                worst = max(worst, float(np.abs(values[:, slot] - formula(source[ep][column])).max()))
    return worst


def _ticks(zero: float):
    return lambda x: (x - zero) * 2 * math.pi / 4095


CLOTH_LEFT = dict(zip(range(0, 5), zip([f"arm2_j{i}" for i in range(1, 6)], [2005.5, 2063.5, 2022.5, 2003.0, 2047.5], strict=True), strict=True))
CLOTH_RIGHT = dict(zip(range(7, 12), zip([f"arm1_j{i}" for i in range(1, 6)], [2110.0, 2030.0, 2008.0, 2012.0, 2047.5], strict=True), strict=True))


def _cloth_expect() -> dict:
    out = {}
    for kind, field in (("observation.state", "observation.state"), ("action", "action")):
        out[kind] = {s: (f"{field}.{col}", _ticks(z)) for s, (col, z) in {**CLOTH_LEFT, **CLOTH_RIGHT}.items()}
    return out


def test_bi_so101_cloth_v21_converts_with_its_quirks(tmp_path, capsys):
    src = _need("bi_so101_cloth_v21")
    out = tmp_path / "cloth"
    code = convert_main(["lerobot", str(src), "--robot", str(MAPPINGS / "bi_so101_cloth.yaml"), "--out", str(out), "--quiet"])
    assert code == 0
    assert validate_dataset(out).ok
    side = read_sidecar(out, episodes=True)
    assert [e["metadata"]["episode_index"] for e in side["episodes"]] == [0, 1, 2]
    assert [e["length"] for e in side["episodes"]] == [348, 280, 274]
    q = json.loads((out / "meta" / "quarantine.json").read_text())
    assert q["count"] == 22  # videos of episodes 3-24 are not in the sample: named, per episode
    assert all("file not found: observation.images.cam1 of episode" in e["reasons"][0] for e in q["episodes"])
    timing = side["episodes"][0]["metadata"]["recorded_timing"]
    assert 18.4 < timing["measured_fps"] < 18.7 and timing["declared_fps"] == 20 and timing["resampled"] is False
    assert any("recorded at 18.54 Hz" in w and "re-timed" in w for w in side["episodes"][0]["warnings"])
    feats = json.loads((out / "meta" / "info.json").read_text())["features"]
    for key in ("observation.images.left_wrist_rgb", "observation.images.right_wrist_rgb"):
        assert feats[key]["shape"] == [224, 224, 3] and feats[key]["info"]["video.codec"] == "mpeg4"
        assert feats[key]["info"]["rhinovla.stream_copied"] is True
    err = _max_error(_output(out), _source(src), _cloth_expect())
    assert err < 1e-5, err
    print(f"bi_so101_cloth_v21: 3 episodes / 902 frames written, max slot error {err:.2e}")


@pytest.mark.slow
def test_bi_so101_cloth_v21_resampled_onto_its_declared_grid(tmp_path):
    src = _need("bi_so101_cloth_v21")
    out = tmp_path / "cloth"
    code = convert_main(["lerobot", str(src), "--robot", str(MAPPINGS / "bi_so101_cloth.yaml"), "--out", str(out), "--quiet",
                         "--episodes", "0", "--resample"])
    assert code == 0 and validate_dataset(out).ok
    ep = read_sidecar(out, episodes=True)["episodes"][0]
    assert ep["length"] == 375 and ep["metadata"]["recorded_timing"]["frames"] == 375
    t = pq.read_table(src / "data/chunk-000/episode_000000.parquet").column("timestamp").to_numpy()
    rows = np.abs(np.arange(375)[:, None] / 20 - (t - t[0])[None, :]).argmin(1)
    source = {0: {k: v[rows] for k, v in _source(src)[0].items()}}
    assert _max_error(_output(out), source, _cloth_expect()) < 1e-5


PIPER_STATE = {0: (-2.6179, 2.6179), 1: (0.0, 3.14), 2: (-2.967, 0.0), 3: (-1.745, 1.745), 4: (-1.22, 1.22)}
PIPER_ACTION = {0: "shoulder_pan.pos", 1: "shoulder_lift.pos", 2: "elbow_flex.pos", 4: "wrist_flex.pos"}


def _norm(lo: float, hi: float):
    return lambda x: lo + (x + 100.0) / 200.0 * (hi - lo)


def test_piper_act_v30_converts_without_its_absent_views(tmp_path, capsys):
    src = _need("piper_act_v30")
    out = tmp_path / "piper"
    assert convert_main(["lerobot", str(src), "--robot", str(MAPPINGS / "piper_act.yaml"), "--out", str(out), "--quiet"]) == 0
    err_text = capsys.readouterr().err
    for view in ("front_rgb", "wrist_rgb"):
        assert sum(f"optional view observation.images.{view}" in line and "in none of the 55 episode(s)" in line for line in err_text.splitlines()) == 1
    assert validate_dataset(out).ok
    side = read_sidecar(out, episodes=True)
    assert len(side["episodes"]) == 55 and sum(e["length"] for e in side["episodes"]) == 13331
    assert not [k for k in json.loads((out / "meta" / "info.json").read_text())["features"] if k.startswith("observation.images.")]
    expect = {
        "observation.state": {**{s: (f"observation.state.joint_{s + 1}.pos", _norm(*PIPER_STATE[s])) for s in range(5)},
                              14: ("observation.state.gripper.pos", lambda x: 1.0 - x / 100.0)},
        "action": {**{s: (f"action.{c}", _norm(*PIPER_STATE[s])) for s, c in PIPER_ACTION.items()},
                   14: ("action.gripper.pos", lambda x: 1.0 - x / 100.0)},
    }
    err = _max_error(_output(out), _source(src), expect)
    assert err < 1e-5, err
    print(f"piper_act_v30: 55 episodes / 13331 frames written, max slot error {err:.2e}")


def test_lfs_pointer_clone_is_refused_with_the_lfs_message(tmp_path, capsys):
    src = _need("lfs_pointers_humanoid_v21")
    mapping = tmp_path / "humanoid.yaml"
    mapping.write_text(
        "robot: lfs_humanoid\ninstance_id: 93\nconverter: lerobot\nslot_schema_version: 1\nfps: 30\n"
        "state:\n  - {name: left_arm, sources: [{field: observation.state, names: [left_arm_joint_1_rad, left_arm_joint_2_rad]}], "
        "slots: [arm0_joint0, arm0_joint1], unit: rad}\naction: []\nviews: []\n"
    )
    out = tmp_path / "out"
    assert convert_main(["lerobot", str(src), "--robot", str(mapping), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "7 file(s) are Git LFS pointer files, not their content" in err
    assert "meta/tasks.jsonl" in err or "(3 more)" in err
    assert "git lfs install && git lfs pull" in err and "invalid JSON" not in err
    assert not out.exists()
    assert convert_main(["lerobot", str(src), "--draft-mapping", str(tmp_path / "d.yaml")]) == 2
    assert "Git LFS pointer files" in capsys.readouterr().err and not (tmp_path / "d.yaml").exists()


def test_lerobot_v30_so101_draft_converts_as_drafted(tmp_path, capsys):
    """The draft of a dataset in radians has nothing left to decide: it converts as written, and
    its slots are the source columns (j0..j5 -> arm0_joint0..5, a guess its comments state)."""
    src = _need("lerobot_v30_so101")
    draft = tmp_path / "so101_drafted.yaml"
    assert convert_main(["lerobot", str(src), "--draft-mapping", str(draft)]) == 0
    assert "check its guesses" in capsys.readouterr().out
    text = draft.read_text()
    assert "TODO" not in "".join(line.split("#")[0] for line in text.splitlines())
    assert "j0 -> arm0_joint0" in text and "inside +-2 pi: radians" in text and "role: wrist" in text
    out = tmp_path / "out"
    assert convert_main(["lerobot", str(src), "--robot", str(draft), "--out", str(out), "--quiet", "--episodes", "0"]) == 0
    expect = {k: {s: (f"{k}.j{s}", lambda x: x) for s in range(6)} for k in ("observation.state", "action")}
    assert _max_error(_output(out), _source(src), expect) < 1e-6
