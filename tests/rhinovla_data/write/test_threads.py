"""Helper threads that live for a run (write/threads.py): reused per role, joined at the end."""

from __future__ import annotations

import threading

import pytest

from rhinovla_data.write import encoding, threads


def _helpers(wait_s: float = 5.0) -> list[threading.Thread]:
    """The roles' threads still alive, after giving each up to `wait_s` to finish ending (a thread
    told to stop may still be unwinding on a loaded machine; a leaked one outlives the wait). A
    command line's stop watcher, which another test in this process may have started, is not one."""
    alive = [t for t in threading.enumerate() if t.name.startswith(("rhinovla-check", "rhinovla-load"))]
    for t in alive:
        t.join(wait_s)
    return [t for t in alive if t.is_alive()]


def test_a_scope_reuses_its_threads_and_joins_them_when_it_ends(monkeypatch):
    monkeypatch.setitem(threads.ROLE_THREADS, "check", 3)
    gate = threading.Barrier(3)

    def work(_):
        gate.wait(timeout=10)  # three at once: the pool must give each its own thread
        return threading.get_ident()

    with threads.run_scope():
        seen = set()
        for _ in range(5):  # five rounds of three concurrent tasks, like five episodes of three copied views
            seen |= {f.result() for f in [threads.submit("check", work, i) for i in range(3)]}
        with threads.run_scope():  # an inner scope (a shard inside the run) keeps the outer's threads
            seen |= {f.result() for f in [threads.submit("check", work, i) for i in range(3)]}
        assert len(seen) == 3
        assert len(_helpers(0)) == 3
    assert _helpers() == []  # nothing left to inherit for a fork of this process


def _peak_of_checks(n: int, cap: int) -> tuple[int, list[int]]:
    """Run n checks in a scope, the first `cap` held until all of them run; (peak at once, start order)."""
    lock, running, peak, order = threading.Lock(), [0], [0], []
    first = threading.Barrier(cap)

    def work(i):
        with lock:
            running[0] += 1
            peak[0] = max(peak[0], running[0])
            order.append(i)
        if i < cap:
            first.wait(timeout=10)  # the first `cap` run at once, so the rest queue behind them
        with lock:
            running[0] -= 1
        return i

    with threads.run_scope():
        futures = [threads.submit("check", work, i) for i in range(n)]
        assert [f.result() for f in futures] == list(range(n))
    return peak[0], order


@pytest.mark.parametrize("cap", [1, 2, 3])
def test_no_more_checks_run_at_once_than_the_role_has_threads(monkeypatch, cap):
    """Two episodes' checks queued at once (the next one's start when it is loaded) decode at most
    ROLE_THREADS["check"] at a time, in the order they were queued."""
    monkeypatch.setitem(threads.ROLE_THREADS, "check", cap)
    peak, order = _peak_of_checks(6, cap)
    assert peak == cap
    assert sorted(order[:cap]) == list(range(cap))


@pytest.mark.parametrize("share", [1, 2])
def test_the_check_threads_are_the_process_cores(share):
    """By default as many checks run at once as the process has cores: all of them, or a worker's
    share (media.set_core_share); more only contend."""
    from rhinovla_data.sources import media

    assert threads.ROLE_THREADS["check"] is None
    media.set_core_share(share)
    try:
        peak, _ = _peak_of_checks(3 * share, share)
    finally:
        media.set_core_share(None)
    assert peak == share


def test_outside_a_scope_each_task_gets_a_thread_and_errors_reach_the_caller():
    def fail():
        raise ValueError("boom")

    assert threads.submit("check", threading.get_ident).result() != threading.get_ident()
    with pytest.raises(ValueError, match="boom"):
        threads.submit("load", fail).result()


def test_one_load_thread_runs_the_prefetches_in_order():
    order, running = [], []

    def load(i):
        running.append(i)
        assert len(running) == 1, "two loads at once"
        order.append(i)
        running.remove(i)
        return i

    with threads.run_scope():
        futures = [threads.submit("load", load, i) for i in range(20)]
        assert [f.result() for f in futures] == list(range(20))
    assert order == list(range(20))


