"""Bad inputs and faults against the real commands, each classified by what actually happened.

    uv run python bench/attacks.py                     # every attempt -> bench/results/attacks.md
    uv run python bench/attacks.py --only yaml         # attempts whose name contains "yaml"
    uv run python bench/attacks.py --item "29.4"       # attempts of one issue section or class
    # a run in parts (e.g. at the same time), each saved, then one results file from the parts:
    uv run python bench/attacks.py --item "29.1 every" --save every.json
    uv run python bench/attacks.py --skip-item "29.1 every" --save rest.json
    uv run python bench/attacks.py --combine every.json rest.json  # -> bench/results/attacks.md

Each attempt builds its input with the fixture generators (layouts named in their docstrings) or
from ../shared/data/real, runs one command in a subprocess (`python -c "...main()"`, the same code
as the console scripts) with its memory and time watched, and is classified (bench/attack_kit.py):
named / correct / crash / silent / unbounded / lost.

Two sets: issue 17's attempts (reconstructed from its text: the reporter's own scripts were not
published), and issue 29's classes, several members each: tampered finished datasets (29.1),
crashes where a named error belongs (29.2), silent wrong output (29.3) and unbounded runs (29.4).
An issue-29 item names its section, its class and the part of the code that answers it: [D] inputs,
output and disk, numbers, text, HDF5 layout, frame sizes, signals, caps; [B] the readers of bags,
RLDS, TFRecord and images; [C] integrity of finished datasets and shard checksums on --resume.
Item "29.1 every tampering [C]" holds every kind and member of converters/fixtures/tamper.py,
validated with its integrity manifest (named by "files match the integrity manifest") and with the
manifest rewritten over the edit (named by the kind's own consistency rule); it is the long part
of a run (`--item "29.1 every"` alone). Faults are real where the kernel can make them
(RLIMIT_FSIZE for EFBIG, FIFOs, /dev/zero, SIGTERM); a full disk during the merge and a lock file
the user may not create (as root) are injected by a prelude in the child.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import struct
import subprocess
import sys
import tarfile
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import psutil
from attack_kit import (
    ATTEMPTS, CATEGORIES, ENTRY, MAX_RSS, REAL, ROOT, TIME_LIMIT, Attempt, agibot, attempt, converted, drop_cache,
    quarantined, refused, replace_in_robot, run_attempt, small, validates,
)

# == issue 17 ========================================================================================

@attempt("corrupt media bytes in a copied mp4", "17.1")
def _(t):
    raw = agibot(t, 9001, small(9002, damaged_video=("hand_left_color", "flip_packet")))
    return Attempt(["agibot", str(raw), "--out", str(t / "out")], oracle=quarantined(t / "out", "hand_left_color.mp4: corrupt"))


@attempt("truncated faststart mp4", "17.1")
def _(t):
    raw = agibot(t, 9001, small(9002, damaged_video=("head_color", "truncate_faststart")))
    return Attempt(["agibot", str(raw), "--out", str(t / "out")], oracle=quarantined(t / "out", "corrupt or truncated video"))


@attempt("--overwrite with a corrupt mp4 keeps the old dataset", "17.1")
def _(t):
    old = converted(t)
    raw = agibot(t, small(9003, damaged_video=("head_color", "flip_packet")))
    return Attempt(["agibot", str(raw), "--out", str(old), "--overwrite"], phrase="corrupt", precious=old)


@attempt("validate --full finds a corrupt frame mid-GOP", "17.1")
def _(t):
    from converters.fixtures.lerobot import damage_mp4

    out = converted(t, "ds")
    video = sorted((out / "videos").rglob("*.mp4"))[0]
    damage_mp4(video, "flip_packet")
    return Attempt([str(out), "--full"], phrase="FAIL  every video frame decodes", command="validate")


@attempt("1-frame episode in a shard with longer ones", "17.3")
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


@attempt("TFRecord length field claims 2^60 bytes", "17.4")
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
    attempt(_name, "17.5")(_robot_attempt(_old, _new, _phrase))


@attempt("--robot is a directory", "17.5")
def _(t):
    (t / "robots").mkdir()
    return Attempt(["agibot", str(agibot(t)), "--robot", str(t / "robots") + "/", "--out", str(t / "out")], phrase="is a directory, not a YAML file")


@attempt("--robot with non-UTF-8 bytes", "17.5")
def _(t):
    p = replace_in_robot(t, "fps: 30\n", "fps: 30\n")
    p.write_bytes(p.read_bytes().replace(b"AgiBot", "AgiBot \u00e9".encode("latin-1"), 1))
    return Attempt(["agibot", str(agibot(t)), "--robot", str(p), "--out", str(t / "out")], phrase="not UTF-8 text")


@attempt("YAML alias bomb as --robot", "17.8")
def _(t):
    p = replace_in_robot(t, "fps: 30\n", "fps: 30\n")
    rows = ['a0: &a0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    rows += [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, 10)]
    p.write_text(p.read_text() + "\n".join(rows) + "\n")
    return Attempt(["agibot", str(agibot(t)), "--robot", str(p), "--out", str(t / "out")], phrase="aliases expand")


@attempt("column index 72 (real SO-101 v3.0)", "17.5")
def _(t):
    text = (ROOT / "tests/converters/data/so101_ros.yaml").read_text()
    p = t / "so101.yaml"
    p.write_text(text.replace("field: observation.state, names: [j0, j1, j2, j3, j4]", "field: observation.state, index: [0, 1, 2, 3, 72]"))
    return Attempt(["lerobot", str(REAL / "lerobot_v30_so101"), "--robot", str(p), "--out", str(t / "out")], phrase="mapping reads column 72")


@attempt("--shard-size -1", "17.5")
def _(t):
    return Attempt(["agibot", str(agibot(t)), "--shard-size", "-1", "--out", str(t / "out")], phrase="--shard-size: expected a whole number >= 1")


@attempt("--workers 0", "17.5")
def _(t):
    return Attempt(["agibot", str(agibot(t)), "--workers", "0", "--out", str(t / "out")], phrase="--workers: expected a whole number >= 1")


@attempt("unknown --episodes id", "17.5")
def _(t):
    return Attempt(["agibot", str(agibot(t)), "--episodes", "9001", "123", "--out", str(t / "out")], phrase="--episodes 123: not in the source")


def _edited(t: Path, edit: Callable[[Path], None], phrase: str, full: bool = False) -> Attempt:
    """A valid dataset changed by `edit`, then validated (`--full`: every frame decoded)."""
    out = converted(t, "ds")
    edit(out)
    return Attempt([str(out), *(["--full"] if full else [])], phrase=phrase, command="validate")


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
    attempt(_name, "17.6")(lambda t, _rel=_rel, _change=_change, _phrase=_phrase: _edited(t, _edit_json(_rel, _change), _phrase))


@attempt("truncated data parquet", "17.6")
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
            attempt(f"tampered {kind}-{m}, manifest present", "29.1 every tampering [C]")(lambda t, k=kind, m=m: _tampered(t, k, m, False))
            if kind not in manifest_only:
                attempt(f"tampered {kind}-{m}, manifest resealed", "29.1 every tampering [C]")(lambda t, k=kind, m=m: _tampered(t, k, m, True))


_register_tamperings()


def _v21(t: Path):
    from converters.fixtures import lerobot as fx

    root = fx.write_unitree_dataset(t / "src", [fx.unitree_episode(0), fx.unitree_episode(1)])
    return root


@attempt("duplicate archive member", "17.7")
def _(t):
    root = _v21(t)
    archive = t / "dup.tar.gz"
    with tarfile.open(archive, "w:gz") as tar:
        tar.add(root, arcname="ds")
        tar.add(root / "data/chunk-000/episode_000001.parquet", arcname="ds/data/chunk-000/episode_000000.parquet")
    return Attempt(["lerobot", str(archive), "--robot", "unitree_g1_dex1", "--out", str(t / "out")], phrase="appears twice")


@attempt("parquet holding another episode's rows", "17.7")
def _(t):
    root = _v21(t)
    d = root / "data/chunk-000"
    shutil.copy(d / "episode_000000.parquet", d / "episode_000001.parquet")
    return Attempt(["lerobot", str(root), "--robot", "unitree_g1_dex1", "--out", str(t / "out")],
                   oracle=quarantined(t / "out", "episode_index column holds 0"))


@attempt("tar.gz bomb (1 GiB of zeros)", "17.8")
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


@attempt("HDF5 declaring 10^8 rows", "17.8")
def _(t):
    import h5py

    raw = agibot(t)
    with h5py.File(raw / "proprio_stats/327/9002/proprio_stats.h5", "a") as f:
        del f["state/joint/position"]
        f.create_dataset("state/joint/position", shape=(10**8, 14), dtype="float64", chunks=True)
    return Attempt(["agibot", str(raw), "--out", str(t / "out")], oracle=quarantined(t / "out", "more than the"))


@attempt("--out inside the input", "17.10")
def _(t):
    raw = agibot(t)
    return Attempt(["agibot", str(raw), "--out", str(raw / "out")], phrase="inside the input")


@attempt("--overwrite a directory that is not a dataset", "17.10")
def _(t):
    d = t / "notes"
    d.mkdir()
    (d / "thesis.tex").write_text("x")

    return Attempt(["agibot", str(agibot(t)), "--out", str(d), "--overwrite"], phrase="not a LeRobot dataset", keep=d / "thesis.tex")


@attempt("--reencode a 15 fps source", "17.10")
def _(t):
    from converters.fixtures.agibot import expected_rgb
    from converters.fixtures.lerobot import write_mp4

    ep = small(9002)
    raw = agibot(t, 9001, ep)
    write_mp4(raw / "observations/327/9002/videos/head_color.mp4", [expected_rgb(ep, "head_color", i) for i in range(ep.n_frames)], ep.height, ep.width, 15)
    return Attempt(["agibot", str(raw), "--out", str(t / "out"), "--reencode"], oracle=quarantined(t / "out", "video runs at 15 fps"))


@attempt("episode with no active slot", "17.10")
def _(t):
    p = replace_in_robot(t, "fps: 30\n", "fps: 30\n")
    p.write_text(p.read_text().replace("    required: false\n", "").replace("    unit:", "    required: false\n    unit:"))
    raw = agibot(t, 9001, small(9002, drop_keys=(
        "state/joint/position", "state/effector/position", "action/joint/position", "action/effector/position",
        "state/head/position", "state/waist/position", "action/head/position", "action/waist/position", "action/robot/velocity")))
    return Attempt(["agibot", str(raw), "--robot", str(p), "--out", str(t / "out")], oracle=quarantined(t / "out", "no active slot"))


@attempt("a second run (and a --resume) on the same OUT while one writes", "17.2")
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


@attempt("kill -9 of the main process with --workers 2", "17.9")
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


@attempt("--demo leaves nothing in the temp dir", "17.9")
def _(t):
    before = set(Path(tempfile.gettempdir()).iterdir())

    def clean() -> str | None:
        new = [p for p in set(Path(tempfile.gettempdir()).iterdir()) - before if "rhinovla" in p.name or "agibot" in p.name]
        bad = validates(t / "out")()
        return bad or (f"left in {tempfile.gettempdir()}: {', '.join(p.name for p in new)}" if new else None)

    return Attempt(["agibot", "--demo", "--out", str(t / "out")], oracle=clean)


# == issue 29: reliability by class =================================================================
# item "29.<section> <class> [<owner>]": D = this branch's classes; B (readers of bags, RLDS,
# TFRecord, images) and C (integrity of finished datasets, shard checksums) are fixed elsewhere.

C_TAMPER = "29.1 tampering [C]"
D_OUT = "29.2 output and disk [D]"
D_PLAN = "29.2 resume plan [D]"
C_SHARD = "29.2 resume shards [C]"
D_VALUES = "29.2 values and JSON [D]"
B_RLDS = "29.2 RLDS metadata [B]"
D_TRAIN = "29.2 training data [D]"
D_NUMBERS = "29.3 numeric config [D]"
D_FAMILY = "29.3 mapping family [D]"
D_LAYOUT = "29.3 HDF5 layout [D]"
D_TEXT = "29.3 text fields [D]"
D_SIZE = "29.3 video frame size [D]"
B_DEPTH = "29.3 depth [B]"
B_TFREC = "29.3 TFRecord shards [B]"
B_BAGS = "29.3 bags [B]"
C_CHECKSUM = "29.3 resume checksums [C]"
D_FILES = "29.4 non-regular inputs, signals [D]"
D_SIZES = "29.4 sizes and counts [D]"
B_BOMBS = "29.4 image bombs [B]"
B_CLOCK = "29.4 clock jump [B]"
BOMB_RSS = 2 << 30  # a 48x64 conversion peaks near 1 GB; a decoded 30000x30000 picture is 1.8-2.7 GB more


def _agibot_run(t: Path, raw: Path, *extra: str) -> list[str]:
    return ["agibot", str(raw), "--out", str(t / "out"), *extra]


# -- 29.1 a finished dataset tampered with, then validated ------------------------------------------


def _table(path: Path, change: Callable) -> None:
    import pyarrow.parquet as pq

    t = pq.read_table(path)
    pq.write_table(change(t), path)


def _swap_rows(out: Path) -> None:
    import pyarrow as pa

    def change(t):
        idx = list(range(t.num_rows))
        idx[1], idx[2] = idx[2], idx[1]
        return t.take(pa.array(idx))

    _table(sorted((out / "data").rglob("*.parquet"))[0], change)


def _state_float64(out: Path) -> None:
    import pyarrow as pa
    import pyarrow.compute as pc

    def change(t):
        i = t.schema.get_field_index("observation.state")
        col = t.column(i)
        wide = pa.array([[float(x) for x in row] for row in col.to_pylist()], type=pa.list_(pa.float64(), 72))
        return t.set_column(i, pa.field("observation.state", wide.type), wide)

    assert pc is not None
    _table(sorted((out / "data").rglob("*.parquet"))[0], change)


def _videos(out: Path, view: str) -> list[Path]:
    return sorted((out / "videos" / f"observation.images.{view}").rglob("*.mp4"))


def _reencode(path: Path, frame_fn, size=None) -> None:
    """Decode `path`, change every frame with `frame_fn` (rgb array -> rgb array), encode it back (H.264, same fps)."""
    import av
    import numpy as np

    with av.open(str(path)) as c:
        s = c.streams.video[0]
        rate = s.average_rate
        frames = [f.to_ndarray(format="rgb24") for f in c.decode(s)]
    frames = frame_fn(frames)
    h, w = size or frames[0].shape[:2]
    tmp = path.with_suffix(".tmp.mp4")
    with av.open(str(tmp), "w") as o:
        st = o.add_stream("libx264", rate=rate, options={"preset": "ultrafast", "crf": "18"})
        st.width, st.height, st.pix_fmt = w, h, "yuv420p"
        for i, img in enumerate(frames):
            if img.shape[:2] != (h, w):
                import cv2

                img = cv2.resize(img, (w, h))
            vf = av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="rgb24")
            vf.pts = i
            for p in st.encode(vf):
                o.mux(p)
        for p in st.encode(None):
            o.mux(p)
    tmp.replace(path)


def _jsonl_edit(rel: str, change: Callable[[list], None]) -> Callable[[Path], None]:
    def edit(out: Path) -> None:
        p = out / rel
        rows = [json.loads(x) for x in p.read_text().splitlines() if x.strip()]
        change(rows)
        p.write_text("".join(json.dumps(r) + "\n" for r in rows))

    return edit


def _first_video_feature(doc: dict) -> dict:
    return next(v for v in doc["features"].values() if v.get("dtype") == "video")


def _image_stats_mean(doc: dict) -> None:
    key = next(k for k in doc if k.startswith("observation.images.") and "rgb" in k)
    doc[key]["mean"] = [[[0.9]], [[0.1]], [[0.5]]]


def _episodes_file_index(out: Path) -> None:
    import pyarrow as pa

    def change(t):
        col = "data/file_index"
        return t.set_column(t.schema.get_field_index(col), col, pa.array([7] * t.num_rows, type=t.schema.field(col).type))

    _table(sorted((out / "meta" / "episodes").rglob("*.parquet"))[0], change)


TAMPERINGS: dict[str, tuple[Callable[[Path], None], bool]] = {
    "two frames swapped in the data": (_swap_rows, False),
    "state stored as float64": (_state_float64, False),
    "a video's colours inverted": (lambda o: _reencode(_videos(o, "head_rgb")[0], lambda fs: [255 - f for f in fs]), True),
    "a video replaced by another camera's": (lambda o: shutil.copy(_videos(o, "left_wrist_rgb")[0], _videos(o, "head_rgb")[0]), True),
    "a video at half resolution": (lambda o: _reencode(_videos(o, "head_rgb")[0], lambda fs: fs, size=(24, 32)), True),
    "two video frames swapped": (lambda o: _reencode(_videos(o, "head_rgb")[0], lambda fs: [fs[1], fs[0], *fs[2:]]), True),
    "image statistics edited": (_edit_json("meta/stats.json", _image_stats_mean), False),
    "info.json video shape edited": (_edit_json("meta/info.json", lambda d: _first_video_feature(d).update(shape=[96, 128, 3])), False),
    "info.json depth_unit edited": (_edit_json("meta/info.json", lambda d: d["features"]["observation.images.head_depth"]["info"].update(depth_unit="m")), False),
    "sidecar view map edited": (_edit_json("meta/rhinovla.json", lambda d: next(iter(d["view_map"].values())).update(role="front")), False),
    "sidecar mapping document edited": (_edit_json("meta/rhinovla.json", lambda d: d["mapping"].update(fps=15) if isinstance(d.get("mapping"), dict) else d.update(mapping={"fps": 15})), False),
    "sidecar slot_schema_sha256 edited": (_edit_json("meta/rhinovla.json", lambda d: d.update(slot_schema_sha256="0" * 64)), False),
    "sidecar task text differs from tasks.parquet": (_jsonl_edit("meta/rhinovla_episodes.jsonl", lambda rows: rows[0].update(task="Juggle three eggs")), False),
    "two sidecar entries claim one source episode": (_jsonl_edit("meta/rhinovla_episodes.jsonl", lambda rows: rows[1].update(source=rows[0]["source"])), False),
    "sub-task frames differ from the language columns": (_jsonl_edit("meta/rhinovla_episodes.jsonl", lambda rows: rows[0]["subtasks"][0].update(end_frame=3)), False),
    "meta/episodes file_index names a missing file": (_episodes_file_index, False),
}
for _name, (_edit, _full) in TAMPERINGS.items():
    attempt(f"tampered: {_name}", C_TAMPER)(lambda t, _edit=_edit, _full=_full: _edited(t, _edit, "INVALID", _full))


# -- 29.2 crashes where a named error belongs -------------------------------------------------------

DENY_LOCK = """
import errno, os
_open = os.open
def _deny(path, flags, *a, **k):
    if str(path).endswith(".lock"):
        raise PermissionError(errno.EACCES, "Permission denied", str(path))
    return _open(path, flags, *a, **k)
