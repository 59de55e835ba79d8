"""Bad inputs and faults against the real commands, each classified by what actually happened.

    uv run python bench/attacks.py                 # every attempt -> bench/results/attacks.md
    uv run python bench/attacks.py --only yaml     # attempts whose name contains "yaml"

Each attempt builds its input with the fixture generators (layouts named in their docstrings) or
from ../shared/data/real, runs one command in a subprocess (`python -c "...main()"`, the same code as
the console scripts) with its memory watched, and is classified as in issue 17's attempt table:

- named: exit 1 or 2 (or the bad episode quarantined) with a message holding the expected phrase
  (the file / field / rule broken), no traceback;
- correct: the input is acceptable and the command did the right thing (checked by an oracle);
- crash: a traceback or a signal;
- silent: exit 0 (or a wrong exit) where the input should have been refused, or an oracle fails;
- unbounded: over the memory cap (MAX_RSS, the process tree) or the time limit;
- lost: a dataset that existed and was valid before the attempt is gone or no longer validates.

These are the attempts listed in issue 17 (reconstructed from its text: the reporter's own scripts
were not published), one or more per listed input.
Item "29.1" holds issue 29's tampered finished datasets: every kind and member of
converters/fixtures/tamper.py, validated with its integrity manifest (named by "files match the
integrity manifest") and with the manifest rewritten over the edit (named by the kind's own
consistency rule).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import struct
import subprocess
import sys
import tarfile
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import psutil

ROOT = Path(__file__).resolve().parents[1]
REAL = ROOT.parent / "shared" / "data" / "real"
MAX_RSS = 3 << 30  # process tree; the worst attempts of the issue peaked at 2.9-3.3 GB
TIME_LIMIT = 300
ENTRY = {
    "convert": "rhinovla_cli.convert",
    "validate": "rhinovla_cli.validate",
}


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


@dataclass
class Result:
    name: str
    item: str
    category: str
    detail: str
    seconds: float
    peak_mb: float = 0.0
    extra: dict = field(default_factory=dict)


# -- inputs -------------------------------------------------------------------------------------


def agibot(tmp: Path, *eps) -> Path:
    from converters.fixtures.agibot import small_episode, write_raw_tree

    return write_raw_tree(tmp / "raw", [e if not isinstance(e, int) else small_episode(e) for e in (eps or (9001, 9002))])


def small(eid: int, **kw):
    from converters.fixtures.agibot import small_episode

    return small_episode(eid, **kw)


def converted(tmp: Path, name: str = "old") -> Path:
    """A valid dataset made by the real converter (the thing an attempt must not lose)."""
    from converters.agibot import convert
    from rhinovla_data.write.shards import RunOptions

    out = tmp / name
    convert(agibot(tmp / f"{name}_src", 9101, 9102), out, options=RunOptions(progress=False))
    return out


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


# -- attempts -------------------------------------------------------------------------------------
ATTEMPTS: dict[str, tuple[str, Callable[[Path], Attempt]]] = {}


def attempt(name: str, item: str):
    def register(fn):
        ATTEMPTS[name] = (item, fn)
        return fn

    return register


@attempt("corrupt media bytes in a copied mp4", "1")
def _(t):
    raw = agibot(t, 9001, small(9002, damaged_video=("hand_left_color", "flip_packet")))
    return Attempt(["agibot", str(raw), "--out", str(t / "out")], oracle=quarantined(t / "out", "hand_left_color.mp4: corrupt"))


@attempt("truncated faststart mp4", "1")
def _(t):
    raw = agibot(t, 9001, small(9002, damaged_video=("head_color", "truncate_faststart")))
    return Attempt(["agibot", str(raw), "--out", str(t / "out")], oracle=quarantined(t / "out", "corrupt or truncated video"))


@attempt("--overwrite with a corrupt mp4 keeps the old dataset", "1")
def _(t):
    old = converted(t)
    raw = agibot(t, small(9003, damaged_video=("head_color", "flip_packet")))
    return Attempt(["agibot", str(raw), "--out", str(old), "--overwrite"], phrase="corrupt", precious=old)


@attempt("validate --full finds a corrupt frame mid-GOP", "1")
def _(t):
    from converters.fixtures.lerobot import damage_mp4

    out = converted(t, "ds")
    video = sorted((out / "videos").rglob("*.mp4"))[0]
    damage_mp4(video, "flip_packet")
    return Attempt([str(out), "--full"], phrase="FAIL  every video frame decodes", command="validate")


@attempt("1-frame episode in a shard with longer ones", "3")
def _(t):
    raw = agibot(t, 9001, small(9002, n_frames=1), 9003)

    def ok():
        from rhinovla_data.contract.sidecar import read_sidecar

        bad = validates(t / "out")()
        if bad:
            return bad
        lengths = sorted(e["length"] for e in read_sidecar(t / "out", episodes=True)["episodes"])
        return None if lengths[0] == 1 and len(lengths) == 3 else f"episode lengths {lengths}"

    return Attempt(["agibot", str(raw), "--out", str(t / "out")], oracle=ok)


@attempt("TFRecord length field claims 2^60 bytes", "4")
def _(t):
    from converters.fixtures import oxe as fx
    from rhinovla_data.sources.tfrecord import masked_crc32c

    src = fx.write_rlds(t / "bridge", "bridge", fx.demo_episodes("bridge"))
    shard = sorted(src.glob("*.tfrecord*"))[0]
    length = struct.pack("<Q", 2**60)
    with open(shard, "ab") as f:
        f.write(length + struct.pack("<I", masked_crc32c(length)) + b"tail")
    return Attempt(["oxe", str(src), "--dataset", "bridge", "--out", str(t / "out")], oracle=quarantined(t / "out", "record claims"))


def _robot_attempt(old: str, new: str, phrase: str):
    def make(t):
        return Attempt(["agibot", str(agibot(t)), "--robot", str(replace_in_robot(t, old, new)), "--out", str(t / "out")], phrase=phrase)

    return make


for _name, (_old, _new, _phrase) in {
    "fps: true": ("fps: 30\n", "fps: true\n", "fps: expected a positive integer, got True"),
    "duplicate YAML key": ("fps: 30\n", "fps: 30\nfps: 15\n", "duplicate key 'fps'"),
    "verify_polarity_with: [list]": ("verify_polarity_with: left_gripper", "verify_polarity_with: [left_gripper]", "verify_polarity_with: expected the name"),
    ".nan conversion parameter": ("closed: 120.0}", "closed: .nan}", "expected a finite number, got nan"),
    ".inf conversion parameter": ("open: 0.0,", "open: .inf,", "expected a finite number, got inf"),
    "instance_id of another robot": ("instance_id: 0\n", "instance_id: 1\n", "instance_id: 1 is already robot"),
}.items():
    attempt(_name, "5")(_robot_attempt(_old, _new, _phrase))


@attempt("--robot is a directory", "5")
def _(t):
    (t / "robots").mkdir()
    return Attempt(["agibot", str(agibot(t)), "--robot", str(t / "robots") + "/", "--out", str(t / "out")], phrase="is a directory, not a YAML file")


@attempt("--robot with non-UTF-8 bytes", "5")
def _(t):
    p = replace_in_robot(t, "fps: 30\n", "fps: 30\n")
    p.write_bytes(p.read_bytes().replace(b"AgiBot", "AgiBot \u00e9".encode("latin-1"), 1))
    return Attempt(["agibot", str(agibot(t)), "--robot", str(p), "--out", str(t / "out")], phrase="not UTF-8 text")


@attempt("YAML alias bomb as --robot", "8")
def _(t):
    p = replace_in_robot(t, "fps: 30\n", "fps: 30\n")
    rows = ['a0: &a0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    rows += [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, 10)]
    p.write_text(p.read_text() + "\n".join(rows) + "\n")
    return Attempt(["agibot", str(agibot(t)), "--robot", str(p), "--out", str(t / "out")], phrase="aliases expand")


@attempt("column index 72 (real SO-101 v3.0)", "5")
def _(t):
    text = (ROOT / "tests/converters/data/so101_ros.yaml").read_text()
    p = t / "so101.yaml"
    p.write_text(text.replace("field: observation.state, names: [j0, j1, j2, j3, j4]", "field: observation.state, index: [0, 1, 2, 3, 72]"))
    return Attempt(["lerobot", str(REAL / "lerobot_v30_so101"), "--robot", str(p), "--out", str(t / "out")], phrase="mapping reads column 72")


@attempt("--shard-size -1", "5")
def _(t):
    return Attempt(["agibot", str(agibot(t)), "--shard-size", "-1", "--out", str(t / "out")], phrase="--shard-size: expected a whole number >= 1")


@attempt("--workers 0", "5")
def _(t):
    return Attempt(["agibot", str(agibot(t)), "--workers", "0", "--out", str(t / "out")], phrase="--workers: expected a whole number >= 1")


@attempt("unknown --episodes id", "5")
def _(t):
    return Attempt(["agibot", str(agibot(t)), "--episodes", "9001", "123", "--out", str(t / "out")], phrase="--episodes 123: not in the source")


def _edited(t: Path, edit: Callable[[Path], None], phrase: str) -> Attempt:
    out = converted(t, "ds")
    edit(out)
    return Attempt([str(out)], phrase=phrase, command="validate")


def _edit_json(rel: str, change: Callable[[dict], None]) -> Callable[[Path], None]:
    def edit(out: Path) -> None:
        p = out / rel
        doc = json.loads(p.read_text())
        change(doc)
        p.write_text(json.dumps(doc))

    return edit


def _bump_mean(doc: dict) -> None:
    stats = next(iter(doc["norm_stats"].values()))
    key = next(k for k in stats if isinstance(stats[k], dict) and "mean" in stats[k])
    stats[key]["mean"][0] += 0.5


for _name, (_rel, _change, _phrase) in {
    "edited sidecar mean": ("meta/rhinovla.json", _bump_mean, "FAIL  norm stats match the data"),
    "info.json fps 29 on 30 fps data": ("meta/info.json", lambda d: d.update(fps=29), "FAIL  fps matches timestamps and videos"),
    "info.json fps 30.4": ("meta/info.json", lambda d: d.update(fps=30.4), "FAIL  fps is a positive integer"),
    "info.json fps true": ("meta/info.json", lambda d: d.update(fps=True), "FAIL  fps is a positive integer"),
    "sidecar fps differs from the data": ("meta/rhinovla.json", lambda d: d.update(fps=15), "meta/rhinovla.json.fps: 15 != meta/info.json fps 30"),
    "quarantine.json not a report": ("meta/quarantine.json", lambda d: d.update(count="many"), "FAIL  quarantine list well-formed"),
}.items():
    attempt(_name, "6")(lambda t, _rel=_rel, _change=_change, _phrase=_phrase: _edited(t, _edit_json(_rel, _change), _phrase))


@attempt("truncated data parquet", "6")
def _(t):
    def cut(out: Path) -> None:
        p = sorted((out / "data").rglob("*.parquet"))[0]
        p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])

    return _edited(t, cut, "FAIL  data files readable")


# -- issue 29 section 1: a finished dataset tampered with (converters/fixtures/tamper.py) ----------
_TAMPER_BASE: list[Path] = []  # one converted dataset per run, copied for each tampering


def _tamper_base() -> Path:
    """3 AgiBot episodes in 2 shards (merge + manifest), 3 rgb cameras and depth, as the tests use."""
    if not _TAMPER_BASE:
        import atexit

        from converters.agibot import convert
        from converters.fixtures.agibot import write_raw_tree
        from rhinovla_data.write.shards import RunOptions

        base = Path(tempfile.mkdtemp(prefix="attack-tamper-"))
        atexit.register(shutil.rmtree, base, True)
        raw = write_raw_tree(base / "raw", [small(5101 + i, n_frames=12) for i in range(3)])
        convert(raw, base / "ds", options=RunOptions(progress=False, shard_size=2))
        _TAMPER_BASE.append(base / "ds")
    return _TAMPER_BASE[0]


def _tampered(t: Path, kind: str, member: int, sealed: bool) -> Attempt:
    """sealed: the manifest rewritten over the edit, so the kind's consistency rule must name it;
    else the integrity manifest must (by default where sizes or meta/ bytes moved, else --full)."""
    from converters.fixtures.tamper import KINDS, reseal

    out = t / "ds"
    shutil.copytree(_tamper_base(), out)
    tam = KINDS[kind](out, member)
    if sealed:
        reseal(out)
        return Attempt([str(out), *(["--full"] if tam.full else [])], phrase=f"FAIL  {sorted(tam.rules)[0]}", command="validate")
    default_sees = tam.size_changes or tam.file.startswith("meta/")
    return Attempt([str(out), *([] if default_sees else ["--full"])], phrase="FAIL  files match the integrity manifest", command="validate")


def _register_tamperings() -> None:
    from converters.fixtures.tamper import KINDS, MEMBERS

    # Which members have a consistency rule is known only after the edit (swap_frames: none, the
    # pixels stay within an encoder's loss); those are tried with the manifest only.
    manifest_only = {"swap_frames"}
    for kind in KINDS:
        for m in range(MEMBERS):
            attempt(f"tampered {kind}-{m}, manifest present", "29.1")(lambda t, k=kind, m=m: _tampered(t, k, m, False))
            if kind not in manifest_only:
                attempt(f"tampered {kind}-{m}, manifest resealed", "29.1")(lambda t, k=kind, m=m: _tampered(t, k, m, True))


_register_tamperings()


def _v21(t: Path):
    from converters.fixtures import lerobot as fx

    root = fx.write_unitree_dataset(t / "src", [fx.unitree_episode(0), fx.unitree_episode(1)])
    return root


@attempt("duplicate archive member", "7")
def _(t):
    root = _v21(t)
    archive = t / "dup.tar.gz"
    with tarfile.open(archive, "w:gz") as tar:
        tar.add(root, arcname="ds")
        tar.add(root / "data/chunk-000/episode_000001.parquet", arcname="ds/data/chunk-000/episode_000000.parquet")
    return Attempt(["lerobot", str(archive), "--robot", "unitree_g1_dex1", "--out", str(t / "out")], phrase="appears twice")


@attempt("parquet holding another episode's rows", "7")
def _(t):
    root = _v21(t)
    d = root / "data/chunk-000"
    shutil.copy(d / "episode_000000.parquet", d / "episode_000001.parquet")
    return Attempt(["lerobot", str(root), "--robot", "unitree_g1_dex1", "--out", str(t / "out")],
                   oracle=quarantined(t / "out", "episode_index column holds 0"))


@attempt("tar.gz bomb (1 GiB of zeros)", "8")
def _(t):
    root = _v21(t)
    archive = t / "bomb.tar.gz"
    with tarfile.open(archive, "w:gz", compresslevel=1) as tar:
        tar.add(root, arcname="ds")
        info = tarfile.TarInfo("ds/data/chunk-000/zeros.parquet")
        info.size = 1 << 30

        class Zeros:
            left = info.size

            def read(self, n=-1):
                n = self.left if n < 0 else min(n, self.left)
                self.left -= n
                return bytes(n)

        tar.addfile(info, Zeros())
    return Attempt(["lerobot", str(archive), "--robot", "unitree_g1_dex1", "--out", str(t / "out")], phrase="over the cap")


@attempt("HDF5 declaring 10^8 rows", "8")
def _(t):
    import h5py

    raw = agibot(t)
    with h5py.File(raw / "proprio_stats/327/9002/proprio_stats.h5", "a") as f:
        del f["state/joint/position"]
        f.create_dataset("state/joint/position", shape=(10**8, 14), dtype="float64", chunks=True)
    return Attempt(["agibot", str(raw), "--out", str(t / "out")], oracle=quarantined(t / "out", "more than the"))


@attempt("--out inside the input", "10")
def _(t):
    raw = agibot(t)
    return Attempt(["agibot", str(raw), "--out", str(raw / "out")], phrase="inside the input")


@attempt("--overwrite a directory that is not a dataset", "10")
def _(t):
    d = t / "notes"
    d.mkdir()
    (d / "thesis.tex").write_text("x")

    return Attempt(["agibot", str(agibot(t)), "--out", str(d), "--overwrite"], phrase="not a LeRobot dataset", keep=d / "thesis.tex")


@attempt("--reencode a 15 fps source", "10")
def _(t):
    from converters.fixtures.agibot import expected_rgb
    from converters.fixtures.lerobot import write_mp4

    ep = small(9002)
    raw = agibot(t, 9001, ep)
    write_mp4(raw / "observations/327/9002/videos/head_color.mp4", [expected_rgb(ep, "head_color", i) for i in range(ep.n_frames)], ep.height, ep.width, 15)
    return Attempt(["agibot", str(raw), "--out", str(t / "out"), "--reencode"], oracle=quarantined(t / "out", "video runs at 15 fps"))


@attempt("episode with no active slot", "10")
def _(t):
    p = replace_in_robot(t, "fps: 30\n", "fps: 30\n")
    p.write_text(p.read_text().replace("    required: false\n", "").replace("    unit:", "    required: false\n    unit:"))
    raw = agibot(t, 9001, small(9002, drop_keys=(
        "state/joint/position", "state/effector/position", "action/joint/position", "action/effector/position",
        "state/head/position", "state/waist/position", "action/head/position", "action/waist/position", "action/robot/velocity")))
    return Attempt(["agibot", str(raw), "--robot", str(p), "--out", str(t / "out")], oracle=quarantined(t / "out", "no active slot"))


@attempt("a second run (and a --resume) on the same OUT while one writes", "2")
def _(t):
    raw = agibot(t, *range(9001, 9009))
    code = f"import sys; from {ENTRY['convert']} import main; sys.exit(main(sys.argv[1:]))"

    def second(proc: subprocess.Popen) -> str | None:
        deadline = time.time() + 120
        while time.time() < deadline and proc.poll() is None and not (t / ".out.work").exists():
            time.sleep(0.1)
        if proc.poll() is not None:
            return "the first run ended before a second could start"
        for extra in ([], ["--resume"]):
            r = subprocess.run([sys.executable, "-c", code, "agibot", str(raw), "--out", str(t / "out"), "--quiet", *extra],
                               capture_output=True, text=True, cwd=ROOT)
            if r.returncode != 2 or "another conversion is writing this output" not in r.stderr:
                return f"second run {' '.join(extra) or '(plain)'}: exit {r.returncode}: {r.stderr.strip()[-200:]}"
        proc.wait(TIME_LIMIT)
        return validates(t / "out")()

    return Attempt(["agibot", str(raw), "--out", str(t / "out"), "--shard-size", "2"], during=second,
                   ok="both refused with exit 2 naming the holder; the first run's output validates")


@attempt("kill -9 of the main process with --workers 2", "9")
def _(t):
    raw = agibot(t, *range(9001, 9013))
    seen: set[int] = set()

    def kill(proc: subprocess.Popen) -> str | None:
        deadline = time.time() + 120
        while time.time() < deadline and proc.poll() is None:
            kids = psutil.Process(proc.pid).children(recursive=True)
            seen.update(k.pid for k in kids)
            if len(kids) >= 2 and (t / ".out.work" / "shards").exists():
                time.sleep(2)
                seen.update(k.pid for k in psutil.Process(proc.pid).children(recursive=True))
                os.kill(proc.pid, signal.SIGKILL)
                break
            time.sleep(0.2)
        time.sleep(5)
        alive = [p for p in seen if psutil.pid_exists(p) and psutil.Process(p).status() != psutil.STATUS_ZOMBIE]
        return f"{len(alive)} worker(s) still running 5 s after the parent was killed" if alive else None

    return Attempt(["agibot", str(raw), "--out", str(t / "out"), "--workers", "2", "--shard-size", "2"], during=kill,
                   ok="every worker exited with its parent")


@attempt("--demo leaves nothing in the temp dir", "9")
def _(t):
    before = set(Path(tempfile.gettempdir()).iterdir())

    def clean() -> str | None:
        new = [p for p in set(Path(tempfile.gettempdir()).iterdir()) - before if "rhinovla" in p.name or "agibot" in p.name]
        bad = validates(t / "out")()
        return bad or (f"left in {tempfile.gettempdir()}: {', '.join(p.name for p in new)}" if new else None)

    return Attempt(["agibot", "--demo", "--out", str(t / "out")], oracle=clean)


# -- running ---------------------------------------------------------------------------------------


def _watch(proc: subprocess.Popen, peak: list[float], stop: threading.Event) -> None:
    while not stop.is_set() and proc.poll() is None:
        try:
            root = psutil.Process(proc.pid)
            rss = sum(p.memory_info().rss for p in [root, *root.children(recursive=True)])
        except psutil.Error:
            break
        peak[0] = max(peak[0], rss)
        if rss > MAX_RSS:
            for p in [*root.children(recursive=True), root]:
                p.kill()
            break
        stop.wait(0.1)


def run_attempt(name: str, item: str, make: Callable[[Path], Attempt], tmp: Path) -> Result:
    t0 = time.perf_counter()
    try:
        a = make(tmp)
    except Exception as err:  # noqa: BLE001 - a broken attempt is reported, not fatal
        return Result(name, item, "setup failed", repr(err)[:200], time.perf_counter() - t0)
    before_ok = validates(a.precious)() is None if a.precious else None
    code = f"import sys; from {ENTRY[a.command]} import main; sys.exit(main(sys.argv[1:]))"
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    proc = subprocess.Popen([sys.executable, "-c", code, *a.argv, *(["--quiet"] if a.command == "convert" else [])],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT, env=env, start_new_session=True)
    peak, stop = [0.0], threading.Event()
    watcher = threading.Thread(target=_watch, args=(proc, peak, stop), daemon=True)
    watcher.start()
    fault = None
    if a.during is not None:
        fault = a.during(proc)
    try:
        out, err = proc.communicate(timeout=TIME_LIMIT)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        return Result(name, item, "unbounded", f"over {TIME_LIMIT} s", time.perf_counter() - t0, peak[0] / 2**20)
    stop.set()
    seconds, mb = time.perf_counter() - t0, peak[0] / 2**20
    text = out + err
    if peak[0] > MAX_RSS:
        return Result(name, item, "unbounded", f"RSS over {MAX_RSS >> 20} MB", seconds, mb)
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
    problem = a.oracle() if a.oracle else None
    if problem is None:
        category = "named" if a.oracle and a.oracle.__qualname__.startswith("quarantined") else "correct"
        return Result(name, item, category, f"exit {proc.returncode}", seconds, mb)
    return Result(name, item, "silent", f"exit {proc.returncode}: {problem[:200]}", seconds, mb)


CATEGORIES = ("named", "correct", "crash", "silent", "unbounded", "lost", "setup failed")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default="", help="run the attempts whose name contains this")
    ap.add_argument("--results", default=str(ROOT / "bench" / "results" / "attacks.md"))
    args = ap.parse_args()
    chosen = {k: v for k, v in ATTEMPTS.items() if args.only in k}
    results = []
    for name, (item, make) in chosen.items():
        with tempfile.TemporaryDirectory(prefix="attack-") as d:
            r = run_attempt(name, item, make, Path(d))
        print(f"[{r.category:>9}] item {r.item:>2} {name} ({r.seconds:.1f} s, {r.peak_mb:.0f} MB): {r.detail}", flush=True)
        results.append(r)
    counts = {c: sum(r.category == c for r in results) for c in CATEGORIES}
    lines = [
        "# Attempts of issue 17, after the fixes",
        "",
        "Command: `uv run python bench/attacks.py`" + (f" --only {args.only!r}" if args.only else ""),
        f"Machine: {os.cpu_count()} cores; load average {os.getloadavg()[0]:.1f} at the end; memory cap {MAX_RSS >> 20} MB per process tree.",
        "",
        "| " + " | ".join(CATEGORIES[:-1]) + " | total |",
        "|" + "---|" * len(CATEGORIES),
        "| " + " | ".join(str(counts[c]) for c in CATEGORIES[:-1]) + f" | {len(results)} |",
        "",
        "| item | attempt | outcome | seconds | peak MB | what happened |",
        "|---|---|---|---|---|---|",
    ]
    lines += [f"| {r.item} | {r.name} | {r.category} | {r.seconds:.1f} | {r.peak_mb:.0f} | {r.detail.replace('|', '/')} |" for r in results]
    if counts["setup failed"]:
        lines.append(f"\n{counts['setup failed']} attempt(s) could not be set up (see the table).")
    if not args.only:
        Path(args.results).write_text("\n".join(lines) + "\n")
    print("\n".join(lines[5:8]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