def test_a_sharded_conversion_checks_every_copied_view_on_the_runs_threads(tmp_path, monkeypatch):
    """6 episodes in 3 in-process shards, 3 copied views each: the checks share at most 6 threads
    (as many as run at once: an episode's, and the next one's, started when it is loaded), the loads
    one, and no helper thread outlives the run."""
    from converters.agibot import convert
    from converters.fixtures.agibot import small_episode, write_raw_tree
    from rhinovla_data.write.shards import RunOptions

    raw = write_raw_tree(tmp_path / "raw", [small_episode(7100 + i, n_frames=6) for i in range(6)])
    used: dict[str, set[int]] = {}
    real_run = encoding.CopiedStreamCheck.run

    def run(self):
        used.setdefault(threading.current_thread().name.rsplit("_", 1)[0], set()).add(threading.get_ident())
        return real_run(self)

    monkeypatch.setattr(encoding.CopiedStreamCheck, "run", run)
    summary = convert(raw, tmp_path / "out", options=RunOptions(progress=False, shard_size=2))
    assert summary.shards == 3 and summary.episodes == 6
    assert list(used) == ["rhinovla-check"] and 1 <= len(used["rhinovla-check"]) <= 6
    assert _helpers() == []


def test_the_next_episodes_copy_checks_start_before_this_one_is_saved(tmp_path, monkeypatch):
    """With prefetching, episode k+1's mp4s are being decoded while episode k is saved: the checks
    started ahead are the ones used (each mp4 decoded once), whatever the order they end in; an
    episode whose view cannot be copied drops the check started for it."""
    from converters.agibot import convert
    from converters.fixtures.agibot import small_episode, write_raw_tree
    from rhinovla_data.write import file_writer
    from rhinovla_data.write.shards import RunOptions

    eps = [small_episode(7300 + i, n_frames=6) for i in range(4)] + [small_episode(7304, n_frames=6, height=40, width=56)]
    raw = write_raw_tree(tmp_path / "raw", eps)  # the last one's frames are another size: its views are re-encoded
    events: list[tuple[str, str]] = []
    real_start, real_run, real_add = encoding.CopiedStreamCheck.start, encoding.CopiedStreamCheck.run, file_writer.FileLevelDataset.add_episode
    runs: list[str] = []

    def start(self):
        events.append(("check", self.path.split("/observations/")[1].split("/")[1]))
        return real_start(self)

    def run(self):
        runs.append(self.path)
        return real_run(self)

    def add(self, *a, **k):
        events.append(("saved", str(self.total_episodes)))
        return real_add(self, *a, **k)

    monkeypatch.setattr(encoding.CopiedStreamCheck, "start", start)
    monkeypatch.setattr(encoding.CopiedStreamCheck, "run", run)
    monkeypatch.setattr(file_writer.FileLevelDataset, "add_episode", add)
    summary = convert(raw, tmp_path / "out", options=RunOptions(progress=False, shard_size=100))
    assert summary.episodes == 4 and len(summary.quarantined) == 1  # a copied view cannot take re-encoded frames
    first_saved = events.index(("saved", "0"))
    assert ("check", "7301") in events[:first_saved]  # episode 1's checks started before episode 0 was saved
    assert len(runs) == len(set(runs))  # no mp4 decoded twice


def test_the_loader_keeps_its_ahead_episodes_loaded_and_checked_and_no_more():
    """While episode k is written, the AHEAD episodes after it are loaded and handed to `loaded`
    (their copy checks start), in order, one load at a time; the one after those waits for next()
    (what a run holds stays bounded); a load that fails raises from the next() of its episode only."""
    from rhinovla_data.write.shards import ShardTask, _Loader

    ahead = _Loader.AHEAD
    n = ahead + 3
    loaded, started = [], []
    seen = {i: threading.Event() for i in range(n)}

    def load(ref, _mapping):
        started.append(ref)
        if ref == ahead + 2:
            raise ValueError(f"episode {ref} is broken")
        return ref

    def handed(ep):
        loaded.append(ep)
        seen[ep].set()

    task = ShardTask(0, list(range(n)), "unused", load, None, str, prefetch=True)
    with threads.run_scope(), _Loader(task, list(range(n)), handed) as loader:
        assert loader.next() == 0
        assert all(seen[i].wait(10) for i in range(1, ahead + 1))  # the AHEAD after it, while 0 is written
        assert started == list(range(ahead + 1))  # and no more
        assert loader.next() == 1
        assert seen[ahead + 1].wait(10) and started == list(range(ahead + 2))
        for k in range(2, ahead + 2):
            assert loader.next() == k
        with pytest.raises(ValueError, match=f"episode {ahead + 2} is broken"):
            loader.next()
    assert loaded == list(range(ahead + 2)) and started == list(range(n))