os.open = _deny
"""


@attempt("--out parent not writable (EACCES on the lock file)", D_OUT)
def _(t):
    parent = t / "ro"
    parent.mkdir()
    prelude = ""
    if os.geteuid() == 0:  # root writes into a read-only directory: the kernel's answer to a user is injected
        prelude = DENY_LOCK
    else:
        parent.chmod(0o555)
    return Attempt(_agibot_run(parent, agibot(t)), phrase="cannot create the output's lock file", prelude=prelude)


@attempt("--out a dangling symlink", D_OUT)
def _(t):
    (t / "out").symlink_to(t / "nowhere")
    return Attempt(_agibot_run(t, agibot(t)), phrase="is a symbolic link")


@attempt("--out a symlink loop", D_OUT)
def _(t):
    (t / "out").symlink_to(t / "out")
    return Attempt(_agibot_run(t, agibot(t)), phrase="is a symbolic link")


@attempt("--out a file", D_OUT)
def _(t):
    (t / "out").write_text("notes")
    return Attempt(_agibot_run(t, agibot(t), "--overwrite"), phrase="exists and is not a directory", keep=t / "out")


@attempt("--out under a file", D_OUT)
def _(t):
    (t / "f").write_text("notes")
    return Attempt(["agibot", str(agibot(t)), "--out", str(t / "f" / "out")], phrase="is a file, not a directory")


@attempt("disk full writing shards (real EFBIG: RLIMIT_FSIZE 20 kB)", D_OUT)
def _(t):
    return Attempt(_agibot_run(t, agibot(t)), phrase="file too large", fsize=20_000)


MERGE_FULL = """
import errno, rhinovla_data.write.shards as _s
def _full(root, *a, **k):
    raise OSError({code}, __import__("os").strerror({code}), str(root) + "/meta/rhinovla.json")
