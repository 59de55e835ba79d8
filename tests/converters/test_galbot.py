"""Galbot G1 from both published forms (RoboCOIN LeRobot release, MCAP logs) with one mapping."""

from __future__ import annotations

import numpy as np
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from converters.fixtures.galbot import STROKE_M, GalbotEpisode, colour, truth, write_mcap, write_robocoin
from converters.galbot import convert
from rhinovla_data.contract.schema import slot_space
from rhinovla_data.tools.validate import validate_dataset
from rhinovla_data.write.shards import RunOptions

S = slot_space()
EPS = [GalbotEpisode(0), GalbotEpisode(1, n_frames=15)]


def arrays(root, i):
    ds = LeRobotDataset("rhinovla/galbot", root=root, video_backend="pyav")
    ep = ds.meta.episodes[i]
    rows = ds.hf_dataset.select(range(ep["dataset_from_index"], ep["dataset_to_index"]))
    return ds, ep, {k: np.asarray(rows[k]) for k in ("observation.state", "mask.state", "action", "mask.action")}


@pytest.fixture(scope="module")
def robocoin(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("galbot")
    summary = convert(write_robocoin(tmp / "src", EPS), tmp / "out", options=RunOptions(progress=False))
    return summary, tmp / "out"


@pytest.fixture(scope="module")
def mcap(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("galbot_mcap")
    for e in EPS:
        write_mcap(tmp / "bags", e)
    write_mcap(tmp / "bags", GalbotEpisode(9), drop_topics=("/galbot/right_arm/joint_states",))
    summary = convert(tmp / "bags", tmp / "out", options=RunOptions(progress=False))
    return summary, tmp / "out"


def test_robocoin_layout_maps_arms_and_grippers_semantically(robocoin):
    summary, out = robocoin
    assert summary.episodes == 2 and not summary.quarantined
    assert validate_dataset(out).ok
    ds, ep, a = arrays(out, 0)
    tr = truth(EPS[0])
    np.testing.assert_allclose(a["observation.state"][:, 0:7], tr["left"], atol=1e-6)  # state[5:12] -> D0-D6
    np.testing.assert_allclose(a["observation.state"][:, 7:14], tr["right"], atol=1e-6)  # state[13:20] -> D7-D13
    np.testing.assert_allclose(a["observation.state"][:, 14], 1 - tr["left_grip"] / STROKE_M, atol=1e-6)  # width -> closed ratio
    np.testing.assert_allclose(a["action"][:, 7:14], tr["right"], atol=1e-6)  # action order differs: [7:14] is the right arm
    np.testing.assert_allclose(a["action"][:, 15], 1 - tr["right_grip"] / STROKE_M, atol=1e-6)
    active = np.flatnonzero(a["mask.state"].all(axis=0)).tolist()
    assert active == list(range(16))  # torso, head (roles not established) and legs stay masked
    for cam, view in enumerate(("head_rgb", "left_wrist_rgb", "right_wrist_rgb")):
        img = ds[ep["dataset_from_index"] + 3][f"observation.images.{view}"]
        np.testing.assert_allclose((img.mean(dim=(1, 2)) * 255).numpy(), colour(cam, 3, 0), atol=6)


def test_mcap_logs_give_the_same_slots_through_the_ros_sources(mcap, robocoin):
    summary, out = mcap
    assert summary.episodes == 2
    [q] = summary.quarantined
    assert q.episode == "galbot_9" and "/galbot/right_arm/joint_states" in " ".join(q.reasons)
    assert validate_dataset(out).ok
    _, _, a = arrays(out, 0)
    _, _, b = arrays(robocoin[1], 0)
    n = min(len(a["observation.state"]), len(b["observation.state"]))
    # 50 Hz joints aligned to the 30 fps grid (nearest within tolerance): equal up to 10 ms of motion
    np.testing.assert_allclose(a["observation.state"][:n, :16], b["observation.state"][:n, :16], atol=0.03)
    assert (a["mask.state"][:n] == b["mask.state"][:n]).all()
    assert (a["mask.action"][:n] == b["mask.action"][:n]).all()
