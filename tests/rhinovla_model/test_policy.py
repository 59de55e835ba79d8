from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rhinovla_model.errors import ModelError
from rhinovla_model.policy import RhinoVLAPolicy
from rhinovla_model.train import TrainOptions, run

MIX = Path(__file__).resolve().parents[2] / "configs" / "mix.yaml"


@pytest.fixture(scope="module")
def policy_run(tmp_path_factory, demo_data_dir):
    out = tmp_path_factory.mktemp("policy") / "run"
    run(TrainOptions(mix=str(MIX), preset="tiny", out=str(out), data_dir=str(demo_data_dir), batch_size=2, max_steps=2, progress=False))
    return out


def _obs(iid=0):
    rng = np.random.default_rng(0)
    return {"instance_id": iid, "task": "pick up the cup", "state": np.zeros(72, np.float32),
            "images": {"observation.images.head_rgb": rng.integers(0, 256, (64, 80, 3), dtype=np.uint8),
                       "observation.images.left_wrist_rgb": rng.integers(0, 256, (3, 64, 80), dtype=np.uint8)}}


def test_predict_returns_a_chunk_in_slot_units_with_the_robots_mask(policy_run):
    import json

    from rhinovla_model.checkpoint import resolve_checkpoint

    p = RhinoVLAPolicy.from_checkpoint(policy_run, seed=0)
    actions, mask = p.predict(_obs(0))
    assert actions.shape == (30, 72) and actions.dtype == np.float32 and mask.shape == (72,) and mask.dtype == bool
    norms = json.loads((resolve_checkpoint(policy_run) / "norm_stats.json").read_text())
    assert mask.tolist() == norms["instances"]["0"]["action_mask"]
    assert (actions[:, ~mask] == 0).all() and np.isfinite(actions).all() and (actions[:, mask] != 0).any()
    assert not mask[61:].any()  # reserved never active
    again, _ = RhinoVLAPolicy.from_checkpoint(policy_run, seed=0).predict(_obs(0))
    assert np.array_equal(actions, again)


def test_predict_refuses_unknown_robot_and_views(policy_run):
    p = RhinoVLAPolicy.from_checkpoint(policy_run)
    with pytest.raises(ModelError, match=r"instance_id 10: no statistics in this checkpoint \(trained instances: \['0', '1', '20'\]\)"):
        p.predict(_obs(10))
    bad = _obs(0)
    bad["images"]["observation.images.overhead_rgb"] = bad["images"]["observation.images.head_rgb"]
    with pytest.raises(ModelError, match="observation views .*overhead_rgb.* are not views of this checkpoint"):
        p.predict(bad)


def test_predict_uses_the_callers_action_mask_within_the_robots_slots(policy_run):
    p = RhinoVLAPolicy.from_checkpoint(policy_run, seed=0)
    trained = np.array(p.norm["instances"]["0"]["action_mask"], dtype=bool)
    on = np.flatnonzero(trained)
    off, untrained = on[:3], np.flatnonzero(~trained[:61])[:2]
    want = np.ones(72, dtype=bool)
    want[off] = False  # the caller drops three trained slots and asks for everything else
    obs = {**_obs(0), "action_mask": want}
    actions, mask = p.predict(obs)
    assert not mask[off].any() and (actions[:, off] == 0).all()
    assert mask.tolist() == (trained & want).tolist()  # untrained and reserved slots stay off
    assert not mask[untrained].any() and not mask[61:].any()
    assert (actions[:, ~mask] == 0).all() and (actions[:, mask] != 0).any()
    default, dmask = RhinoVLAPolicy.from_checkpoint(policy_run, seed=0).predict(_obs(0))
    assert dmask.tolist() == trained.tolist() and (default[:, off] != 0).any()  # default: every trained slot


def test_predict_refuses_a_mask_of_the_wrong_shape(policy_run):
    p = RhinoVLAPolicy.from_checkpoint(policy_run)
    with pytest.raises(ModelError, match=r"observation action_mask has shape \(61,\) dtype bool, expected \(72,\) bool"):
        p.predict({**_obs(0), "action_mask": np.ones(61, dtype=bool)})
    with pytest.raises(ModelError, match=r"observation state_mask has shape \(72,\) dtype float32"):
        p.predict({**_obs(0), "state_mask": np.full(72, 0.5, dtype=np.float32)})