_s.write_sidecar = _full
"""


@attempt("disk full during the merge (ENOSPC injected)", D_OUT)
def _(t):
    return Attempt(_agibot_run(t, agibot(t), "--shard-size", "1"), phrase="no space left on the device while merging",
                   prelude=MERGE_FULL.format(code=28))


@attempt("file too large during the merge under --overwrite (EFBIG injected)", D_OUT)
def _(t):
    old = converted(t, "out")
    return Attempt(_agibot_run(t, agibot(t, 9003, 9004), "--shard-size", "1", "--overwrite"), phrase="the dataset already there was not replaced",
                   prelude=MERGE_FULL.format(code=27), precious=old)


@attempt("disk full writing shards under --overwrite (real EFBIG)", D_OUT)
def _(t):
    old = converted(t, "out")
    return Attempt(_agibot_run(t, agibot(t, 9003, 9004), "--overwrite"), phrase="the dataset already there was not replaced",
                   fsize=20_000, precious=old)


def _interrupted(t: Path, raw: Path, shard_size: int = 1) -> Path:
    """A conversion stopped after its shards and before the merge (the state kill -9 leaves); returns the work dir."""
    import rhinovla_data.write.shards as shards
    from converters.agibot import convert
    from rhinovla_data.write.shards import RunOptions

    real = shards._merge

    def stop(*a, **k):
        raise KeyboardInterrupt

    shards._merge = stop
    try:
        convert(raw, t / "out", options=RunOptions(shard_size=shard_size, progress=False))
    except KeyboardInterrupt:
        pass
    finally:
        shards._merge = real
    return t / ".out.work"


@attempt("truncated plan.json on --resume", D_PLAN)
def _(t):
    raw = agibot(t)
    plan = _interrupted(t, raw) / "plan.json"
    plan.write_bytes(plan.read_bytes()[:40])
    return Attempt(_agibot_run(t, raw, "--shard-size", "1", "--resume"), phrase="--resume cannot reuse them safely")


@attempt("plan.json not JSON on --resume", D_PLAN)
def _(t):
    raw = agibot(t)
    (_interrupted(t, raw) / "plan.json").write_bytes(b"\xff\xfe garbage")
    return Attempt(_agibot_run(t, raw, "--shard-size", "1", "--resume"), phrase="--resume cannot reuse them safely")


def _resumed_whole(t: Path, n: int) -> Callable[[], str | None]:
    def check() -> str | None:
        from rhinovla_data.contract.sidecar import read_sidecar

        bad = validates(t / "out")()
        if bad:
            return bad
        got = read_sidecar(t / "out")["episode_count"]
        return None if got == n else f"{got} of {n} episodes"

    return check


@attempt("a finished shard's parquet truncated, then --resume", C_SHARD)
def _(t):
    raw = agibot(t)
    work = _interrupted(t, raw)
    p = sorted((work / "shards" / "shard-00000" / "data").rglob("*.parquet"))[0]
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    return Attempt(_agibot_run(t, raw, "--shard-size", "1", "--resume"), oracle=_resumed_whole(t, 2))


def _robot_value(old: str, new: str, phrase: str):
    def make(t):
        return Attempt(_agibot_run(t, agibot(t), "--robot", str(replace_in_robot(t, old, new))), phrase=phrase)

    return make


for _v in ("9223372036854775808", "18446744073709551616", "-3", "1.5", "true"):
    attempt(f"instance_id: {_v}", D_VALUES)(_robot_value("instance_id: 0\n", f"instance_id: {_v}\n", "instance_id: expected an integer in [0, "))


def _bad_task_info(data: bytes, phrase: str):
    def make(t):
        raw = agibot(t)
        (raw / "task_info" / "task_327.json").write_bytes(data)
        return Attempt(_agibot_run(t, raw), oracle=quarantined(t / "out", phrase))

    return make


attempt("task_info with invalid UTF-8", D_VALUES)(_bad_task_info('[{"episode_id": 9001, "task_name": "caf\u00e9"}]'.encode("latin-1"), "task_info is not UTF-8 text"))
attempt("task_info truncated", D_VALUES)(_bad_task_info(b'[{"episode_id": 9001, "task_na', "task_info is not valid JSON"))


@attempt("A2D data_info.json with invalid UTF-8", D_VALUES)
def _(t):
    from converters.fixtures.agibot import A2DEpisode, write_a2d_episode

    root = t / "a2d"
    for eid in (12052353, 12052354):
        write_a2d_episode(root, A2DEpisode(eid))
    next(root.rglob("data_info.json")).write_bytes(b'{"task_name": "\xff"}')
    return Attempt(["agibot", str(root), "--out", str(t / "out")], oracle=quarantined(t / "out", "data_info.json is not UTF-8 text"))


def _v21_damaged(rel: str, data: bytes, phrase: str):
    def make(t):
        root = _v21(t)
        (root / rel).write_bytes(data)
        return Attempt(["lerobot", str(root), "--robot", "unitree_g1_dex1", "--out", str(t / "out")], oracle=refused(t / "out", phrase))

    return make


attempt("LeRobot info.json with invalid UTF-8", D_VALUES)(_v21_damaged("meta/info.json", b'{"fps": 30, "name": "\xff"}', "info.json is not UTF-8 text"))
attempt("LeRobot episodes.jsonl not JSON", D_VALUES)(_v21_damaged("meta/episodes.jsonl", b'{"episode_index": 0, "len\n', "episodes.jsonl is not valid JSON"))


def _rlds(t: Path, episodes=None, shards: int = 1) -> Path:
    from converters.fixtures import oxe as fx

    return fx.write_rlds(t / "bridge", "bridge", episodes or [fx.OxeEpisode(seed=i, n_steps=6) for i in range(4)], shards=shards)


@attempt("RLDS features.json not JSON", B_RLDS)
def _(t):
    src = _rlds(t)
    (src / "features.json").write_bytes(b'{"featuresDict": {"features": ')
    return Attempt(["oxe", str(src), "--dataset", "bridge", "--out", str(t / "out")], oracle=refused(t / "out", "features.json"))


def _mix_file(t: Path, datasets: list[Path], **top) -> Path:
    import yaml

    p = t / "mix.yaml"
    p.write_text(yaml.safe_dump({"datasets": [{"name": d.name, "path": str(d)} for d in datasets], **top}, sort_keys=False))
    return p


def _mix_text(t: Path, text: str) -> Path:
    p = t / "mix.yaml"
    p.write_text(text)
    return p


def _nan_weight(t: Path) -> Path:
    ds = converted(t, "ds")
    return _mix_text(t, f"datasets:\n  - {{name: ds, path: {ds}, weight: .nan}}\n")


@attempt("mixture weight .nan (rhinovla-mix)", D_TRAIN)
def _(t):
    return Attempt([str(_nan_weight(t)), "--dry-run"], phrase="weight: expected a finite number > 0, got nan", command="mix")


@attempt("mixture weight .nan (rhinovla-train)", D_TRAIN)
def _(t):
    return Attempt(["--mix", str(_nan_weight(t)), "--preset", "tiny", "--max-steps", "1", "--out", str(t / "run"), "--no-progress"],
                   phrase="weight: expected a finite number > 0, got nan", command="train")


def _damaged_mix(t: Path, rel: str, keep: float) -> Path:
    ds = converted(t, "ds")
    f = sorted(ds.glob(rel))[0]
    f.write_bytes(f.read_bytes()[: int(f.stat().st_size * keep)])
    return _mix_file(t, [ds])


@attempt("mixture dataset mp4 truncated (training loader)", D_TRAIN)
def _(t):
    mix = _damaged_mix(t, "videos/observation.images.head_rgb/*/*.mp4", 0.0)
    return Attempt([str(mix), "--batches", "1", "--batch-size", "4"], phrase="cannot be decoded", command="mix")


@attempt("mixture dataset parquet truncated (training loader)", D_TRAIN)
def _(t):
    mix = _damaged_mix(t, "data/*/*.parquet", 0.5)
    return Attempt([str(mix), "--batches", "1", "--batch-size", "4"], phrase="unreadable parquet", command="mix")


# -- 29.3 silent wrong output -------------------------------------------------------------------------


def _mix_number(top: str, phrase: str):
    def make(t):
        ds = converted(t, "ds")
        return Attempt([str(_mix_text(t, f"{top}\ndatasets:\n  - {{name: ds, path: {ds}}}\n")), "--dry-run"], phrase=phrase, command="mix")

    return make


for _name, (_top, _phrase) in {
    "mixture alpha .nan": ("alpha: .nan", "alpha: expected a finite number >= 0, got nan"),
    "mixture alpha .inf": ("alpha: .inf", "alpha: expected a finite number >= 0, got inf"),
    "loss weight .nan": ("loss_weights: {arm_0: .nan}", "loss_weights.arm_0: expected a finite number >= 0, got nan"),
    "loss weight .inf": ("loss_weights: {grippers: .inf}", "loss_weights.grippers: expected a finite number >= 0, got inf"),
    "loss weight -1": ("loss_weights: {base: -1}", "loss_weights.base: expected a finite number >= 0, got -1"),
    "every loss weight 0": ("loss_weights: {arm_0: 0, arm_1: 0, grippers: 0, hand_0: 0, hand_1: 0, head: 0, torso: 0, folded_leg: 0, waist: 0, base: 0}",
                            "has weight 0, so the loss would be exactly 0"),
}.items():
    attempt(_name, D_NUMBERS)(_mix_number(_top, _phrase))


for _opt, _val, _cmd, _phrase in [
    ("--batch-size", "0", "train", "argument --batch-size: expected a whole number >= 1"),
    ("--lr", "nan", "train", "argument --lr: expected a finite number > 0"),
    ("--workers", "-1", "train", "argument --workers: expected a whole number >= 0"),
    ("--batch-size", "0", "mix", "argument --batch-size: expected a whole number >= 1"),
    ("--batches", "-2", "mix", "argument --batches: expected a whole number >= 1"),
]:
    def _make(t, _opt=_opt, _val=_val, _cmd=_cmd, _phrase=_phrase):
        argv = ["--mix", "configs/mix.yaml", "--out", str(t / "run")] if _cmd == "train" else ["configs/mix.yaml"]
        return Attempt([*argv, f"{_opt}={_val}"], phrase=_phrase, command=_cmd)

    attempt(f"rhinovla-{_cmd} {_opt} {_val}", D_NUMBERS)(_make)


@attempt("agibot with an OXE robot YAML", D_FAMILY)
def _(t):
    from rhinovla_data.contract.mapping import robot_mappings

    p = t / "bridge.yaml"
    p.write_text(Path(robot_mappings()["oxe_bridge"].path).read_text())
    return Attempt(_agibot_run(t, agibot(t), "--robot", str(p)), phrase="converter: 'oxe', but this is `rhinovla-convert agibot`")


@attempt("lerobot with an AgiBot robot YAML", D_FAMILY)
def _(t):
    return Attempt(["lerobot", str(_v21(t)), "--robot", "agibot_g1", "--out", str(t / "out")], phrase="converter: 'agibot', but this is `rhinovla-convert lerobot`")


def _h5_field(key: str, reshape):
    def make(t):
        import h5py

        raw = agibot(t)
        with h5py.File(raw / "proprio_stats/327/9002/proprio_stats.h5", "a") as f:
            old = f[key][()]
            del f[key]
            f.create_dataset(key, data=reshape(old))
        return Attempt(_agibot_run(t, raw), oracle=quarantined(t / "out", f"field {key}: shape"))

    return make


attempt("HDF5 (T, 14, 2) joints flattened", D_LAYOUT)(_h5_field("state/joint/position", lambda a: __import__("numpy").stack([a, a], axis=-1)))
attempt("HDF5 (T, 2, 1) effector", D_LAYOUT)(_h5_field("state/effector/position", lambda a: a[:, :, None]))
attempt("HDF5 (T, 7, 2) action joints", D_LAYOUT)(_h5_field("action/joint/position", lambda a: a.reshape(a.shape[0], 7, 2)))


def _task_value(value, expect_named: bool):
    def make(t):
        raw = agibot(t)
        p = raw / "task_info" / "task_327.json"
        doc = json.loads(p.read_text())
        doc[1]["task_name"] = value
        p.write_text(json.dumps(doc))
        if expect_named:
            return Attempt(_agibot_run(t, raw), oracle=quarantined(t / "out", "task_name: expected text"))

        def ok():
            from rhinovla_data.contract.sidecar import read_sidecar

            tasks = [e["task"] for e in read_sidecar(t / "out", episodes=True)["episodes"]]
            return None if not any("[" in x or "{" in x for x in tasks) and any("; " in x for x in tasks) else f"tasks {tasks}"

        return Attempt(_agibot_run(t, raw), oracle=ok)

    return make


attempt("list-valued task_name", D_TEXT)(_task_value(["Pick the snack", "place it in the basket"], False))
attempt("dict-valued task_name", D_TEXT)(_task_value({"en": "Pick the snack"}, True))
attempt("number as task_name", D_TEXT)(_task_value(42, True))


def _size_change(codec: str, segments):
    def make(t):
        from converters.fixtures.agibot import COLOR_CAMERAS, expected_rgb
        from converters.fixtures.lerobot import write_mp4, write_size_change_mp4

        eps = [small(9001), small(9002)]
        raw = agibot(t, *eps)
        for ep in eps:
            for cam in COLOR_CAMERAS:  # every episode in one codec: the views are stream-copied
                frames = [expected_rgb(ep, cam, i) for i in range(ep.n_frames)]
                path = raw / f"observations/327/{ep.episode_id}/videos/{cam}.mp4"
                h, w = segments[0][:2]
                if ep.episode_id == 9002 and cam == "head_color":
                    write_size_change_mp4(path, frames, segments, 30, codec)
                elif codec == "h264":
                    write_mp4(path, frames, h, w, 30)
                else:
                    write_size_change_mp4(path, frames, [(h, w, ep.n_frames)], 30, codec)
        return Attempt(_agibot_run(t, raw), oracle=quarantined(t / "out", f"frame {segments[0][2]} is"))

    return make


attempt("H.264 64x48 -> 32x24 after 6 frames, every episode H.264", D_SIZE)(_size_change("h264", [(48, 64, 6), (24, 32, 6)]))
attempt("VP9 camera grows mid-file", D_SIZE)(_size_change("vp9", [(24, 32, 6), (48, 64, 6)]))
attempt("AV1 camera shrinks after 10 frames", D_SIZE)(_size_change("av1", [(48, 64, 10), (32, 48, 2)]))


def _depth(change):
    def make(t):
        import cv2
        import numpy as np

        raw = agibot(t)
        d = raw / "observations/327/9002/depth"
        change(d, cv2, np)
        return Attempt(_agibot_run(t, raw), oracle=refused(t / "out", "head_depth_000003", "depth"))

    return make


attempt("8-bit depth PNG", B_DEPTH)(_depth(lambda d, cv2, np: [cv2.imwrite(str(p), np.full((48, 64), 7, np.uint8)) for p in sorted(d.glob("*.png"))]))
attempt("a depth frame of another size", B_DEPTH)(_depth(lambda d, cv2, np: cv2.imwrite(str(d / "head_depth_000003.png"), np.full((24, 32), 900, np.uint16))))


def _shard(t: Path) -> tuple[Path, Path]:
    src = _rlds(t, shards=2)
    return src, sorted(src.glob("*.tfrecord*"))[1]


@attempt("TFRecord: an empty (0-byte) shard", B_TFREC)
def _(t):
    src, shard = _shard(t)
    shard.write_bytes(b"")
    return Attempt(["oxe", str(src), "--dataset", "bridge", "--out", str(t / "out")], oracle=refused(t / "out", shard.name))


@attempt("TFRecord: a FIFO as a shard", B_TFREC)
def _(t):
    src, shard = _shard(t)
    shard.unlink()
    os.mkfifo(shard)
    return Attempt(["oxe", str(src), "--dataset", "bridge", "--out", str(t / "out")], oracle=refused(t / "out", shard.name), time_limit=120)


def _bag(t: Path, **kw) -> tuple[Path, Path]:
    from converters.fixtures import rosbag as fx

    bag = fx.write_bag(t / "bags", fx.FixtureBag("b0", **kw))
    fx.write_bag(t / "bags", fx.FixtureBag("b1", seed=5))
    return bag, fx.write_mapping(t / "map.yaml")


def _bag_rows(out: Path, source: str) -> tuple[dict, "np.ndarray"] | str:
    """The sidecar entry of the episode converted from `source` and its (T, 72) observation.state rows."""
    import numpy as np
    import pyarrow.parquet as pq

    from rhinovla_data.contract.sidecar import read_sidecar

    if not out.exists():
        return f"{out} not written"
    eps = [e for e in read_sidecar(out, episodes=True)["episodes"] if e["source"] == source]
    if len(eps) != 1:
        return f"{len(eps)} episodes converted from {source}"
    rows = [pq.read_table(p, columns=["episode_index", "observation.state"]).to_pydict() for p in sorted((out / "data").rglob("*.parquet"))]
    state = [s for r in rows for i, s in zip(r["episode_index"], r["observation.state"]) if i == eps[0]["episode_index"]]
    return eps[0], np.asarray(state, np.float32)


def _reference_state(bag: Path, mapping: Path) -> "np.ndarray":
    """(T, 72) state the reader gives `bag` as recorded (rhinovla_data.sources.bag_read through converters.rosbag)."""
    import numpy as np

    from converters import rosbag

    m = rosbag.load_mapping(mapping)
    (ref,) = rosbag.segment_refs(rosbag.discover([bag]), m, rosbag.Settings())
    return np.asarray(rosbag.load_episode(ref, m, rosbag.Settings()).arrays.state, np.float32)


@attempt("bag metadata.yaml removed", B_BAGS)
def _(t):
    """README (ROS bags): a bag directory without metadata.yaml is read as bare storage files, each with a
    warning naming the fix (`ros2 bag reindex DIR`), never skipped or read silently. Correct when the bag
    converts to the same state as with its metadata.yaml, the warning is in the output and in the episode's
    warnings, and the other bag converts too."""
    import numpy as np

    bag, mapping = _bag(t)
    want = _reference_state(bag, mapping)
    (bag / "metadata.yaml").unlink()
    note = f"no metadata.yaml in {bag}: read as a bare mcap storage file"

    def same(code: int, text: str) -> str | None:
        if code != 0:
            return f"exit {code}: {text.strip()[-160:]}"
        if note not in text or f"ros2 bag reindex {bag}" not in text:
            return f"no warning with {note!r} and the reindex fix in the output"
        got = _bag_rows(t / "out", "b0")
        if isinstance(got, str):
            return got
        entry, state = got
        if not any(note in w for w in entry["warnings"]):
            return f"the episode's warnings do not hold {note!r}: {entry['warnings']}"
        if state.shape != want.shape or not np.array_equal(state, want):
            return f"state {state.shape} differs from the bag read with its metadata.yaml {want.shape}"
        other = _bag_rows(t / "out", "b1")
        return other if isinstance(other, str) else validates(t / "out")()

    return Attempt(["rosbag", str(t / "bags"), "--mapping", str(mapping), "--out", str(t / "out")], oracle=same)


def _clock_bag(t: Path, jump_s: float, log: bool) -> Path:
    """Bag b0's header stamps from 1 s on shifted by `jump_s` (log: the recorder's clock jumped too, as
    an NTP step or a clock reset on the recording machine does; else only the sensor's header clock)."""
    _bag(t, clock_jump=("*", 1.0, jump_s), jump_log=log)
    return t / "map.yaml"


