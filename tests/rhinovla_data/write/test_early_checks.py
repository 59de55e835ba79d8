"""Every copied mp4 is checked once, and each episode's checks start when it is loaded, the
first episode's included (before its copy plan exists; write/writer.py anticipate)."""

from __future__ import annotations

import threading

import pytest

from converters.agibot import convert
from converters.fixtures.agibot import small_episode, write_raw_tree
from rhinovla_data.write import encoding
from rhinovla_data.write.shards import RunOptions
from rhinovla_data.write.writer import SlotDatasetWriter


@pytest.mark.parametrize("episodes", [1, 3])
def test_each_episodes_checks_start_before_it_is_written_and_run_once(tmp_path, monkeypatch, episodes):
    eps = [small_episode(9700 + i) for i in range(episodes)]
    raw = write_raw_tree(tmp_path / "raw", eps)
    events: list[tuple[str, str]] = []
    lock = threading.Lock()
    start, write = encoding.CopiedStreamCheck.start, SlotDatasetWriter.write

    def started(check):
        with lock:
            events.append(("check", check.path))
        return start(check)

    def written(writer, ep):
        with lock:
            events.append(("write", ep.source_id))
        return write(writer, ep)

    monkeypatch.setattr(encoding.CopiedStreamCheck, "start", started)
    monkeypatch.setattr(SlotDatasetWriter, "write", written)
    summary = convert(raw, tmp_path / "out", options=RunOptions(progress=False))
    assert summary.episodes == episodes
    checks = [p for kind, p in events if kind == "check"]
    assert len(checks) == len(set(checks)) == 3 * episodes  # the 3 colour cameras of each, once
    for ep in eps:
        own = [i for i, (kind, p) in enumerate(events) if kind == "check" and f"/{ep.episode_id}/" in p]
        wrote = next(i for i, (kind, sid) in enumerate(events) if kind == "write" and sid.endswith(str(ep.episode_id)))
        assert len(own) == 3 and max(own) < wrote, f"episode {ep.episode_id}: {events}"
