"""The finish of a sharded run (write/merge.py jobs + check/stats.py partials) gives the same dataset,
file for file and byte for byte, whether its jobs run one by one in this process (the serial finish),
on a pool of worker processes, or in another order; the statistics equal a recomputation from the
final files and numpy's own quantiles. Small file-size limits give several output data and
meta/episodes files and several runs of shards, so the jobs really are split."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from converters.agibot import convert
from converters.fixtures.agibot import small_episode, write_raw_tree
from rhinovla_data.check.stats import dataset_norm_stats
from rhinovla_data.check.validate import validate_dataset
from rhinovla_data.contract.files import read_vector_columns
from rhinovla_data.contract.norm_stats import masked_stats
from rhinovla_data.sources import media
from rhinovla_data.write import merge, shards
from rhinovla_data.write.shards import RunOptions

TASKS = ["pick the cup", "open the drawer", "fold the towel"]
EPISODES = [
    small_episode(8600 + i, n_frames=5 + 4 * i, task_name=TASKS[i % 3], **({"corrupt_video": "head_color"} if i == 4 else {}),
                  **({"sparse_actions": True} if i % 4 == 1 else {}), **({"gripper_state": "inverted"} if i == 6 else {}))
    for i in range(9)
]


@pytest.fixture(scope="module")
def raw(tmp_path_factory):
    return write_raw_tree(tmp_path_factory.mktemp("finish") / "raw", EPISODES)


@pytest.fixture
def split(monkeypatch):
    """Output files of a few KB and runs of 2 shards: a small run's finish gets many jobs."""
    monkeypatch.setattr(merge, "DATA_FILES_SIZE_IN_MB", 0.004)
    monkeypatch.setattr(merge, "META_FILES_SIZE_IN_MB", 0.05)
    monkeypatch.setattr(merge, "RUN", 2)


def files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


REAL_RUNNER = shards._runner


def reversed_runner(pool):
    """The run's pool, handed every batch of jobs in reverse order (results put back in order)."""
    real = REAL_RUNNER(pool)

    def run(jobs):
        return real(list(jobs)[::-1])[::-1]

    return run


def test_serial_pool_and_reordered_finishes_write_the_same_bytes(raw, tmp_path, split, monkeypatch):
    """The serial run's depth encoder gets a 2-worker run's share of the cores: x265's bitstream
    depends on its thread pool (the decoded codes do not: test_depth_encoding.py), the finish on nothing."""
    runs = {}
    for name, opts in (("serial", RunOptions(progress=False, shard_size=2)), ("pool", RunOptions(progress=False, shard_size=2, workers=2))):
        with media.core_share_of(max(1, (os.cpu_count() or 1) // 2) if name == "serial" else None):
            s = convert(raw, tmp_path / name, options=opts)
        assert s.shards == 5 and s.episodes == 8 and len(s.quarantined) == 1
        runs[name] = s
    monkeypatch.setattr(shards, "_runner", reversed_runner)
    convert(raw, tmp_path / "reversed", options=RunOptions(progress=False, shard_size=2, workers=2))
    want = files(tmp_path / "serial")
    assert len([f for f in want if f.startswith("data/")]) >= 3 and len([f for f in want if f.startswith("meta/episodes/")]) >= 2
    for name in ("pool", "reversed"):
        got = files(tmp_path / name)
        assert sorted(got) == sorted(want), name
        for rel in want:
            assert got[rel] == want[rel], f"{name}: {rel}"
    assert runs["serial"].checks == runs["pool"].checks and runs["serial"].frames == runs["pool"].frames
    report = validate_dataset(tmp_path / "pool")
    assert report.ok, report.format()


def test_the_finish_statistics_are_the_final_files_and_numpys(raw, tmp_path, split):
    out = tmp_path / "out"
    convert(raw, out, options=RunOptions(progress=False, shard_size=3, workers=2))
    side = json.loads((out / "meta" / "rhinovla.json").read_text())
    stored = side["norm_stats"][str(side["instance_id"])]
    again = dataset_norm_stats(out)  # one process, the final files in record batches: other parts, same bits
    cols = read_vector_columns(out, ["observation.state", "mask.state", "action", "mask.action"])
    for kind, (v, m) in {"state": ("observation.state", "mask.state"), "action": ("action", "mask.action")}.items():
        brute = masked_stats(cols[v], cols[m].astype(bool))
        for k in ("count", "min", "max", "q01", "q99"):
            assert stored[kind][k] == again[kind][k] == brute[k], (kind, k)
        for k in ("mean", "std"):
            assert stored[kind][k] == again[kind][k], (kind, k)
            g = np.array([np.nan if x is None else x for x in stored[kind][k]])
            w = np.array([np.nan if x is None else x for x in brute[k]])
            np.testing.assert_allclose(g, w, rtol=1e-12, atol=1e-15)
    lerobot = json.loads((out / "meta" / "stats.json").read_text())
    assert lerobot["observation.state"]["q50"] == [x if x is not None else 0.0 for x in again["state"]["q50"]]
    lines = (out / "meta" / "rhinovla_episodes.jsonl").read_text().splitlines()
    assert [json.loads(x)["episode_index"] for x in lines] == list(range(8))
