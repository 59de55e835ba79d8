"""Environments of other clients' pinned versions, built by uv at test time and cached.

`client_python("lerobot-0.5.1")` is the Python of a virtual environment holding exactly the
packages of `requirements/lerobot-0.5.1.txt` (installed with `--no-deps`: the pinned list, no
resolution). It lives under a stable directory keyed by that file's sha256 and the Python
version, so the first run builds it and every later run (and every worktree of the machine)
reuses it:

    $RHINOVLA_CLIENT_ENVS, else $XDG_CACHE_HOME/rhinovla/client-envs, else ~/.cache/rhinovla/client-envs

uv takes the wheels from its cache (hard links when the cache is on the same file system, so the
project's torch is not stored twice): it first installs `--offline` (from the cache alone, no
network), and only when the cache lacks a wheel asks the registry for it.
A build is staged beside its final name and renamed when complete, under a file lock (several
pytest processes may ask at once). A build that fails, e.g. without network to PyPI, FAILS the
test with uv's own message: CI has registry access, and skipping would hide the client.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
REQUIREMENTS = HERE / "requirements"
REPO = HERE.parents[1]


def env_root() -> Path:
    if os.environ.get("RHINOVLA_CLIENT_ENVS"):
        return Path(os.environ["RHINOVLA_CLIENT_ENVS"]).expanduser()
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "rhinovla" / "client-envs"


def uv_binary() -> str:
    """uv sets $UV in `uv run`; else the one on PATH."""
    exe = os.environ.get("UV") or shutil.which("uv")
    if not exe:
        pytest.fail("uv is needed to build the client environments (python3 -m pip install uv)")
    return exe


def _run(cmd: list[str], what: str, fail: bool = True) -> bool:
    """True when `cmd` succeeded; else fails the test with uv's message (or returns False, `fail=False`)."""
    # run from the project (a pyenv `uv` shim resolves there); its [tool.uv] settings apply, the
    # flags below override the one that must differ (no bytecode compiled at install time)
    r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=1800)
    if r.returncode != 0:
        if not fail:
            return False
        tail = (r.stderr or r.stdout)[-3000:]
        network = any(w in tail.lower() for w in ("failed to fetch", "dns", "connect", "network", "timed out", "offline"))
        hint = " (no network to PyPI? CI has registry access; this machine needs it once, after that the env is cached)" if network else ""
        pytest.fail(f"building the client environment failed at {what}{hint}:\n$ {' '.join(cmd)}\n{tail}")
    return True


def client_python(name: str) -> Path:
    """The Python of the cached environment `requirements/<name>.txt` (built on first use)."""
    req = REQUIREMENTS / f"{name}.txt"
    text = req.read_text(encoding="utf-8")
    key = hashlib.sha256(f"{text}\n{sys.version_info[:2]}".encode()).hexdigest()[:12]
    root = env_root()
    env = root / f"{name}-{key}"
    done = env / ".rhinovla-env-complete.json"
    if done.is_file():
        return env / "bin" / "python"
    root.mkdir(parents=True, exist_ok=True)
    with open(root / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # another process may be building it
        if done.is_file():
            return env / "bin" / "python"
        stage = env.with_name(env.name + ".partial")
        shutil.rmtree(stage, ignore_errors=True)
        t0 = time.perf_counter()
        uv = uv_binary()
        _run([uv, "venv", "--quiet", "--python", sys.executable, str(stage)], "uv venv")
        install = [uv, "pip", "install", "--python", str(stage / "bin" / "python"), "--no-deps", "--no-compile-bytecode", "-r", str(req)]
        # uv's cache first, without network (a machine that ran the suite once, or synced the project,
        # holds most wheels); the registry only for what the cache lacks
        if not _run(install + ["--offline"], f"uv pip install --offline -r {req.name}", fail=False):
            _run(install, f"uv pip install -r {req.name}")
        receipt = {"requirements": req.name, "sha256": hashlib.sha256(text.encode()).hexdigest(), "python": sys.version.split()[0],
                   "build_seconds": round(time.perf_counter() - t0, 1)}
        (stage / done.name).write_text(json.dumps(receipt, indent=1), encoding="utf-8")
        shutil.rmtree(env, ignore_errors=True)
        os.rename(stage, env)
    return env / "bin" / "python"


def run_client(python: Path, script: Path, *args: str, timeout: int = 900) -> dict:
    """Run `script` (ours, importing only the client's packages) in the client's env; its last stdout line is JSON."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "VIRTUAL_ENV"))}
    env["HF_HUB_OFFLINE"] = "1"  # a local root: nothing may be fetched from the Hub
    r = subprocess.run([str(python), str(script), *args], capture_output=True, text=True, timeout=timeout, env=env)
    assert r.returncode == 0, f"{script.name} under {python}:\n{r.stdout[-2000:]}\n{r.stderr[-4000:]}"
    return json.loads(r.stdout.strip().splitlines()[-1])
