"""Helper threads of a conversion that live for the whole run, one pool per role.

Every episode checks each copied view on a thread of its own (encoding.CopiedStreamCheck) and
every shard prefetches episodes on another (shards._Loader). Started anew each time, those
threads take whatever glibc malloc arena a finished thread left, so each arena ends up holding
the high-water mark of every role that ever used it: peak memory grows over the first shards,
though nothing the run holds grows. Inside `run_scope()` the threads of each role are started
once and reused, so every arena keeps serving one role. `bench/memory.py --sizes 8 64 256`,
conversion peak RSS: 911 / 969 / 986 MiB with a thread per check and loader, 883 / 921 / 926
MiB with the run's threads (contract/heap.py hands back what each phase of a multi-shard run
frees: 881 / 909 / 905 MiB).

    with run_scope():                       # a conversion run (or one shard, in a worker)
        future = submit("check", fn, arg)   # on the run's "check" threads
    submit("check", fn, arg)                # outside a scope: a thread of its own, as before

The scope ends with its threads joined, so a process that forks workers afterwards
(workers.can_fork_here) again runs no other thread. Scopes nest: an inner one reuses the outer's.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import threading
from collections.abc import Callable, Iterator
from typing import Any

from rhinovla_data.sources.media import core_share

# threads per role (None: the process's cores, media.core_share()): as many decoding checks at once
# as there are cores (each decodes on one thread once an episode's views fill the cores,
# encoding.check_threads; more at once only contend: bench/convert.py f1 on 2 cores, the checks'
# CPU seconds 1.96 with 16 threads, 1.38 with 2), one prefetching load at a time
ROLE_THREADS: dict[str, int | None] = {"check": None, "load": 1}

_lock = threading.Lock()
_pools: dict[str, cf.ThreadPoolExecutor] | None = None  # the open scope's pools, by role


@contextlib.contextmanager
def run_scope() -> Iterator[None]:
    """Threads submitted inside live until the outermost scope ends (then they are joined)."""
    global _pools
    with _lock:
        outer = _pools is None
        if outer:
            _pools = {}
    try:
        yield
    finally:
        if outer:
            with _lock:
                pools, _pools = _pools, None
            for pool in pools.values():
                pool.shutdown(wait=True, cancel_futures=True)


def submit(role: str, fn: Callable[..., Any], *args: Any) -> cf.Future:
    """fn(*args) on one of the role's threads: the scope's pool, or a new thread outside a scope."""
    with _lock:
        if _pools is not None:
            if role not in _pools:
                _pools[role] = cf.ThreadPoolExecutor(ROLE_THREADS[role] or core_share(), thread_name_prefix=f"rhinovla-{role}")
            return _pools[role].submit(fn, *args)
    future: cf.Future = cf.Future()

    def run() -> None:
        if future.set_running_or_notify_cancel():
            try:
                future.set_result(fn(*args))
            except BaseException as err:  # handed to whoever waits on the future
                future.set_exception(err)

    threading.Thread(target=run, name=f"rhinovla-{role}", daemon=True).start()
    return future
