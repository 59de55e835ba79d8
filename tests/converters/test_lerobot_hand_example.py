"""The documented multi-DoF hand example (configs/lerobot/hand10_counts.yaml, README "Mapping a
robot"): 10 actuators per hand recorded as counts 0..250 onto the 4-3-3-3-3 hand table, on a
generated LeRobot v3.0 dataset whose 27-D state (7 arm joints, 10 + 10 hand actuators) is laid out by name."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import yaml

from converters.fixtures import lerobot as fx
from rhinovla_cli.convert import main as convert_main
from rhinovla_data.contract.schema import slot_space
from rhinovla_data.check.validate import validate_dataset

EXAMPLE = Path(__file__).resolve().parents[2] / "configs" / "lerobot" / "hand10_counts.yaml"
ACTUATORS = ["thumb_abduction", "thumb_rotation", "thumb_flexion", "index_abduction", "index_flexion",
             "middle_flexion", "ring_abduction", "ring_flexion", "little_abduction", "little_flexion"]


def test_ten_hand_actuators_in_counts_fill_the_hand_table(tmp_path):
    doc = yaml.safe_load(EXAMPLE.read_text())
    names = [f"left_arm_{i}" for i in range(1, 8)] + [f"left_{a}" for a in ACTUATORS] + [f"right_{a}" for a in ACTUATORS]
    feats = {"observation.state": {"dtype": "float32", "shape": [27], "names": names},
             "action": {"dtype": "float32", "shape": [27], "names": names}}
    rng = np.random.default_rng(5)
    n = 25
    arrays = np.concatenate([rng.uniform(-1, 1, (n, 7)), rng.integers(0, 251, (n, 20)).astype(float)], axis=1)
    src = fx.write_v30_dataset(tmp_path / "src", features=feats, episodes=[fx.FixtureEpisode(0, {"observation.state": arrays, "action": arrays}, "grasp")], fps=30)
    out = tmp_path / "out"
    assert convert_main(["lerobot", str(src), "--robot", str(EXAMPLE), "--out", str(out), "--quiet"]) == 0
    assert validate_dataset(out).ok
    t = pq.read_table(sorted((out / "data").glob("*/*.parquet"))[0]).to_pandas()
    state, mask = np.stack(t["observation.state"].to_numpy()), np.stack(t["mask.state"].to_numpy())
    space = slot_space()
    conv = doc["state"][1]["conversion"]
    at_min, at_max = np.array(conv["at_min"]), np.array(conv["at_max"])
    for hand, first in (("hand0", 7), ("hand1", 17)):
        slots = [space.index(s) for s in doc["state"][1 if hand == "hand0" else 2]["slots"]]
        want = at_min + arrays[:, first:first + 10] / 250.0 * (at_max - at_min)
        np.testing.assert_allclose(state[:, slots], want, atol=1e-6)
        masked = {f"{hand}_{h}" for h in ("thumb_ip", "index_pip", "middle_abd", "middle_pip", "ring_pip", "little_pip")}
        assert not mask[:, [space.index(s) for s in masked]].any()  # coupled or absent joints: masked, nothing shifted in
        assert mask[:, slots].all()
    np.testing.assert_allclose(state[:, :7], arrays[:, :7], atol=1e-6)
