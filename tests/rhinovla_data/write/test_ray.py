"""`--executor ray` (issue 14 item 5): the same plan, shards, merge and --resume as the local pool,
on a local multi-worker Ray (a cluster is the same code with RAY_ADDRESS set)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from converters.agibot import convert
from converters.fixtures.agibot import small_episode, write_raw_tree
from rhinovla_data.contract.files import read_vector_columns
from rhinovla_data.check.validate import validate_dataset
from rhinovla_data.write.shards import RunOptions

pytestmark = pytest.mark.slow
ray = pytest.importorskip("ray")

EPISODES = [small_episode(7200 + i, n_frames=10 + i) for i in range(6)]
COLS = ["observation.state", "mask.state", "action", "mask.action"]


@pytest.fixture(scope="module")
def raw(tmp_path_factory):
    return write_raw_tree(tmp_path_factory.mktemp("ray") / "raw", EPISODES)


def episode_sources(root):
    try:  # the per-episode list is moving out of rhinovla.json (issue 14 item 6)
        from rhinovla_data.contract.sidecar import iter_episodes
    except ImportError:
        return [e["source"] for e in json.loads((root / "meta" / "rhinovla.json").read_text())["episodes"]]
    return [e["source"] for e in iter_episodes(root)]


def same_dataset(a, b):
    ca, cb = read_vector_columns(a, COLS), read_vector_columns(b, COLS)
    for c in COLS:
        np.testing.assert_array_equal(ca[c], cb[c], err_msg=c)
    sa, sb = (json.loads((p / "meta" / "rhinovla.json").read_text()) for p in (a, b))
    assert episode_sources(a) == episode_sources(b)
    assert sa["norm_stats"] == sb["norm_stats"]
    da, db = LeRobotDataset("rhinovla/a", root=a, video_backend="pyav"), LeRobotDataset("rhinovla/b", root=b, video_backend="pyav")
    assert len(da) == len(db)
    for idx in (0, len(da) // 2, len(da) - 1):
        for key in ("observation.images.head_rgb", "observation.images.head_depth"):
            np.testing.assert_array_equal(da[idx][key].numpy(), db[idx][key].numpy(), err_msg=f"{key} frame {idx}")


def test_ray_output_equals_the_local_executors(raw, tmp_path):
    local = convert(raw, tmp_path / "local", options=RunOptions(workers=2, shard_size=2, progress=False))
    try:
        remote = convert(raw, tmp_path / "ray", options=RunOptions(workers=2, executor="ray", shard_size=2, progress=False))
    finally:
        ray.shutdown()
    assert remote.shards == local.shards == 3 and remote.episodes == local.episodes == len(EPISODES)
    assert validate_dataset(tmp_path / "ray").ok
    same_dataset(tmp_path / "local", tmp_path / "ray")


def test_a_killed_ray_run_resumes_on_ray_with_every_episode_once(raw, tmp_path):
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "rhinovla_cli.convert", "agibot", str(raw), "--out", str(out), "--quiet",
           "--executor", "ray", "--workers", "2", "--shard-size", "1"]
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}  # a local Ray of its own, started by the run
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    shards = tmp_path / ".out.work" / "shards"
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None and len(list(shards.glob("shard-*"))) < 2:
        time.sleep(0.05)
    assert proc.poll() is None, proc.stderr.read()[-3000:]
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    # Ray's worker processes are not in the run's process group: one may still rename a shard it had
    # finished before it notices its raylet is gone; count the shards once no more land
    finished, settled = sorted(p.name for p in shards.glob("shard-*")), time.time()
    while time.time() - settled < 3 and time.time() < deadline + 30:
        time.sleep(0.2)
        now = sorted(p.name for p in shards.glob("shard-*"))
        if now != finished:
            finished, settled = now, time.time()
    assert 2 <= len(finished) < len(EPISODES), finished
    assert not out.exists()
    r = subprocess.run(cmd + ["--resume"], capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    assert f"resuming: {len(finished)} of {len(EPISODES)} shards already finished" in r.stderr
    assert episode_sources(out) == [f"task_327/episode_{e.episode_id}" for e in EPISODES]  # once each, in order
    assert validate_dataset(out).ok
    assert not (tmp_path / ".out.work").exists()
    reference = convert(raw, tmp_path / "reference", options=RunOptions(shard_size=1, progress=False))
    assert reference.episodes == len(EPISODES)
    same_dataset(tmp_path / "reference", out)
