"""Command start-up: what `uv run` adds to every command, and each console script's own start.

    uv run python bench/startup.py                    # writes bench/results/startup.md
    uv run python bench/startup.py --repeats 5 --baseline 630a335

1. `uv run` (issue 27): for `python -c pass` and `rhinovla-convert --help`, with PYTHONDONTWRITEBYTECODE
   unset and set: `uv sync` (not timed), then `uv run <command>` twice (the first and a second call)
   and `.venv/bin/<command>` (best of --repeats). Target: the second `uv run` adds <= 0.5 s over
   `.venv/bin/<command>`, in both settings, and the first starts fast too. (With `compile-bytecode =
   true` in pyproject.toml, every `uv run` re-walked and recompiled the whole environment, uv issue
   #12202; it is gone, see pyproject.toml.)
2. Each console script's `--help` / `--list` in a fresh interpreter of this environment, best of
   --repeats: wall and CPU seconds and the heavy libraries it loaded; with --baseline REV, the same
   for that revision (extracted with `git archive`) in the same run.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
CALLS = [("convert", ["--help"]), ("convert", ["--list"]), ("convert", ["agibot", "--help"]), ("validate", ["--help"]),
         ("stats", ["--help"]), ("mix", ["--help"]), ("inspect", ["--help"]), ("deploy", ["--help"]), ("train", ["--help"]),
         ("model", ["--help"])]
HEAVY = ("torch", "lerobot", "transformers", "datasets", "av", "cv2", "h5py", "pyarrow", "pandas", "rerun", "ray")
PROG = (
    "import contextlib, importlib, io, json, sys, time\n"
    "t = time.perf_counter()\n"
    "with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):\n"
    "    importlib.import_module('rhinovla_cli.' + sys.argv[1]).main(sys.argv[2:])\n"
    f"print(json.dumps([time.perf_counter() - t, sorted({{m.split('.')[0] for m in sys.modules}} & set({HEAVY!r}))]))\n"
)
UV_COMMANDS = [["python", "-c", "pass"], ["rhinovla-convert", "--help"]]
UV_TARGET_S = 0.5


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def timed(cmd: list[str], env: dict) -> tuple[float, float]:
    """(wall seconds, CPU seconds of the process and its children: uv's threads and the command's)."""
    t, c = time.perf_counter(), _children_cpu()
    p = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=900)
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{p.stderr[-2000:]}")
    return time.perf_counter() - t, _children_cpu() - c


def uv_rows(repeats: int) -> list[dict]:
    uv = shutil.which("uv")
    if not uv:
        return []
    venv_bin = REPO / ".venv" / "bin"
    rows = []
    for dont_write in (False, True):
        env = {k: v for k, v in os.environ.items() if k not in ("PYTHONDONTWRITEBYTECODE", "UV_COMPILE_BYTECODE")}
        if dont_write:
            env["PYTHONDONTWRITEBYTECODE"] = "1"
        for cmd in UV_COMMANDS:
            subprocess.run([uv, "sync"], cwd=REPO, env=env, capture_output=True, timeout=900)
            first = timed([uv, "run", *cmd], env)
            second = timed([uv, "run", *cmd], env)
            direct = min((timed([str(venv_bin / cmd[0]), *cmd[1:]], env) for _ in range(repeats)), key=lambda x: x[0])
            rows.append({"command": " ".join(cmd), "dont_write": dont_write, "first": first, "second": second, "direct": direct})
            print(rows[-1], flush=True)
    return rows


def run(tree: Path, name: str, argv: list[str], repeats: int) -> tuple[float, float, list[str], float]:
    """(best wall seconds of the whole process, best in-process seconds, heavy modules loaded, best CPU seconds)."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    best, inner, heavy, cpu = float("inf"), float("inf"), [], float("inf")
    for _ in range(repeats):
        t, c = time.perf_counter(), _children_cpu()
        p = subprocess.run([sys.executable, "-c", PROG, name, *argv], cwd=tree, env=env, capture_output=True, text=True, timeout=600)
        wall = time.perf_counter() - t
        cpu = min(cpu, _children_cpu() - c)
        if p.returncode != 0:
            raise SystemExit(f"{tree}: {name} {' '.join(argv)} failed:\n{p.stderr[-2000:]}")
        t_in, heavy = json.loads(p.stdout.strip().splitlines()[-1])
        best, inner = min(best, wall), min(inner, t_in)
    return best, inner, heavy, cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", default=None, help="also time this revision's commands (e.g. 630a335, before lazy imports)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--base-repeats", type=int, default=1, help="runs of each baseline command (they take ~10 s each)")
    ap.add_argument("--out", default=str(REPO / "bench" / "results" / "startup.md"))
    a = ap.parse_args()
    load = os.getloadavg()[0]
    uv = uv_rows(a.repeats)
    base = Path(tempfile.mkdtemp(prefix="rhinovla-bench-startup-")) if a.baseline else None
    try:
        if base:
            archive = subprocess.run(["git", "archive", a.baseline], cwd=REPO, capture_output=True, check=True).stdout
            subprocess.run(["tar", "-x", "-C", str(base)], input=archive, check=True)
        rows = []
        for name, argv in CALLS:
            n = run(REPO, name, argv, a.repeats)
            b = run(base, name, argv, a.base_repeats) if base else None
            rows.append([f"rhinovla-{name} {' '.join(argv)}", *([f"{b[0]:.2f}", f"{b[3]:.2f}"] if b else []),
                         f"{n[0]:.2f}", f"{n[3]:.2f}", f"{n[1]:.2f}", *([", ".join(b[2]) or "-"] if b else []), ", ".join(n[2]) or "-"])
            print(rows[-1], flush=True)
    finally:
        if base:
            shutil.rmtree(base, ignore_errors=True)
    lines = [
        "# Command start-up",
        "",
        f"`uv run python bench/startup.py --repeats {a.repeats}{f' --baseline {a.baseline} --base-repeats {a.base_repeats}' if a.baseline else ''}`  ",
        f"{os.cpu_count()} cores, load average {load:.1f} at the start, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.",
        "",
        "## What `uv run` adds (issue 27)",
        "",
        f"After `uv sync`: `uv run COMMAND` twice, then `.venv/bin/COMMAND` (best of {a.repeats}). Target: a second `uv run` adds "
        f"<= {UV_TARGET_S} s over the console script, with PYTHONDONTWRITEBYTECODE unset and set.",
        "",
        "| command | PYTHONDONTWRITEBYTECODE | uv run, 1st s | uv run, 2nd s | .venv/bin s | 2nd adds s | target s | measured / target | | 2nd adds CPU s |",
        "|---|---|---:|---:|---:|---:|---:|---:|---|---:|",
    ]
    for r in uv:
        added = r["second"][0] - r["direct"][0]
        lines.append(f"| `{r['command']}` | {'1' if r['dont_write'] else 'unset'} | {r['first'][0]:.2f} | {r['second'][0]:.2f} | "
                     f"{r['direct'][0]:.2f} | {added:.2f} | {UV_TARGET_S} | {added / UV_TARGET_S:.2f} | "
                     f"{'met' if added <= UV_TARGET_S else 'MISSED'} | {r['second'][1] - r['direct'][1]:.2f} |")
    if not uv:
        lines.append("| (uv not found) | | | | | | | | |")
    head = (["before wall s", "before CPU s"] if a.baseline else []) + ["wall s", "CPU s", "in-process wall s"]
    head += (["heavy libraries before"] if a.baseline else []) + ["heavy libraries"]
    lines += [
        "",
        "CPU s: user + system time of the command and its children (uv's threads included): what it costs on idle cores, "
        "whatever the load (wall seconds on a shared machine stretch with the other jobs).",
        "",
        f"With PYTHONDONTWRITEBYTECODE set, Python compiles every module it imports on every run unless the environment "
        "was compiled once (`uv sync --compile-bytecode`, README Setup); both columns pay that alike, so the difference is uv's own.",
        "",
        "## Each console script (fresh interpreter of this environment)",
        "",
        f"Best of {a.repeats}{f' (baseline {a.baseline}: of {a.base_repeats})' if a.baseline else ''}; PYTHONDONTWRITEBYTECODE="
        f"{os.environ.get('PYTHONDONTWRITEBYTECODE', '')!r} here.",
        "",
        "| command | " + " | ".join(head) + " |",
        "|---|" + "---|" * len(head),
        *("| " + " | ".join(r) + " |" for r in rows),
        "",
        "- 'in-process' is the time from the import of the CLI module to the end of `main` (interpreter start excluded).",
        "- CPU s is user + system time of the command's process: what it costs on an idle core, whatever the load.",
    ]
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
