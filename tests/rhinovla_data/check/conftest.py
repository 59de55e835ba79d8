"""A converted dataset for the tampering and rounding tests: 3 AgiBot episodes in 2 shards (the
merge and its manifest), 3 stream-copied rgb cameras and the lossless depth view."""

from __future__ import annotations

import pytest

from converters.agibot import convert
from converters.fixtures.agibot import small_episode, write_raw_tree
from rhinovla_data.write.shards import RunOptions


@pytest.fixture(scope="session")
def converted(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("converted")
    raw = write_raw_tree(tmp / "raw", [small_episode(5101 + i, n_frames=12) for i in range(3)])
    convert(raw, tmp / "ds", options=RunOptions(progress=False, shard_size=2))
    return tmp / "ds"