def _back_jump(log: bool):
    """README (ROS bags, clock jumps): a message stamped more than --max-gap-ms before an earlier one of
    its topic quarantines the bag naming topic and message; the other bag converts and validates."""

    def make(t):
        mapping = _clock_bag(t, -0.9, log)
        named = quarantined(t / "out", "clock jumps back 0.")

        def check(code: int, text: str) -> str | None:
            if code != 0:
                return f"exit {code}: {text.strip()[-160:]}"
            if named():
                b0 = _bag_rows(t / "out", "b0")
                return named() if isinstance(b0, str) else f"b0 not quarantined: converted with {len(b0[1])} frames, warnings {b0[0]['warnings']}"
            other = _bag_rows(t / "out", "b1")
            return other if isinstance(other, str) else validates(t / "out")()

        return Attempt(["rosbag", str(t / "bags"), "--mapping", str(mapping), "--out", str(t / "out")], oracle=check, named_oracle=True)

    return make


attempt("bag header clock jumps 0.9 s backwards", B_BAGS)(_back_jump(False))
attempt("bag clock jumps 0.9 s backwards (header and recorder clocks)", B_BAGS)(_back_jump(True))


def _checksum_reference(t: Path, raw: Path) -> dict[str, str]:
    import hashlib

    from converters.agibot import convert
    from rhinovla_data.write.shards import RunOptions

    convert(raw, t / "ref", options=RunOptions(shard_size=1, progress=False))
    return {str(p.relative_to(t / "ref")): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted((t / "ref" / "videos").rglob("*.mp4"))}


