"""The machinery of bench/attacks.py: an attempt, how it runs (a subprocess with its memory and time
watched, faults injected), how its outcome is classified, and the inputs attempts share.

Outcomes (issue 17's and issue 29's attempt tables):
- named: exit 1 or 2 (or the bad episode quarantined) with a message holding the expected phrase
  (the file / field / rule broken), no traceback;
- correct: the input is acceptable and the command did the right thing (checked by an oracle);
- crash: a traceback or a signal;
- silent: exit 0 (or a wrong exit) where the input should have been refused, or an oracle fails;
- unbounded: over the memory cap (the process tree) or the time limit;
- lost: a dataset that existed and was valid before the attempt is gone or no longer validates.
"""

from __future__ import annotations

import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import psutil

ROOT = Path(__file__).resolve().parents[1]
REAL = ROOT.parent / "shared" / "data" / "real"
MAX_RSS = 3 << 30  # process tree; the worst attempts of issue 17 peaked at 2.9-3.3 GB
TIME_LIMIT = 300
GRACE_S = "2"  # RHINOVLA_STOP_GRACE_S of the commands: how long a stopped command may unwind
ENTRY = {
    "convert": "rhinovla_cli.convert",
    "validate": "rhinovla_cli.validate",
    "mix": "rhinovla_cli.mix",
    "train": "rhinovla_cli.train",
    "stats": "rhinovla_cli.stats",
}
CATEGORIES = ("named", "correct", "crash", "silent", "unbounded", "lost", "setup failed")


@dataclass
class Attempt:
    argv: list[str]
    phrase: str | None = None  # refusal expected: the message (stderr/stdout or quarantine reason) holds it
    oracle: Callable[[], str | None] | None = None  # success expected: returns what is wrong, or None
    precious: Path | None = None  # a valid dataset that must survive
    keep: Path | None = None  # a file that must survive
    command: str = "convert"
    during: Callable[[subprocess.Popen], str | None] | None = None  # runs alongside (faults); returns a problem or None
    ok: str = "as expected"  # what a passing `during` check showed
    prelude: str = ""  # Python run in the child before the command (fault injection)
    fsize: int | None = None  # RLIMIT_FSIZE of the child (bytes): a real EFBIG past it
    time_limit: float = TIME_LIMIT
    max_rss: int = MAX_RSS
    named_oracle: bool = False  # an oracle that passes means the input was refused by name (quarantined or an exit 1/2)


@dataclass
class Result:
    name: str
    item: str
    category: str
    detail: str
    seconds: float
    peak_mb: float = 0.0
    extra: dict = field(default_factory=dict)


ATTEMPTS: dict[str, tuple[str, Callable[[Path], Attempt]]] = {}


def attempt(name: str, item: str):
    """Register an attempt under `item` (issue 17: its item number; issue 29: `29.<section> <class> [<owner>]`)."""
    def register(fn):
        assert name not in ATTEMPTS, name
        ATTEMPTS[name] = (item, fn)
        return fn

    return register


# -- inputs -------------------------------------------------------------------------------------


def agibot(tmp: Path, *eps) -> Path:
    from converters.fixtures.agibot import small_episode, write_raw_tree

    return write_raw_tree(tmp / "raw", [e if not isinstance(e, int) else small_episode(e) for e in (eps or (9001, 9002))])


def small(eid: int, **kw):
    from converters.fixtures.agibot import small_episode

    return small_episode(eid, **kw)


_CACHE: dict[str, Path] = {}
_CACHE_DIR: list[Path] = []


def converted(tmp: Path, name: str = "old") -> Path:
    """A valid dataset made by the real converter (the thing an attempt must not lose), converted
    once per bench run and copied into `tmp` for each attempt."""
    if "ds" not in _CACHE:
        from converters.agibot import convert
        from rhinovla_data.write.shards import RunOptions

        base = Path(tempfile.mkdtemp(prefix="attack-cache-"))
        _CACHE_DIR.append(base)
        _CACHE["ds"] = base / "ds"
        convert(agibot(base / "src", 9101, 9102), _CACHE["ds"], options=RunOptions(progress=False))
    out = tmp / name
    shutil.copytree(_CACHE["ds"], out)
    return out


def drop_cache() -> None:
    for d in _CACHE_DIR:
        shutil.rmtree(d, ignore_errors=True)
    _CACHE.clear()
    _CACHE_DIR.clear()


def quarantined(out: Path, phrase: str) -> Callable[[], str | None]:
    def check() -> str | None:
        for p in (out / "meta" / "quarantine.json", out.parent / f"{out.name}.quarantine.json"):
            if p.exists():
                reasons = " ".join(r for e in json.loads(p.read_text())["episodes"] for r in e["reasons"])
                return None if phrase in reasons else f"quarantined, but no reason holds {phrase!r}: {reasons[:200]}"
        return "nothing quarantined"

    return check


def validates(out: Path, **kw) -> Callable[[], str | None]:
    def check() -> str | None:
        from rhinovla_data.check.validate import validate_dataset

        if not out.exists():
            return f"{out} not written"
        report = validate_dataset(out, **kw)
        return None if report.ok else report.format()[-300:]

    return check


