"""What every console script shares: `--log-level`, the quiet media libraries, checked numeric
options, error text, and an end on SIGTERM / SIGINT that no stuck thread can hold up.

    @stops_on_signals                              # on every console script's main()
    def main(argv=None) -> int: ...
    p.add_argument("--batch-size", type=whole(1))  # argparse exits 2: "expected a whole number >= 1, got 0"
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import logging
import math
import os
import select
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator

LOG_LEVELS = ("debug", "info", "warning", "error")
GRACE_ENV = "RHINOVLA_STOP_GRACE_S"
GRACE_S = 10.0  # after SIGTERM / SIGINT, seconds an orderly unwind may take before the process exits regardless
STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)


def add_log_level(p: argparse.ArgumentParser, default: str = "warning") -> None:
    p.add_argument(
        "--log-level", choices=LOG_LEVELS, default=default,
        help=f"messages shown on stderr (default {default}); debug also shows libav/FFmpeg and torchcodec output",
    )


def setup_logging(level: str, fmt: str = "%(levelname)s %(name)s: %(message)s") -> None:
    """Python logging at `level`; libav, SVT-AV1 and lerobot's torchcodec probe silent unless debug."""
    from rhinovla_data.sources.media import quiet_media_logs

    logging.basicConfig(level=getattr(logging, level.upper()), format=fmt, stream=sys.stderr, force=True)
    quiet_media_logs(verbose=level == "debug")


def add_repo_id(p: argparse.ArgumentParser) -> None:
    """`--repo-id USER/NAME` (repeatable): a dataset named as lerobot names it, beside DATASET_DIRs."""
    p.add_argument(
        "--repo-id", action="append", default=[], metavar="USER/NAME",
        help="a dataset by its lerobot name: $HF_LEROBOT_HOME/USER/NAME, where rhinovla-convert --repo-id writes it (repeatable)",
    )


def dataset_dirs(args: argparse.Namespace) -> list[str]:
    """The DATASET_DIRs, then each --repo-id resolved through HF_LEROBOT_HOME (as convert resolves it).
    Raises RhinoVLAError for a --repo-id that is not USER/NAME."""
    from rhinovla_data.tools.hub import default_root

    return [*args.datasets, *(str(default_root(r)) for r in args.repo_id)]


# -- numeric options -------------------------------------------------------------------------


def whole(low: int) -> Callable[[str], int]:
    """argparse `type=` for a whole number >= low (`--batch-size 0` exits 2 instead of training with the default)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < low:
            raise argparse.ArgumentTypeError(f"expected a whole number >= {low}, got {text!r}")
        return value

    parse.__name__ = f"whole number >= {low}"
    return parse


def finite(low: float, strict: bool = True) -> Callable[[str], float]:
    """argparse `type=` for a finite number > low (>= low when not strict); `nan` and `inf` are refused."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not math.isfinite(value) or (value <= low if strict else value < low):
            raise argparse.ArgumentTypeError(f"expected a finite number {'>' if strict else '>='} {low:g}, got {text!r}")
        return value

    parse.__name__ = f"finite number {'>' if strict else '>='} {low:g}"
    return parse


def error_text(err: BaseException) -> str:
    """The message of an error to print after `error: `. An error re-raised by a torch DataLoader
    worker carries the worker's traceback in its text; only its last line (the message) is kept."""
    text = str(err)
    if "Original Traceback (most recent call last)" in text:
        last = [ln for ln in text.strip().splitlines() if ln.strip()][-1]
        name = type(err).__name__
        text = last.split(f"{name}: ", 1)[1] if f"{name}: " in last else last
    return text


# -- ending on SIGTERM / SIGINT ----------------------------------------------------------------


class Stopped(SystemExit):
    """Raised in the main thread by SIGTERM (SIGINT raises KeyboardInterrupt): unwinds the command
    (workers stopped, temp trees removed)."""

    def __init__(self, signum: int):
        self.signum = signum
        super().__init__(128 + signum)


_stopping: list[int] = []  # the signal that began an unwind (then the process is ending)


def _on_signal(signum: int, _frame) -> None:
    """First SIGTERM / SIGINT: unwind (Stopped / KeyboardInterrupt). Later ones change nothing here:
    the watcher (see _watch) sees them through the wakeup pipe and ends the process at once, so no
    KeyboardInterrupt lands in interpreter shutdown while it joins a stuck thread."""
    if _stopping:
        return
    _stopping.append(signum)
    if signum == signal.SIGINT:
        raise KeyboardInterrupt
    raise Stopped(signum)


def grace_s() -> float:
    try:
        return max(0.0, float(os.environ.get(GRACE_ENV, GRACE_S)))
    except ValueError:
        return GRACE_S