@attempt("--resume over a finished shard whose mp4 is another episode's", C_CHECKSUM)
def _(t):
    import hashlib

    raw = agibot(t)
    want = _checksum_reference(t, raw)
    work = _interrupted(t, raw)
    a, b = (sorted((work / "shards" / s / "videos" / "observation.images.head_rgb").rglob("*.mp4")) for s in ("shard-00000", "shard-00001"))
    shutil.copy(b[0], a[0])  # a finished shard's video is now the next episode's: same size, same frame count

    def same() -> str | None:
        got = {str(p.relative_to(t / "out")): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted((t / "out" / "videos").rglob("*.mp4"))}
        return None if got == want else "the resumed dataset's videos differ from a clean conversion's"

    return Attempt(_agibot_run(t, raw, "--shard-size", "1", "--resume"), oracle=same)


# -- 29.4 unbounded -------------------------------------------------------------------------------------


def _fifo(path: Path) -> Path:
    if path.exists() or path.is_symlink():
        path.unlink()
    os.mkfifo(path)
    return path


@attempt("FIFO as the robot YAML", D_FILES)
def _(t):
    return Attempt(_agibot_run(t, agibot(t), "--robot", str(_fifo(t / "robot.yaml"))), phrase="is a FIFO (named pipe), not a YAML file", time_limit=120)


