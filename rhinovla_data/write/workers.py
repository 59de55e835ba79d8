"""Worker pools of a sharded conversion: started once per run, preloaded, dying with their parent.

    with LocalPool(2, preload=("converters.agibot",)) as pool:   # workers start here, in the background
        ...                                                       # plan the run meanwhile
        crashed = pool.run(tasks, fn, on_done)                    # tasks whose worker died

    with RayPool(2) as pool:                                      # RAY_ADDRESS, else a local Ray of 2 CPUs
        crashed = pool.run(tasks, fn, on_done)

Local workers are forks of a process that has imported the heavy modules (torch, lerobot, PyAV,
the converter) once: each is ready in milliseconds and lives for the whole run (shards are handed
to it one after another). On Linux, when this process runs no other thread (no encoder, tqdm or
verification thread yet: checked when the pool starts), the workers are forks of this process
itself, after it has imported those modules (it needs them to run a shard anyway). Otherwise, and
on other systems, they come from a `forkserver` that imports them in its own process, which runs
no conversion threads, so forking stays safe; its import takes ~7-12 s once: `rhinovla-convert`
starts it (`prestart`) before it reads the input, and until the first worker is up this process
converts shards itself. `spawn` would import everything again in every worker (~7-12 s each, N
imports competing for the cores). bench/results/workers.md measures the three.

A worker never outlives the process that started it: it watches its parent's sentinel pipe (EOF
when the parent dies, SIGKILL included) and exits at once; on Linux it also asks the kernel for
SIGKILL when its own parent (this process or the fork server) dies (`PR_SET_PDEATHSIG`). A failing shard (disk
full, ...) stops the run at once: queued shards are cancelled and running workers killed (their
unfinished shards are redone by `--resume`).
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import ctypes
import logging
import multiprocessing
import multiprocessing.connection
import os
import signal
import sys
import threading
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from typing import Any

from rhinovla_data.contract.errors import RhinoVLAError

log = logging.getLogger(__name__)

# Imported by the fork server once, so no worker pays for them; missing ones are skipped.
HEAVY_MODULES = (
    "torch", "av", "datasets", "lerobot.datasets.lerobot_dataset", "rhinovla_data.write.shards",
    "rhinovla_data.write.writer",  # every shard writes through it
    "rhinovla_data.write.merge",  # the merge (this process)
)
PR_SET_PDEATHSIG = 1
# "auto": fork this process when that is safe (Linux, no other thread running; the heavy modules
# are imported here first, as running a shard here needs them anyway), else the fork server.
# bench/workers.py sets "spawn" or "forkserver" to measure the pools this replaced.
START_METHOD = "auto"


def module_of(fn: Any) -> str | None:
    """The module defining `fn` (through functools.partial), to preload in the fork server."""
    while hasattr(fn, "func"):
        fn = fn.func
    mod = getattr(fn, "__module__", None)
    return mod if mod and mod != "__main__" else None


def die_with_parent() -> None:
    """Make this worker exit when its parent does (pool initializer; also run by hand in tests)."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    parent = multiprocessing.parent_process()
    if parent is None or parent.sentinel is None:
        return
    if multiprocessing.connection.wait([parent.sentinel], timeout=0):  # died before we got here
        os._exit(1)
    threading.Thread(target=_watch_parent, args=(parent.sentinel,), name="rhinovla-parent-watch", daemon=True).start()


def start_worker(cores: int) -> None:
    """Pool initializer: exit with the parent, and use `cores` (this worker's share of the machine)."""
    from rhinovla_data.sources.media import set_core_share

    die_with_parent()
    set_core_share(cores)


def _watch_parent(sentinel: int) -> None:
    multiprocessing.connection.wait([sentinel])
    os._exit(1)  # at once: no cleanup that could block; the unfinished shard is redone on --resume


def prestart(preload: Iterable[str] = ()) -> None:
    """Start the fork server now, so its imports overlap with the caller's own work (a command
    line calls this first thing with --workers > 1). Returns at once; a no-op when running."""
    if START_METHOD == "spawn" or (START_METHOD == "auto" and can_fork_here()):
        return  # spawn has no server; auto forks this process instead
    import multiprocessing.forkserver as fs

    multiprocessing.get_context("forkserver").set_forkserver_preload(list(dict.fromkeys([*HEAVY_MODULES, *preload])))
    fs.ensure_running()


