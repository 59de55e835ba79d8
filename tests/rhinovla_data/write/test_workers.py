"""Worker pools: preloaded forks that live for the run and never outlive their parent (issue 17 item 9)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from rhinovla_data.write.workers import module_of


def alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"  # a zombie has exited
    except FileNotFoundError:
        return False


def session_members(sid: int) -> list[int]:
    """Live processes of session `sid` (a child started with start_new_session=True leads one)."""
    pids = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    fields = f.read().rsplit(")", 1)[1].split()
            except (FileNotFoundError, ProcessLookupError):
                continue
            if int(fields[3]) == sid and fields[0] != "Z":
                pids.append(int(d))
    return pids


def wait_gone(pids, seconds: float) -> list[int]:
    deadline = time.time() + seconds
    while time.time() < deadline and any(alive(p) for p in pids):
        time.sleep(0.1)
    return [p for p in pids if alive(p)]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_busy_workers_exit_when_their_parent_is_killed():
    """A parent killed with SIGKILL while its workers are busy: they stop at once instead of
    working through the queue and waiting forever for more (the fork server goes too)."""
    script = textwrap.dedent("""
        import time
        import rhinovla_data.write.workers as w
        w.HEAVY_MODULES = ()  # this test is about the lifecycle, not the preload
        with w.LocalPool(2) as pool:
            futs = [pool._start().submit(time.sleep, 30) for _ in range(6)]
            while len(pool.pids()) < 2:
                time.sleep(0.05)
            time.sleep(0.5)
            print(*pool.pids(), flush=True)
            time.sleep(60)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True, start_new_session=True)
    try:
        workers = [int(p) for p in proc.stdout.readline().split()]
        assert len(workers) == 2 and all(alive(p) for p in workers)
        others = [p for p in session_members(proc.pid) if p != proc.pid]  # workers, fork server, resource tracker
        assert set(workers) <= set(others)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        assert wait_gone(others, 10) == []
    finally:
        for p in session_members(proc.pid):
            os.kill(p, signal.SIGKILL)


def run_script(body: str, timeout: float = 60) -> subprocess.CompletedProcess:
    """Run a pool in a fresh interpreter (its fork server is per process) without the heavy preload."""
    script = "import os, time, json\nimport rhinovla_data.write.workers as w\nw.HEAVY_MODULES = ()\n" + textwrap.dedent(body)
    return subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=timeout)


def test_workers_start_once_and_serve_every_task():
    r = run_script("""
        calls = []
        with w.LocalPool(2) as pool:
            while pool.ready_workers() < 2:
                time.sleep(0.01)
            first = pool.pids()
            crashed = pool.run(list(range(8)), w._ready, lambda t, pid: calls.append((t, pid)))
            print(json.dumps({"first": first, "after": pool.pids(), "calls": calls, "crashed": crashed}))
    """)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["crashed"] == [] and sorted(t for t, _ in doc["calls"]) == list(range(8))
    assert sorted(doc["first"]) == sorted(doc["after"])  # the same two processes served all 8 tasks
    assert {pid for _, pid in doc["calls"]} <= set(doc["first"])


