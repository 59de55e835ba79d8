"""`rhinovla-convert lerobot`: any LeRobot v2.1 / v3.0 dataset with a robot YAML, mapped by name.

Inputs: the REAL SO-101 v3.0 dataset of ../shared/data/real (names as {"motors": [...]}), and
Unitree-layout v2.1 fixtures (converters/fixtures/lerobot.py: names nested as `[[...]]`, as
unitreerobotics/unitree_IL_lerobot@3fed849e:unitree_lerobot/utils/convert_unitree_json_to_lerobot.py writes them).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from converters.fixtures import lerobot as fx
from rhinovla_cli.convert import main as convert_main
from rhinovla_data.contract.sidecar import read_sidecar
from rhinovla_data.check.validate import validate_dataset

REAL = Path(__file__).resolve().parents[3] / "shared" / "data" / "real" / "lerobot_v30_so101"
SO101_YAML = Path(__file__).parent / "data" / "so101_ros.yaml"


def _rows(out: Path, episode: int = 0) -> dict[str, np.ndarray]:
    ds = LeRobotDataset("rhinovla/t", root=out, video_backend="pyav")
    ep = ds.meta.episodes[episode]
    r = ds.hf_dataset.select(range(ep["dataset_from_index"], ep["dataset_to_index"]))
    return {k: np.asarray(r[k]) for k in ("observation.state", "mask.state", "action", "mask.action")}


@pytest.mark.skipif(not (REAL / "meta" / "info.json").is_file(), reason="real SO-101 dataset not present")
def test_real_so101_v30_converts_by_column_name(tmp_path):
    out = tmp_path / "out"
    assert convert_main(["lerobot", str(REAL), "--robot", str(SO101_YAML), "--out", str(out), "--episodes", "0", "--quiet"]) == 0
    assert validate_dataset(out).ok
    raw = pq.read_table(REAL / "data" / "chunk-000" / "file-000.parquet").to_pandas()
    ep0 = raw[raw["episode_index"] == 0]
    r = _rows(out)
    np.testing.assert_allclose(r["observation.state"][:, :5], np.stack(ep0["observation.state"])[:, :5], atol=1e-6)
    np.testing.assert_allclose(r["action"][:, :5], np.stack(ep0["action"])[:, :5], atol=1e-6)
    assert r["mask.state"][:, :5].all() and not r["mask.state"][:, 5:].any()
    side = read_sidecar(out, episodes=True)
    assert side["episodes"][0]["source"] == "lerobot_v30_so101/episode_000000" and side["episodes"][0]["length"] == len(ep0)
    assert list(json.loads((out / "meta" / "info.json").read_text())["features"]).count("observation.images.wrist_rgb") == 1


def test_unitree_nested_names_map_by_name_whatever_the_column_order(tmp_path):
    eps = [fx.unitree_episode(0), fx.unitree_episode(1)]
    fx.write_unitree_dataset(tmp_path / "src" / "a", eps)
    # the same physics with the columns reversed (another converter's order)
    perm = list(reversed(range(len(fx.UNITREE_G1_DEX1_MOTORS))))
    rev = [fx.FixtureEpisode(e.index, {k: v[:, perm] for k, v in e.arrays.items()}, e.task) for e in eps]
    names = [[fx.UNITREE_G1_DEX1_MOTORS[i] for i in perm]]
    feats = {k: {"dtype": "float32", "shape": [16], "names": names} for k in ("observation.state", "action")}
    fx.write_v21_dataset(tmp_path / "src" / "b", features=feats, episodes=rev, cameras=fx.UNITREE_CAMERAS, fps=30)
    out = tmp_path / "out"
    assert convert_main(["lerobot", str(tmp_path / "src"), "--robot", "unitree_g1_dex1", "--out", str(out), "--quiet"]) == 0
    side = read_sidecar(out, episodes=True)
    assert [e["source"] for e in side["episodes"]] == ["a/episode_000000", "a/episode_000001", "b/episode_000000", "b/episode_000001"]
    a, b = _rows(out, 0), _rows(out, 2)
    np.testing.assert_array_equal(a["observation.state"], b["observation.state"])
    np.testing.assert_allclose(a["observation.state"][:, :14], eps[0].arrays["observation.state"][:, :14], atol=1e-6)
    assert side["active_state_slots"] == list(range(14))


def test_a_mapping_that_fits_no_dataset_is_refused_before_writing(tmp_path, capsys):
    """Issue 17 item 5: a column the mapping names (or an index past the declared width) that the
    only dataset lacks fails every episode alike: exit 2, nothing written, not N quarantines."""
    fx.write_unitree_dataset(tmp_path / "src", [fx.unitree_episode(0)])
    info_path = tmp_path / "src" / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    info["features"]["observation.state"]["names"] = [[n.replace("Elbow", "ElbowPitch") for n in fx.UNITREE_G1_DEX1_MOTORS]]
    info_path.write_text(json.dumps(info))
    out = tmp_path / "out"
    assert convert_main(["lerobot", str(tmp_path / "src"), "--robot", "unitree_g1_dex1", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "unitree_g1_dex1.yaml does not fit the dataset at" in err and "nothing was written" in err
    assert "meta/info.json: observation.state has no column named 'kLeftElbow' (has: kLeftShoulderPitch" in err
    assert "(required by state[left_arm])" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["src"]


def test_an_index_past_the_declared_width_is_refused_before_writing(tmp_path, capsys, real_data):
    mapping = (Path(__file__).parent / "data" / "so101_ros.yaml").read_text()
    bad = tmp_path / "so101_bad.yaml"
    bad.write_text(mapping.replace("field: observation.state, names: [j0, j1, j2, j3, j4]", "field: observation.state, index: [0, 1, 2, 3, 72]"))
    out = tmp_path / "out"
    assert convert_main(["lerobot", str(real_data / "lerobot_v30_so101"), "--robot", str(bad), "--out", str(out), "--quiet"]) == 2
    assert "observation.state is declared 6 wide in info.json, the mapping reads column 72 (required by state[arm])" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["so101_bad.yaml"]


def test_robot_is_required_and_checked_before_writing(tmp_path, capsys):
    assert convert_main(["lerobot", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    assert "give --robot" in capsys.readouterr().err
    assert convert_main(["lerobot", str(tmp_path), "--robot", "nope", "--out", str(tmp_path / "o")]) == 2
    assert not (tmp_path / "o").exists()