def can_fork_here() -> bool:
    """Forking this process is safe: Linux, and no thread but this one (a forked child inherits
    only the calling thread, with every lock another thread held locked forever). A thread marked
    `fork_safe` (it takes no lock a child could need, e.g. the command line's signal watcher) does not count."""
    others = [t for t in threading.enumerate() if t is not threading.current_thread() and not getattr(t, "fork_safe", False)]
    return sys.platform.startswith("linux") and not others


def _import_all(modules: Iterable[str]) -> None:
    import importlib

    for name in modules:
        with contextlib.suppress(ImportError):
            importlib.import_module(name)


def _ready(_task: Any = None) -> int:
    return os.getpid()


def worker_cores(_task: Any = None) -> int:
    """The cores this process's media work uses (its share in a worker; for tests and diagnostics)."""
    from rhinovla_data.sources.media import core_share

    return core_share()


class LocalPool:
    """`workers` processes forked from a preloaded fork server (in-process when workers <= 1)."""

    def __init__(self, workers: int, preload: Iterable[str] = ()):
        self.workers = workers
        self.preload = tuple(dict.fromkeys([*HEAVY_MODULES, *preload]))
        self._pool: cf.ProcessPoolExecutor | None = None
        self._warm: list[cf.Future] = []  # one start-up task per worker: done when it is up
        self.start_method: str | None = None  # how the workers were started (fork, forkserver, spawn)
        self.share = max(1, (os.cpu_count() or 1) // max(1, workers))  # each worker's cores: its x265 pool and copy checks

    def __enter__(self) -> LocalPool:
        if self.workers > 1:
            self._start()
        return self

    def __exit__(self, exc_type, *_) -> None:
        self.close(kill=exc_type is not None)

    def _start(self) -> cf.ProcessPoolExecutor:
        if self._pool is None:
            method = START_METHOD
            if method == "auto":
                if can_fork_here():
                    _import_all(self.preload)  # once, here; every fork shares them
                method = "fork" if can_fork_here() else "forkserver"
            self.start_method = method
            ctx = multiprocessing.get_context(method)
            if method == "forkserver":
                prestart(self.preload)  # the preload takes effect when the server starts (once per process; later runs reuse it)
            self._pool = cf.ProcessPoolExecutor(max_workers=self.workers, mp_context=ctx, initializer=start_worker, initargs=(self.share,))
            # start every worker now, while the caller plans the run
            self._warm = [self._pool.submit(_ready) for _ in range(self.workers)]
        return self._pool

    def pids(self) -> list[int]:
        """The worker processes' ids (for tests and diagnostics)."""
        return [p.pid for p in (self._pool._processes or {}).values()] if self._pool is not None else []

    def ready_workers(self) -> int:
        """How many workers have started (run their warm-up task)."""
        return sum(f.done() for f in self._warm)

    def run(self, tasks: Sequence[Any], fn: Callable[[Any], Any], on_done: Callable[[Any, Any], None], isolate: bool = False) -> list[Any]:
        """Run `fn(task)` for every task, `on_done(task, result)` as each finishes, in this process.

        Each ready worker has at most 2 tasks queued. Until the first worker is up, this process
        runs tasks itself (so a small run costs what one worker costs); `isolate` turns that off
        (a task retried to find the episode that crashes its worker must not run here).
        Returns the tasks whose worker died (the pool broke under them; the others go on in new
        forks); any other error of a task stops the run: queued tasks are cancelled, running
        workers killed, the error raised.
        """
        if self.workers <= 1:  # in this process: nothing to start; a crash stops the run (resume finishes it)
            for t in tasks:
                on_done(t, fn(t))
            return []
        todo = deque(tasks)
        inflight: dict[cf.Future, Any] = {}
        crashed: list[Any] = []
        try:
            self._start()
            if self.start_method == "fork":  # forks are up in milliseconds: hand them the work rather than run it here
                cf.wait(self._warm, timeout=10)
            while todo or inflight:
                pool = self._start()
                up = self.ready_workers()
                while todo and len(inflight) < 2 * up:
                    t = todo.popleft()
                    try:
                        inflight[pool.submit(fn, t)] = t
                    except cf.process.BrokenProcessPool:  # broke before these got in: the caller retries them alone
                        crashed.extend([t, *todo])
                        todo.clear()
                if todo and up == 0 and not isolate:
                    t = todo.popleft()
                    on_done(t, self._here(fn, t))
                    continue
                if not inflight:  # waiting for the first worker
                    cf.wait(self._warm, timeout=0.05, return_when=cf.FIRST_COMPLETED)
                    continue
                done, _ = cf.wait(inflight, timeout=None if up == self.workers else 0.2, return_when=cf.FIRST_COMPLETED)
                broken = False
                for fut in done:
                    t = inflight.pop(fut)
                    try:
                        result = fut.result()
                    except cf.process.BrokenProcessPool:
                        crashed.append(t)
                        broken = True
                        continue
                    on_done(t, result)
                if broken:  # every task in the broken pool went with it; the rest go to fresh forks
                    crashed.extend(inflight.values())
                    inflight.clear()
                    self.close(kill=True)
        except BaseException:
            self.close(kill=True)
            raise
        return crashed

    def _here(self, fn: Callable[[Any], Any], task: Any) -> Any:
        """A task run in this process while no worker is up, with a worker's share of the cores (its
        encoders' threads, and so the bytes it writes, are those of the workers)."""
        from rhinovla_data.sources.media import core_share_of

        with core_share_of(self.share):
            return fn(task)

    def close(self, kill: bool = False) -> None:
        pool, self._pool, self._warm = self._pool, None, []
        if pool is None:
            return
        if kill:
            procs = list((pool._processes or {}).values())  # the executor has no public kill
            pool.shutdown(wait=False, cancel_futures=True)
            for p in procs:
                with contextlib.suppress(Exception):
                    p.kill()
            for p in procs:
                with contextlib.suppress(Exception):
                    p.join(5)
        else:
            pool.shutdown(wait=True)


class RayPool:
    """Shards as Ray tasks: on the cluster at RAY_ADDRESS, else on a local Ray of `workers` CPUs.

    Ray reuses its worker processes between tasks, so each pays its imports once per run. At
    most `2 x cluster CPUs` shards are in flight (the driver never holds a million task
    arguments). On a cluster, the output's work directory must be on storage every node mounts
    at the same path (each task checks it and names the node that cannot see it), and every node
    needs this package installed (the same environment as the driver).
    """

    def __init__(self, workers: int):
        try:
            import ray
        except ImportError as err:
            raise RhinoVLAError(
                "--executor ray needs the `ray` package (uv sync --extra ray); the local pool (--executor local) works without it"
            ) from err
        self.ray = ray
        self.workers = workers
        self.started = False
        self.address = os.environ.get("RAY_ADDRESS") or None  # unset or empty: a local Ray

    def __enter__(self) -> RayPool:
        return self  # Ray starts (or is reached) on the first run(): a refused run never starts it

    def _ensure(self) -> None:
        ray = self.ray
        if not ray.is_initialized():
            try:
                ray.init(
                    address=self.address, num_cpus=None if self.address else max(1, self.workers),
                    include_dashboard=False, log_to_driver=False,
                )
            except Exception as err:
                raise RhinoVLAError(f"cannot start or reach Ray ({'RAY_ADDRESS=' + self.address if self.address else 'local'}): {err}") from err
            self.started = True

    def __exit__(self, *_) -> None:
        if self.started:
            self.ray.shutdown()
            self.started = False

    def run(self, tasks: Sequence[Any], fn: Callable[[Any], Any], on_done: Callable[[Any, Any], None], isolate: bool = False) -> list[Any]:
        ray = self.ray
        self._ensure()
        remote = ray.remote(max_retries=0)(fn)
        window = max(2, 2 * int(ray.cluster_resources().get("CPU", self.workers)))
        todo = list(tasks)[::-1]
        pending: dict[Any, Any] = {}
        crashed = []
        try:
            while todo or pending:
                while todo and len(pending) < window:
                    t = todo.pop()
                    pending[remote.remote(t)] = t
                done, _ = ray.wait(list(pending), num_returns=1)
                t = pending.pop(done[0])
                try:
                    result = ray.get(done[0])
                except (ray.exceptions.WorkerCrashedError, ray.exceptions.RayTaskError) as err:
                    if isinstance(err, ray.exceptions.RayTaskError) and not isinstance(err.cause, (SystemExit, MemoryError)):
                        raise err.cause if isinstance(err.cause, RhinoVLAError) else err
                    crashed.append(t)
                    continue
                on_done(t, result)
        except BaseException:
            for ref in pending:
                with contextlib.suppress(Exception):
                    ray.cancel(ref, force=True)
            raise
        return crashed