@attempt("FIFO as the mixture YAML", D_FILES)
def _(t):
    return Attempt([str(_fifo(t / "mix.yaml")), "--dry-run"], phrase="is a FIFO (named pipe), not a YAML file", command="mix", time_limit=120)


@attempt("/dev/zero as the robot YAML", D_FILES)
def _(t):
    return Attempt(_agibot_run(t, agibot(t), "--robot", "/dev/zero"), phrase="is a character device, not a YAML file", time_limit=120)


def _fifo_in_tree(rel: str, phrase: str):
    def make(t):
        raw = agibot(t)
        _fifo(raw / rel)
        return Attempt(_agibot_run(t, raw), oracle=quarantined(t / "out", phrase), time_limit=120)

    return make


attempt("FIFO as an HDF5 file", D_FILES)(_fifo_in_tree("proprio_stats/327/9002/proprio_stats.h5", "is a FIFO (named pipe), not an HDF5 file"))
attempt("FIFO as task_info", D_FILES)(_fifo_in_tree("task_info/task_327.json", "is a FIFO (named pipe), not a task_info"))
attempt("FIFO as a camera mp4", D_FILES)(_fifo_in_tree("observations/327/9002/videos/head_color.mp4", "is a FIFO (named pipe), not a video file"))
attempt("FIFO as a depth PNG", D_FILES)(_fifo_in_tree("observations/327/9002/depth/head_depth_000004.png", "is a FIFO (named pipe), not an image file"))


@attempt("directory as an HDF5 file", D_FILES)
def _(t):
    raw = agibot(t)
    h5 = raw / "proprio_stats/327/9002/proprio_stats.h5"
    h5.unlink()
    h5.mkdir()
    return Attempt(_agibot_run(t, raw), oracle=quarantined(t / "out", "is a directory, not an HDF5 file"))


STUCK_LOADER = """
import os, pathlib
import converters.agibot as _agibot
_real = _agibot.load_episode
def _stuck(raw_root, ref, mapping):
    if ref.episode_id == "9004":
        pathlib.Path(os.environ["STUCK_MARK"]).touch()
        open(os.environ["STUCK_FIFO"]).read()  # blocks in the kernel, no writer ever comes
    return _real(raw_root, ref, mapping)
_agibot.load_episode = _stuck
"""


def _sigterm_when_stuck(t: Path):
    def during(proc: subprocess.Popen) -> str | None:
        deadline = time.time() + 240
        while time.time() < deadline and proc.poll() is None and not (t / "stuck").exists():
            time.sleep(0.1)
        if proc.poll() is not None:
            return f"ended (exit {proc.returncode}) before its loader got stuck"
        family = [proc.pid, *(c.pid for c in psutil.Process(proc.pid).children(recursive=True))]
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(60)
        except subprocess.TimeoutExpired:
            return "still running 60 s after SIGTERM"
        time.sleep(1)
        alive = [p for p in family if psutil.pid_exists(p) and psutil.Process(p).status() != psutil.STATUS_ZOMBIE]
        if alive:
            return f"{len(alive)} process(es) left running after SIGTERM"
        return None if proc.returncode == 128 + signal.SIGTERM else f"exit {proc.returncode}"

    return during


