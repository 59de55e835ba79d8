"""Command start-up: `--help` / `--list` of every console script, before and after lazy imports (issue 14 item 3).

    uv run python bench/startup.py                    # baseline 630a335, writes bench/results/startup.md
    uv run python bench/startup.py --baseline REV --repeats 5

Each command runs `rhinovla_cli.<name>.main(argv)` in a fresh interpreter of this virtual
environment (what its console script does), best of --repeats, for two source trees in the same
run: the baseline revision (extracted with `git archive`) and the working tree. The heavy
libraries each one loaded are listed. `uv run` itself adds its own start (uv checks the
environment, and with `compile-bytecode = true` it re-walks site-packages on every run,
uv issue #12202); that is measured separately as `uv run python -c pass`.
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


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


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
    ap.add_argument("--baseline", default="630a335", help="revision before the change (default 630a335)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--base-repeats", type=int, default=1, help="runs of each baseline command (they take ~10 s each)")
    ap.add_argument("--out", default=str(REPO / "bench" / "results" / "startup.md"))
    a = ap.parse_args()
    load = os.getloadavg()[0]
    base = Path(tempfile.mkdtemp(prefix="rhinovla-bench-startup-"))
    try:
        archive = subprocess.run(["git", "archive", a.baseline], cwd=REPO, capture_output=True, check=True).stdout
        subprocess.run(["tar", "-x", "-C", str(base)], input=archive, check=True)
        rows = []
        for name, argv in CALLS:
            b = run(base, name, argv, a.base_repeats)
            n = run(REPO, name, argv, a.repeats)
            rows.append([f"rhinovla-{name} {' '.join(argv)}", f"{b[0]:.2f}", f"{n[0]:.2f}", f"{b[3]:.2f}", f"{n[3]:.2f}", f"{n[1]:.2f}",
                         ", ".join(b[2]) or "-", ", ".join(n[2]) or "-"])
            print(rows[-1], flush=True)
        t = time.perf_counter()
        uv = shutil.which("uv")
        if uv:
            subprocess.run([uv, "run", "python", "-c", "pass"], cwd=REPO, capture_output=True, timeout=600)
        uv_s = time.perf_counter() - t if uv else float("nan")
    finally:
        shutil.rmtree(base, ignore_errors=True)
    lines = [
        "# Command start-up (issue 14 item 3)",
        "",
        f"`uv run python bench/startup.py --baseline {a.baseline} --repeats {a.repeats} --base-repeats {a.base_repeats}`  ",
        f"Fresh interpreter per run (`{Path(sys.executable).name} -c 'rhinovla_cli.<cmd>.main(argv)'`), best of {a.repeats} (baseline: of {a.base_repeats}); "
        f"{os.cpu_count()} cores shared with other jobs, load average {load:.1f} at the start; "
        f"PYTHONDONTWRITEBYTECODE={os.environ.get('PYTHONDONTWRITEBYTECODE', '')!r} (our own modules are compiled on every run).",
        "",
        f"| command | before ({a.baseline}) wall s | after wall s | before CPU s | after CPU s | after, in-process wall s | heavy libraries before | heavy libraries after |",
        "|---|---|---|---|---|---|---|---|",
        *("| " + " | ".join(r) + " |" for r in rows),
        "",
        f"- `uv run python -c pass` (uv's own start, before any of our code): {uv_s:.2f} s. With `compile-bytecode = true` in "
        "pyproject.toml uv recompiles site-packages on every `uv run` (uv issue #12202), so `uv run rhinovla-convert --help` "
        "costs that much more than the console script itself (`.venv/bin/rhinovla-convert --help`, or `uv run --no-sync`).",
        "- 'in-process' is the time from the import of the CLI module to the end of `main` (interpreter start excluded).",
        "- CPU s is user + system time of the command's process: what it costs on an idle core, whatever the load "
        "(wall seconds on this shared 2-core machine stretch with the other jobs).",
    ]
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