def _watch(read_fd: int, grace: float) -> None:
    """Wakes on the signal number the C-level handler writes to the wakeup pipe, even while the main
    thread is stuck in C code (a FIFO open, a decoder) and cannot run the Python handler. After the
    first SIGTERM / SIGINT the command has `grace` seconds to unwind; a second one, or the end of the
    grace, ends the process at once (os._exit: a stuck thread cannot block it). Everything a
    conversion leaves then is what SIGKILL leaves, which --resume and the next run clean up."""
    first: int | None = None
    deadline = math.inf
    while True:
        timeout = None if first is None else max(0.0, deadline - time.monotonic())
        ready, _, _ = select.select([read_fd], [], [], timeout)
        if not ready:  # the grace is over
            _hard_exit(first, f"still running {grace:g} s after {signal.Signals(first).name}")
        try:
            data = os.read(read_fd, 64)
        except OSError:
            data = b""
        if not data:  # the command finished and closed the pipe; a signalled one still gets its deadline
            if first is None:
                os.close(read_fd)
                return
            select.select([], [], [], max(0.0, deadline - time.monotonic()))
            _hard_exit(first, f"still running {grace:g} s after {signal.Signals(first).name}")
        for signum in data:
            if signum not in STOP_SIGNALS:
                continue  # SIGCHLD and other signals with Python handlers are written here too
            if first is not None:
                _hard_exit(signum, f"a second {signal.Signals(signum).name}")
            first, deadline = signum, time.monotonic() + grace


def _hard_exit(signum: int, why: str) -> None:
    with contextlib.suppress(OSError):
        os.write(2, f"error: stopped ({why}); exiting now. A conversion resumes with --resume\n".encode())
    os._exit(128 + signum)


_active: list[int] = []  # both ends of the wakeup pipe while a command runs (for the fork hook)


def _in_child() -> None:
    """A forked worker does not share its parent's wakeup pipe or handlers: SIGTERM ends it at once
    (its parent redoes its shard), SIGINT from the terminal is left to the parent, which stops it."""
    if not _active:
        return
    with contextlib.suppress(ValueError, OSError):
        signal.set_wakeup_fd(-1)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    for fd in _active:  # the parent's watcher must see EOF when the parent closes its end
        with contextlib.suppress(OSError):
            os.close(fd)
    _active.clear()


os.register_at_fork(after_in_child=_in_child)


@contextlib.contextmanager
def stop_on_signals(grace: float | None = None) -> Iterator[None]:
    """While inside: SIGTERM raises `Stopped` and SIGINT KeyboardInterrupt in the main thread, and the process exits
    at most `grace` seconds later whatever it is doing (see _watch). Only in the main thread (the
    only one that receives Python signal handlers); elsewhere it does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    grace = grace_s() if grace is None else grace
    read_fd, write_fd = os.pipe()
    os.set_blocking(write_fd, False)
    previous_fd = signal.set_wakeup_fd(write_fd, warn_on_full_buffer=False)
    # SIGINT still raises KeyboardInterrupt (code that stops a loop on Ctrl-C sees it)
    _stopping.clear()
    previous = {s: signal.signal(s, _on_signal) for s in STOP_SIGNALS}
    _active.extend([read_fd, write_fd])
    watcher = threading.Thread(target=_watch, args=(read_fd, grace), name="rhinovla-stop-watch", daemon=True)
    watcher.fork_safe = True  # select/read only, no lock: forking beside it is safe (write/workers.can_fork_here)
    watcher.start()
    try:
        yield
    finally:
        if not _stopping:  # a stopped command is ending the process: its handlers and watcher stay to the end
            for s, handler in previous.items():
                signal.signal(s, handler)
            signal.set_wakeup_fd(previous_fd)
            _active.clear()
            os.close(write_fd)  # the watcher sees EOF and ends


def stops_on_signals(main: Callable[..., int]) -> Callable[..., int]:
    """Decorator of a console script's main(): runs it under stop_on_signals; a SIGTERM / SIGINT
    prints one line and returns 128 + the signal number (143 / 130), no traceback."""

    @functools.wraps(main)
    def run(*args, **kwargs) -> int:
        try:
            with stop_on_signals():
                return main(*args, **kwargs)
        except (Stopped, KeyboardInterrupt) as err:
            signum = err.signum if isinstance(err, Stopped) else signal.SIGINT
            print(f"error: stopped by {signal.Signals(signum).name}", file=sys.stderr)
            return 128 + signum

    run.stops_on_signals = True  # tests/rhinovla_cli check every console script has it
    return run