def replace_in_robot(tmp: Path, old: str, new: str, name: str = "robot.yaml", robot: str = "agibot_g1") -> Path:
    from rhinovla_data.contract.mapping import robot_mappings

    text = Path(robot_mappings()[robot].path).read_text()
    assert old in text, old
    p = tmp / name
    p.write_text(text.replace(old, new, 1))
    return p


# -- running ---------------------------------------------------------------------------------------


def _watch(proc: subprocess.Popen, peak: list[float], stop: threading.Event, cap: int) -> None:
    while not stop.is_set() and proc.poll() is None:
        try:
            root = psutil.Process(proc.pid)
            rss = sum(p.memory_info().rss for p in [root, *root.children(recursive=True)])
        except psutil.Error:
            break
        peak[0] = max(peak[0], rss)
        if rss > cap:
            for p in [*root.children(recursive=True), root]:
                p.kill()
            break
        stop.wait(0.05)


def _limits(fsize: int | None):
    if fsize is None:
        return None

    def apply() -> None:  # in the child: the kernel refuses writes past fsize with EFBIG (Python ignores SIGXFSZ)
        resource.setrlimit(resource.RLIMIT_FSIZE, (fsize, resource.RLIM_INFINITY))

    return apply


def run_attempt(name: str, item: str, make: Callable[[Path], Attempt], tmp: Path) -> Result:
    t0 = time.perf_counter()
    try:
        a = make(tmp)
    except Exception as err:  # noqa: BLE001 - a broken attempt is reported, not fatal
        return Result(name, item, "setup failed", repr(err)[:200], time.perf_counter() - t0)
    before_ok = validates(a.precious)() is None if a.precious else None
    code = a.prelude + f"\nimport sys; from {ENTRY[a.command]} import main; sys.exit(main(sys.argv[1:]))"
    env = {**os.environ, "PYTHONWARNINGS": "ignore", "RHINOVLA_STOP_GRACE_S": GRACE_S}
    quiet = ["--quiet"] if a.command == "convert" and "--list" not in a.argv else []
    t_run = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-c", code, *a.argv, *quiet], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=ROOT, env=env, start_new_session=True, preexec_fn=_limits(a.fsize))
    peak, stop = [0.0], threading.Event()
    watcher = threading.Thread(target=_watch, args=(proc, peak, stop, a.max_rss), daemon=True)
    watcher.start()
    fault = a.during(proc) if a.during is not None else None
    try:
        out, err = proc.communicate(timeout=max(1.0, a.time_limit - (time.perf_counter() - t_run)))
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        return Result(name, item, "unbounded", f"over {a.time_limit:g} s", time.perf_counter() - t0, peak[0] / 2**20)
    stop.set()
    seconds, mb = time.perf_counter() - t0, peak[0] / 2**20
    text = out + err
    if peak[0] > a.max_rss:
        return Result(name, item, "unbounded", f"RSS over {a.max_rss >> 20} MB", seconds, mb)
    if a.precious is not None and before_ok and validates(a.precious)() is not None:
        return Result(name, item, "lost", f"{a.precious} no longer validates", seconds, mb)
    if a.keep is not None and not a.keep.exists():
        return Result(name, item, "lost", f"{a.keep} was deleted", seconds, mb)
    if "Traceback (most recent call last)" in text or proc.returncode < 0 and a.during is None:
        last = [ln for ln in text.strip().splitlines() if ln.strip()][-1:] or ["signal"]
        return Result(name, item, "crash", last[0][:200], seconds, mb)
    if a.during is not None:
        return Result(name, item, "correct" if fault is None else "silent", fault or a.ok, seconds, mb)
    if a.phrase is not None:
        if proc.returncode in (1, 2) and a.phrase in text:
            line = next((ln for ln in text.splitlines() if a.phrase in ln), "")
            return Result(name, item, "named", line.strip()[:220], seconds, mb)
        return Result(name, item, "silent", f"exit {proc.returncode}; no message with {a.phrase!r}: {text.strip()[-200:]}", seconds, mb)
    problem = a.oracle(proc.returncode, text) if _takes_run(a.oracle) else (a.oracle() if a.oracle else None)
    if problem is None:
        named = a.named_oracle or (a.oracle is not None and a.oracle.__qualname__.startswith(("quarantined", "refused")))
        return Result(name, item, "named" if named else "correct", f"exit {proc.returncode}", seconds, mb)
    return Result(name, item, "silent", f"exit {proc.returncode}: {problem[:200]}", seconds, mb)


def _takes_run(oracle) -> bool:
    """Oracles of the form oracle(returncode, output) see the command's outcome too."""
    import inspect

    return oracle is not None and len(inspect.signature(oracle).parameters) == 2


def refused(out: Path | None, *phrases: str) -> Callable[[int, str], str | None]:
    """Named when the command exits 1/2 with one of `phrases` in its output, or quarantines an
    episode with one of them in a reason (for attempts whose fix another helper words)."""

    def check(code: int, text: str) -> str | None:
        if code in (1, 2) and any(p in text for p in phrases):
            return None
        if out is not None:
            for p in (out / "meta" / "quarantine.json", out.parent / f"{out.name}.quarantine.json"):
                if p.exists():
                    reasons = " ".join(r for e in json.loads(p.read_text())["episodes"] for r in e["reasons"])
                    if any(ph in reasons for ph in phrases):
                        return None
        return f"not refused by name (expected one of {list(phrases)}): {text.strip()[-160:]}"

    return check