@pytest.mark.parametrize("workers", [2, 3])
def test_each_worker_takes_its_share_of_the_cores(workers):
    """x265's pool and the copy checks of a worker are sized by its share (cores / workers, at least
    1), so workers side by side do not each start a thread per core; the parent keeps every core."""
    r = run_script(f"""
        from rhinovla_data.sources import media
        from rhinovla_data.write import threads
        with w.LocalPool({workers}) as pool:
            while pool.ready_workers() < {workers}:
                time.sleep(0.01)
            shares = []
            pool.run(list(range({workers} * 2)), w.worker_cores, lambda t, c: shares.append(c), isolate=True)
        print(json.dumps({{"shares": shares, "parent": media.core_share(), "cpus": os.cpu_count()}}))
    """)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["parent"] == doc["cpus"]
    assert doc["shares"] == [max(1, doc["cpus"] // workers)] * (workers * 2)


def test_this_process_converts_until_a_worker_is_up_but_never_an_isolated_task(tmp_path):
    # workers slow to come up: each one's start-up task takes 3 s (a fork server slow to import made
    # the pool's own start wait for it instead, so whether this process saw no worker up was a race)
    (tmp_path / "slow_start.py").write_text(
        "import os, time\n\ndef ready(_task=None):\n    time.sleep(3)\n    return os.getpid()\n\n"
        "def pid(_task=None):\n    return os.getpid()\n")
    r = run_script(f"""
        import sys
        sys.path.insert(0, {str(tmp_path)!r})
        import slow_start
        w.START_METHOD = "forkserver"  # "auto" forks and waits for forks to be up (milliseconds) before running anything
        w._ready = slow_start.ready
        me, calls = os.getpid(), []
        with w.LocalPool(2, preload=["slow_start"]) as pool:
            pool.run(list(range(4)), slow_start.pid, lambda t, pid: calls.append(pid))
            early = calls[:]
            pool.run([9], slow_start.pid, lambda t, pid: calls.append(pid), isolate=True)
            print(json.dumps({{"me": me, "early": early, "isolated": calls[-1]}}))
    """)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["early"] == [doc["me"]] * 4  # all done here before the workers' 3 s start
    assert doc["isolated"] != doc["me"]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="forks this process only on Linux")
def test_workers_are_forks_of_this_process_when_no_other_thread_runs(tmp_path):
    """auto: the preload is imported here once and the workers are forks of this process, at once;
    with another thread running, forking this process is unsafe and the fork server is used."""
    (tmp_path / "marked_module.py").write_text("import os\nIMPORTED_IN = os.getpid()\n")
    r = run_script(f"""
        import sys, threading
        sys.path.insert(0, {str(tmp_path)!r})
        def parent_of(_t):
            import marked_module
            return os.getppid(), marked_module.IMPORTED_IN
        out = {{}}
        with w.LocalPool(2, preload=["marked_module"]) as pool:
            got = []
            pool.run(list(range(4)), parent_of, lambda t, r: got.append(r))
            out["fork"] = [pool.start_method, got]
        stop = threading.Event()
        threading.Thread(target=stop.wait, daemon=True).start()
        with w.LocalPool(2, preload=["marked_module"]) as pool:
            got = []
            pool.run(list(range(2)), parent_of, lambda t, r: got.append(r))
            out["busy"] = [pool.start_method, got]
        stop.set()
        print(json.dumps({{"me": os.getpid(), **out}}))
    """)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    method, results = doc["fork"]
    assert method == "fork" and results == [[doc["me"], doc["me"]]] * 4  # forked from here, module imported here
    method, results = doc["busy"]
    assert method == "forkserver" and all(parent != doc["me"] for parent, _ in results)


def test_a_failing_task_stops_the_run_at_once(tmp_path):
    (tmp_path / "failing_task.py").write_text(textwrap.dedent(f"""
        import time

        def fail(task):
            if task == 0:
                time.sleep(0.5)
                raise ValueError("disk on fire")
            time.sleep(30)
            open(f"{tmp_path}/finished-{{task}}", "w").close()  # never reached if the run stops at once
    """))
    r = run_script(f"""
        import sys
        sys.path.insert(0, {str(tmp_path)!r})
        from failing_task import fail
        pids = []
        try:
            with w.LocalPool(2, preload=["failing_task"]) as pool:
                pids = pool.pids()
                pool.run([0, 1, 2, 3], fail, lambda t, r: None)
        except ValueError as err:
            print(json.dumps({{"error": str(err), "pids": pids}}))
    """)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["error"] == "disk on fire" and len(doc["pids"]) == 2
    assert wait_gone(doc["pids"], 5) == []
    # the error came first: no other task ran its 30 s to the end (an event order, not a clock)
    assert not list(tmp_path.glob("finished-*"))


def test_the_preloaded_module_is_the_loaders():
    import functools

    assert module_of(functools.partial(json.dumps, 1)) == "json"
    assert module_of(lambda: None) == __name__
    assert module_of(eval("lambda: None", {"__name__": "__main__"})) is None


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_kill_9_of_a_two_worker_conversion_stops_every_worker_and_resume_finishes(tmp_path):
    """The reported case: `kill -9 <main pid>` of `rhinovla-convert ... --workers 2`; its workers went on
    converting the queued shards and then waited forever. Now they die with it."""
    from converters.fixtures.agibot import small_episode, write_raw_tree

    episodes = [small_episode(7300 + i, n_frames=30) for i in range(8)]
    raw = write_raw_tree(tmp_path / "raw", episodes)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "rhinovla_cli.convert", "agibot", str(raw), "--out", str(out), "--quiet", "--workers", "2", "--shard-size", "1"]
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    shards = tmp_path / ".out.work" / "shards"
    try:
        deadline = time.time() + 300
        while time.time() < deadline and proc.poll() is None and not list(shards.glob("shard-*")):
            time.sleep(0.02)
        helpers = [p for p in session_members(proc.pid) if p != proc.pid]
        assert len(helpers) >= 2, helpers  # 2 workers: forks of the command (START_METHOD auto) or a fork server's (+ the server, the resource tracker)
        os.kill(proc.pid, signal.SIGKILL)  # the main process only
        proc.wait()
        assert wait_gone(helpers, 15) == []
        finished = sorted(p.name for p in shards.glob("shard-*"))
        time.sleep(2)
        assert sorted(p.name for p in shards.glob("shard-*")) == finished  # nobody is converting any more
        assert len(finished) < len(episodes)
    finally:
        for p in session_members(proc.pid):
            os.kill(p, signal.SIGKILL)
    r = subprocess.run(cmd + ["--resume"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-3000:]
    assert not (tmp_path / ".out.work").exists() and out.is_dir()
