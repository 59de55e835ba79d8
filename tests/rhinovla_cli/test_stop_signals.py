"""Every command ends promptly on SIGTERM / SIGINT, also when a thread of it is stuck (issue 29 section 4:
a conversion hung on a FIFO ignored SIGTERM for 45 minutes; only SIGKILL ended it).

The class: every console script of pyproject.toml, stopped while its main thread waits and a
thread of it is stuck in a system call (the FIFO open of a prefetching loader, a decoder); and the
real case, a conversion whose loader is stuck opening a FIFO, in one process and with --workers 2
(whose workers must go too). The commands get RHINOVLA_STOP_GRACE_S=1: after the grace a stuck
process exits regardless; an unstuck one unwinds at once. A stopped conversion is finished by
--resume. Raw inputs: converters/fixtures/agibot.py (AgiBot World Beta layout).
"""

from __future__ import annotations

import importlib
import os
import signal
import subprocess
import sys
import textwrap
import time
import tomllib
from pathlib import Path

import psutil
import pytest

REPO = Path(__file__).resolve().parents[2]
SCRIPTS = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["scripts"]
ENV = {**os.environ, "RHINOVLA_STOP_GRACE_S": "1", "PYTHONWARNINGS": "ignore"}

# argv each command's parser accepts (the command is stopped right after parsing)
ARGV = {
    "rhinovla-convert": ["agibot", "--demo", "--out", "{tmp}/out"],
    "rhinovla-validate": ["{tmp}"],
    "rhinovla-stats": ["{tmp}"],
    "rhinovla-mix": ["configs/mix.yaml", "--dry-run"],
    "rhinovla-inspect": ["{tmp}", "--save", "{tmp}/x.rrd"],
    "rhinovla-deploy": ["emulate", "--hardware", "r1", "--model", "rhinovla"],
    "rhinovla-train": ["--mix", "configs/mix.yaml", "--out", "{tmp}/run"],
    "rhinovla-model": ["info"],
}

STUCK = textwrap.dedent("""
    import argparse, os, sys, threading
    r, w = os.pipe()
    threading.Thread(target=os.read, args=(r, 1), name="stuck-in-a-syscall").start()  # non-daemon: blocks interpreter exit
    parse = argparse.ArgumentParser.parse_args
    def parse_then_wait(self, *a, **k):
        ns = parse(self, *a, **k)
        print("READY", flush=True)
        threading.Event().wait()  # the main thread waits (a future, a lock, a join)
        return ns
    argparse.ArgumentParser.parse_args = parse_then_wait
    from {module} import {func} as main
    sys.exit(main(sys.argv[1:]))
""")


def test_every_console_script_is_wrapped():
    for name, target in SCRIPTS.items():
        module, func = target.split(":")
        assert getattr(getattr(importlib.import_module(module), func), "stops_on_signals", False), f"{name} ({target}) lacks @stops_on_signals"


def _start(code: str, argv: list[str], env: dict | None = None) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", code, *argv], cwd=REPO, env=env or ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def _wait_for(proc: subprocess.Popen, line: str, limit_s: float = 300) -> None:
    deadline = time.time() + limit_s
    while time.time() < deadline:
        out = proc.stdout.readline()
        if out.strip() == line:
            return
        if not out and proc.poll() is not None:
            raise AssertionError(f"ended before {line}: {proc.returncode}: {proc.stderr.read()[-2000:]}")
    raise AssertionError(f"no {line} within {limit_s} s")


@pytest.mark.parametrize("script", list(SCRIPTS))
def test_a_stuck_command_ends_on_sigterm(tmp_path, script):
    module, func = SCRIPTS[script].split(":")
    proc = _start(STUCK.format(module=module, func=func), [a.format(tmp=tmp_path) for a in ARGV[script]])
    try:
        _wait_for(proc, "READY")
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=120)  # a hang-detector, not a time bound: the grace is 1 s
    finally:
        proc.kill()
    assert proc.returncode == 128 + signal.SIGTERM, err[-2000:]
    assert "error: stopped by SIGTERM" in err  # the orderly unwind ran ...
    assert "error: stopped (still running 1 s after SIGTERM); exiting now" in err  # ... and the stuck thread could not hold the exit
    assert "Traceback" not in err


@pytest.mark.parametrize("script", ["rhinovla-convert", "rhinovla-validate"])
def test_sigint_too_and_a_second_signal_ends_at_once(tmp_path, script):
    module, func = SCRIPTS[script].split(":")
    proc = _start(STUCK.format(module=module, func=func), [a.format(tmp=tmp_path) for a in ARGV[script]],
                  env={**ENV, "RHINOVLA_STOP_GRACE_S": "600"})
    try:
        _wait_for(proc, "READY")
        proc.send_signal(signal.SIGINT)
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)  # within the long grace: the second one ends it
        _, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 128 + signal.SIGINT, err[-2000:]
    assert "error: stopped (a second SIGINT); exiting now" in err


FIFO_LOADER = textwrap.dedent("""
    import os, sys
    import converters.agibot as agibot
    real = agibot.load_episode
    def load_through_a_fifo(raw_root, ref, mapping):
        if ref.episode_id == "9703":
            print("LOADING", flush=True)
            open(os.environ["FIFO"]).read()  # blocks in the kernel: no writer ever comes
        return real(raw_root, ref, mapping)
    agibot.load_episode = load_through_a_fifo
    from rhinovla_cli.convert import main
    sys.exit(main(sys.argv[1:]))
""")


@pytest.mark.parametrize("workers", [1, 2])
def test_a_conversion_stuck_on_a_fifo_ends_on_sigterm_and_resumes(tmp_path, workers):
    from converters.fixtures.agibot import small_episode, write_raw_tree
    from rhinovla_data.check.validate import validate_dataset

    raw = write_raw_tree(tmp_path / "raw", [small_episode(9700 + i, n_frames=6) for i in range(6)])
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    out = tmp_path / "out"
    argv = ["agibot", str(raw), "--out", str(out), "--quiet", "--shard-size", "2", "--workers", str(workers)]
    proc = _start(FIFO_LOADER, argv, env={**ENV, "FIFO": str(fifo)})
    try:
        _wait_for(proc, "LOADING")
        family = [proc.pid, *(c.pid for c in psutil.Process(proc.pid).children(recursive=True))]
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 128 + signal.SIGTERM, err[-2000:]
    time.sleep(1)
    alive = [p for p in family if psutil.pid_exists(p) and psutil.Process(p).status() != psutil.STATUS_ZOMBIE]
    assert alive == [], f"processes left running: {alive}"
    assert not out.exists()
    done = subprocess.run([sys.executable, "-m", "rhinovla_cli.convert", *argv, "--resume"], cwd=REPO, env=ENV, capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    assert validate_dataset(out).ok
