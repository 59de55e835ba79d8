"""Shared fixtures: small raw AgiBot trees written by the real generator, converted once per module."""

from __future__ import annotations

from pathlib import Path

import pytest

from converters.agibot import discover, load_episode
from converters.agibot_fixtures import RawEpisode, write_raw_tree
from rhinovla_data.conversion import run_conversion
from rhinovla_data.mapping import get_robot_mapping

SHARED_REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "real"
SMALL = dict(n_frames=12, height=48, width=64)


def small(episode_id: int, **kw) -> RawEpisode:
    """A fast test episode: 12 frames of 48x64 video; keyword arguments add quirks."""
    return RawEpisode(episode_id=episode_id, **{**SMALL, **kw})


def convert_tree(raw_root: Path, out: Path, robot: str = "agibot_g1", **kw):
    mapping = get_robot_mapping(robot)
    refs, errors = discover(raw_root)
    return run_conversion(
        refs,
        lambda ref: load_episode(raw_root, ref, mapping),
        mapping,
        out,
        progress=False,
        describe=lambda r: r.source_id,
        pre_quarantined=errors,
        **kw,
    )


@pytest.fixture(scope="session")
def real_data() -> Path:
    if not SHARED_REAL.is_dir():
        pytest.skip(f"{SHARED_REAL} not present")
    return SHARED_REAL
