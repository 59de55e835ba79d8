"""heap.trim: memory freed below live blocks goes back to the system (glibc)."""

import sys
from pathlib import Path

import pytest

from rhinovla_data.contract import heap


def _rss_mib() -> float:
    line = next(x for x in Path("/proc/self/status").read_text().splitlines() if x.startswith("VmRSS:"))
    return int(line.split()[1]) / 1024


@pytest.mark.skipif(not sys.platform.startswith("linux") or heap._malloc_trim() is None, reason="glibc's malloc_trim")
def test_trim_returns_pages_freed_below_live_blocks():
    # 160 MiB of 64 KiB blocks (under glibc's mmap threshold, so on the heap); every 16th stays
    # alive, so what is freed lies below live blocks and free() alone cannot give it back
    blocks = [bytearray(b"x" * (64 << 10)) for _ in range(2560)]
    keep = blocks[::16]
    del blocks
    before = _rss_mib()
    assert heap.trim()
    after = _rss_mib()
    assert before - after > 80, (before, after)
    assert all(b[0] == ord("x") and b[-1] == ord("x") for b in keep)  # live blocks untouched


def test_a_sharded_conversion_trims_between_its_phases(tmp_path, monkeypatch):
    """9 episodes in 3 in-process shards: the heap is trimmed after the view sizes are pinned,
    after every shard, after the merge's jobs (before the statistics' selection passes) and before the gate; the validator,
    once after lerobot's reader opened the dataset and read its sample (its decoder threads' arenas)."""
    import inspect

    from converters.agibot import convert
    from converters.fixtures.agibot import small_episode, write_raw_tree
    from rhinovla_data.check import validate as validation
    from rhinovla_data.write.shards import RunOptions

    raw = write_raw_tree(tmp_path / "raw", [small_episode(7200 + i, n_frames=6) for i in range(9)])
    callers: list[str] = []
    monkeypatch.setattr(heap, "trim", lambda: callers.append(inspect.stack()[1].function) or True)
    summary = convert(raw, tmp_path / "out", options=RunOptions(progress=False, shard_size=3))
    assert summary.shards == 3 and summary.episodes == 9
    assert callers == ["_convert_locked", "_run_shard", "_run_shard", "_run_shard", "_merge_parallel", "_merge"]
    callers.clear()
    assert validation.validate_dataset(tmp_path / "out").ok
    assert callers == ["check_lerobot_sample"]