def _stuck_run(workers: int):
    def make(t):
        raw = agibot(t, 9001, 9002, 9003, 9004)
        os.mkfifo(t / "pipe")
        os.environ["STUCK_FIFO"], os.environ["STUCK_MARK"] = str(t / "pipe"), str(t / "stuck")  # read by the child (its env is a copy)
        return Attempt(_agibot_run(t, raw, "--shard-size", "2", "--workers", str(workers)), prelude=STUCK_LOADER, during=_sigterm_when_stuck(t),
                       ok="ended with 143 and no process left (the unfinished work is for --resume)", time_limit=300)

    return make


attempt("SIGTERM to a conversion stuck in its loader", D_FILES)(_stuck_run(1))
attempt("SIGTERM to a conversion stuck in a worker (--workers 2)", D_FILES)(_stuck_run(2))


@attempt("image_size: 30000 in a mixture", D_SIZES)
def _(t):
    ds = converted(t, "ds")
    return Attempt([str(_mix_text(t, f"image_size: 30000\ndatasets:\n  - {{name: ds, path: {ds}}}\n")), "--batches", "1", "--batch-size", "8"],
                   phrase="image_size: expected an integer > 0 and <= 2048", command="mix")


def _tar_of_repeated_headers(path: Path, dataset: Path, n: int) -> Path:
    """`dataset` packed, then `n` copies of one empty-directory member (512 bytes each), gzip'ed as
    they are written: a 1.3 GB tar stream in a few MB, built in seconds."""
    import io
    import tarfile
    import zlib

    head = tarfile.TarInfo("ds/empty/")
    head.type = tarfile.DIRTYPE
    block = head.tobuf(tarfile.GNU_FORMAT)
    buf = io.BytesIO()
    tar = tarfile.open(fileobj=buf, mode="w", format=tarfile.GNU_FORMAT)
    tar.add(dataset, arcname="ds")
    body = buf.getvalue()[: tar.offset]  # the dataset's members, before the end-of-archive blocks
    tar.close()
    comp = zlib.compressobj(1, zlib.DEFLATED, 31)  # wbits 31: a gzip stream
    with open(path, "wb") as f:
        f.write(comp.compress(body))
        chunk = block * 2048
        for _ in range(n // 2048):
            f.write(comp.compress(chunk))
        f.write(comp.compress(b"\0" * 1024))
        f.write(comp.flush())
    return path


@attempt("tar with 2.5 M empty directory members", D_SIZES)
def _(t):
    archive = _tar_of_repeated_headers(t / "bomb.tar.gz", _v21(t), 2_500_000)
    return Attempt(["lerobot", str(archive), "--robot", "unitree_g1_dex1", "--out", str(t / "out")], oracle=refused(t / "out", "members (rule: no archive bombs"))


def _tar_with(t: Path, info, phrase: str) -> Attempt:
    """The v2.1 fixture dataset packed with one more member `info` (a tarfile.TarInfo, empty)."""
    import io
    import tarfile

    archive = t / "extra.tar.gz"
    with tarfile.open(archive, "w:gz", format=tarfile.GNU_FORMAT) as tar:
        tar.add(_v21(t), arcname="ds")
        tar.addfile(info, io.BytesIO(b"") if info.isfile() else None)
    return Attempt(["lerobot", str(archive), "--robot", "unitree_g1_dex1", "--out", str(t / "out")], oracle=refused(t / "out", phrase))


@attempt("tar member name of 1 MB", D_SIZES)
def _(t):
    return _tar_with(t, tarfile.TarInfo("ds/" + "n" * (1 << 20) + ".json"), "a member name of")


@attempt("tar path 400 directories deep", D_SIZES)
def _(t):
    info = tarfile.TarInfo("ds/" + "/".join(["d"] * 400))
    info.type = tarfile.DIRTYPE
    return _tar_with(t, info, "directories deep")


def _long_h5(key: str, phrase: str | None, rows: int = 8_000_000):
    """`key` declaring `rows` rows; `phrase`: the quarantine reason expected (None: an index array of a
    dense action, left unread with a warning, so the episode converts)."""
    def make(t):
        import h5py

        raw = agibot(t)
        with h5py.File(raw / "proprio_stats/327/9002/proprio_stats.h5", "a") as f:
            old = f[key]
            shape, dtype = (rows, *old.shape[1:]), old.dtype
            del f[key]
            f.create_dataset(key, shape=shape, dtype=dtype, chunks=True)  # declared, not written: the file stays small
        return Attempt(_agibot_run(t, raw), oracle=quarantined(t / "out", phrase) if phrase else validates(t / "out"))

    return make


attempt("HDF5 timestamp of 8e6 rows beside a 12-row state", D_SIZES)(_long_h5("timestamp", "rows, the episode has 12 frames; not read"))
attempt("HDF5 effector state of 8e6 x 2 rows", D_SIZES)(_long_h5("state/effector/position", "declares shape (8000000, 2)"))
attempt("HDF5 action index of 8e6 rows", D_SIZES)(_long_h5("action/waist/index", None))


def _jpeg_bomb() -> bytes:
    """A real 8x8 JPEG whose frame header claims 30000 x 30000 (libjpeg allocates the claimed size)."""
    import cv2
    import numpy as np

    ok, buf = cv2.imencode(".jpg", np.zeros((8, 8, 3), np.uint8))
    data = bytearray(buf.tobytes())
    i = data.index(b"\xff\xc0")
    data[i + 5 : i + 9] = (30000).to_bytes(2, "big") * 2
    return bytes(data)


def _zeros_zlib(n: int, block: int = 16 << 20) -> bytes:
    """A zlib stream of n zero bytes built from one compressed block repeated: after a full flush a
    deflate segment does not depend on what came before, so copies of it concatenate; the adler32 of
    zeros is (n mod 65521) << 16 | 1. Seconds instead of a minute of deflating 1.8 GB."""
    import struct
    import zlib

    comp = zlib.compressobj(9)
    head = comp.compress(b"\0" * block) + comp.flush(zlib.Z_FULL_FLUSH)  # zlib header + segment
    again = comp.compress(b"\0" * block) + comp.flush(zlib.Z_FULL_FLUSH)  # the segment alone
    rest = n - block * (n // block)
    tail_comp = zlib.compressobj(9)
    tail = (tail_comp.compress(b"\0" * rest) + tail_comp.flush(zlib.Z_FULL_FLUSH))[2:] if rest else b""
    final = b"\x03\x00"  # an empty last block with fixed codes
    return head + again * (n // block - 1) + tail + final + struct.pack(">I", ((n % 65521) << 16) | 1)


def _png_bomb(w: int = 30000, h: int = 30000, bits: int = 16) -> bytes:
    """A complete, valid PNG of w x h grey pixels, all 0: 1.8 GB decoded from about 2 MB."""
    import struct
    import zlib

    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    data = _zeros_zlib(h * (1 + w * bits // 8))  # each row: a filter byte, then the pixels
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, bits, 0, 0, 0, 0)) + chunk(b"IDAT", data) + chunk(b"IEND", b"")


@attempt("depth PNG bomb (30000 x 30000 declared)", B_BOMBS)
def _(t):
    raw = agibot(t)
    (raw / "observations/327/9002/depth/head_depth_000003.png").write_bytes(_png_bomb())
    return Attempt(_agibot_run(t, raw), oracle=refused(t / "out", "head_depth_000003"), max_rss=BOMB_RSS)


@attempt("TFRecord JPEG bomb (30000 x 30000 declared)", B_BOMBS)
def _(t):
    from converters.fixtures import oxe as fx

    real = fx.encode_rgb
    calls = []

    def bomb(img, fmt="jpeg"):
        calls.append(1)
        return _jpeg_bomb() if len(calls) == 3 else real(img, fmt)

    fx.encode_rgb = bomb
    try:
        src = _rlds(t)
    finally:
        fx.encode_rgb = real
    return Attempt(["oxe", str(src), "--dataset", "bridge", "--out", str(t / "out")], oracle=refused(t / "out", "30000"), max_rss=BOMB_RSS)


@attempt("ROS CompressedImage bomb (30000 x 30000 declared)", B_BOMBS)
def _(t):
    import numpy as np

    from converters.fixtures import rosbag as fx

    real = fx.cv2
    calls = []

    class Bomb:
        def __getattr__(self, name):
            return getattr(real, name)

        def imencode(self, ext, img, params=()):
            calls.append(1)
            ok, buf = real.imencode(ext, img, list(params))
            return (ok, np.frombuffer(_jpeg_bomb(), np.uint8)) if len(calls) == 3 else (ok, buf)

    fx.cv2 = Bomb()
    try:
        bag, mapping = _bag(t)
    finally:
        fx.cv2 = real
    return Attempt(["rosbag", str(t / "bags"), "--mapping", str(mapping), "--out", str(t / "out")], oracle=refused(t / "out", "30000"),
                   max_rss=BOMB_RSS)


@attempt("bag clock jumps +1e6 s, tolerance 1e9 ms", B_CLOCK)
def _(t):
    mapping = _clock_bag(t, 1e6, True)

    def bounded(code: int, text: str) -> str | None:  # within the caps, refused or converted: both bounded
        return None

    return Attempt(["rosbag", str(t / "bags"), "--mapping", str(mapping), "--tolerance-ms", "1e9", "--out", str(t / "out")], oracle=bounded)


# == running =========================================================================================


def _section(item: str) -> str:
    return item.split(" ", 1)[0] if item.startswith("29.") else "17"


def report(results, only: str, item: str, skip: str = "", match: str = "", commands: list[str] | None = None, load: float | None = None) -> list[str]:
    """The results file's lines; `commands` and `load`: a run made of parts (--combine)."""
    command = "Command: `uv run python bench/attacks.py`" + (f" --only {only!r}" if only else "") + (f" --item {item!r}" if item else "") \
        + (f" --skip-item {skip!r}" if skip else "") + (f" --match {match!r}" if match else "")
    if commands:
        command = "Commands (parts run at the same time, then `--combine`d): " + "; ".join(commands)
    counts = {c: sum(r.category == c for r in results) for c in CATEGORIES}
    cols = CATEGORIES[:-1]
    lines = [
        "# Attempts of issues 17 and 29 (hostile inputs and faults), classified",
        "",
        command,
        f"Machine: {os.cpu_count()} cores; load average {os.getloadavg()[0] if load is None else load:.1f} at the end; memory cap {MAX_RSS >> 20} MB per process tree "
        f"(image bombs: 2048 MB); time limit {TIME_LIMIT} s (FIFO attempts 120 s).",
        "",
        "| " + " | ".join(cols) + " | total |",
        "|" + "---|" * (len(cols) + 1),
        "| " + " | ".join(str(counts[c]) for c in cols) + f" | {len(results)} |",
        "",
        "By class (`[D]` this branch's classes, `[B]` / `[C]` fixed by the helpers of the readers and of dataset integrity):",
        "",
        "| class | " + " | ".join(cols) + " | total |",
        "|" + "---|" * (len(cols) + 2),
    ]
    classes = list(dict.fromkeys(r.item if r.item.startswith("29.") else "17 (all items)" for r in results))
    for c in classes:
        rs = [r for r in results if (r.item if r.item.startswith("29.") else "17 (all items)") == c]
        lines.append(f"| {c} | " + " | ".join(str(sum(r.category == k for r in rs)) for k in cols) + f" | {len(rs)} |")
    lines += ["", "| item | attempt | outcome | seconds | peak MB | what happened |", "|---|---|---|---|---|---|"]
    lines += [f"| {r.item} | {r.name} | {r.category} | {r.seconds:.1f} | {r.peak_mb:.0f} | {r.detail.replace('|', '/')} |" for r in results]
    if counts["setup failed"]:
        lines.append(f"\n{counts['setup failed']} attempt(s) could not be set up (see the table).")
    return lines


def _read_part(path: Path) -> dict:
    """A part saved by --save, or the printed lines of a run (`[outcome] item name (S s, M MB): detail`,
    for a part stopped before its end; its command is then not known and shown as the log's name)."""
    import re

    if path.suffix == ".json":
        return json.loads(path.read_text())
    results = []
    for line in path.read_text().splitlines():
        m = re.match(r"\[\s*([a-z ]+)\] (.*)$", line)
        if not m:
            continue
        for name, (item, _) in ATTEMPTS.items():
            head = f"{item} {name} ("
            if m.group(2).startswith(head):
                n = re.match(r"([0-9.]+) s, ([0-9.]+) MB\): (.*)$", m.group(2)[len(head):])
                results.append({"name": name, "item": item, "category": m.group(1), "detail": n.group(3),
                                "seconds": float(n.group(1)), "peak_mb": float(n.group(2)), "extra": {}})
                break
    return {"command": f"(the printed lines of {path.name}, stopped after {len(results)} attempts)", "load": float("nan"), "results": results}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default="", help="run the attempts whose name contains this")
    ap.add_argument("--item", default="", help="run the attempts whose item (issue section / class) starts with this, e.g. 29.4 or 17")
    ap.add_argument("--match", default="", help="run the attempts whose item matches this regular expression, e.g. '\\[(B|C)\\]$'")
    ap.add_argument("--skip-item", default="", help="leave out the attempts whose item starts with this (with --save: one part of a run)")
    ap.add_argument("--save", default="", help="also write the results as JSON here (a part of a run, for --combine)")
    ap.add_argument("--combine", nargs="+", default=[], metavar="PART", help="write the results file from saved parts (no attempt is run)")
    ap.add_argument("--results", default=str(ROOT / "bench" / "results" / "attacks.md"))
    args = ap.parse_args()
    if args.combine:
        from attack_kit import Result

        parts = [_read_part(Path(p)) for p in args.combine]
        by_name = {r["name"]: Result(**r) for part in parts for r in part["results"]}
        results = [by_name[n] for n in ATTEMPTS if n in by_name]  # registration order
        commands = [part["command"] for part in parts]
        lines = report(results, "", "", commands=commands, load=max((part["load"] for part in parts if part["load"] == part["load"]), default=os.getloadavg()[0]))
        missing = [n for n in ATTEMPTS if n not in by_name]
        if missing:
            per = {i: sum(ATTEMPTS[n][0] == i for n in missing) for i in dict.fromkeys(ATTEMPTS[n][0] for n in missing)}
            lines.insert(4, f"Not run (parts stopped before their end): {len(missing)} of {len(ATTEMPTS)} attempts: "
                         + ", ".join(f"{k} {v}" for k, v in per.items()) + ".")
        Path(args.results).write_text("\n".join(lines) + "\n")
        print("\n".join(lines[5 : next(i for i, ln in enumerate(lines) if ln.startswith("| item |"))]))
        return 0
    chosen = {k: v for k, v in ATTEMPTS.items()
              if args.only in k and v[0].startswith(args.item) and re.search(args.match, v[0])
              and not (args.skip_item and v[0].startswith(args.skip_item))}
    results = []
    try:
        for name, (item, make) in chosen.items():
            with tempfile.TemporaryDirectory(prefix="attack-") as d:
                r = run_attempt(name, item, make, Path(d))
            print(f"[{r.category:>9}] {r.item} {name} ({r.seconds:.1f} s, {r.peak_mb:.0f} MB): {r.detail}", flush=True)
            results.append(r)
    finally:
        drop_cache()
    lines = report(results, args.only, args.item, skip=args.skip_item, match=args.match)
    if args.save:
        import dataclasses

        command = lines[2].removeprefix("Command: ")
        Path(args.save).write_text(json.dumps({"command": command, "load": os.getloadavg()[0],
                                               "results": [dataclasses.asdict(r) for r in results]}))
    if not args.only and not args.item and not args.skip_item and not args.match:
        Path(args.results).write_text("\n".join(lines) + "\n")
    print("\n".join(lines[5 : next(i for i, ln in enumerate(lines) if ln.startswith("| item |"))]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
