"""Shared fixtures.

Raw inputs are built per test by the generators in converters/fixtures/ in tmp dirs. Converted
demo datasets come from ONE factory: `demo_mix`, which builds configs/mix.yaml's demo datasets
once per session the way a user does on a fresh checkout (`rhinovla-mix configs/mix.yaml
--dry-run`, data dir pointed away from the repo).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

# The tests start hundreds of interpreters that import torch and lerobot. Where the environment sets
# PYTHONDONTWRITEBYTECODE (containers, CI images) each would compile them from source again: the
# tests let Python keep its bytecode, as it does by default on a user's machine.
os.environ.pop("PYTHONDONTWRITEBYTECODE", None)
sys.dont_write_bytecode = False

REPO = Path(__file__).resolve().parents[1]
SHARED_REAL = REPO.parent / "shared" / "data" / "real"


@pytest.fixture(scope="session")
def real_data() -> Path:
    """The small real files in ../shared/data/real (CI has the same copy)."""
    if not SHARED_REAL.is_dir():
        pytest.skip(f"{SHARED_REAL} not present")
    return SHARED_REAL


@pytest.fixture(scope="session")
def demo_mix(tmp_path_factory) -> tuple[Path, dict]:
    """(data dir holding demo/<name>/, the recorded {returncode, stdout, stderr} of the CLI run)."""
    d = tmp_path_factory.getbasetemp() / "rhinovla-demo-data"
    env = {**os.environ, "RHINOVLA_DATA_DIR": str(d)}
    exe = Path(sys.executable).with_name("rhinovla-mix")
    r = subprocess.run([str(exe), "configs/mix.yaml", "--dry-run"], cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    return d, {"returncode": r.returncode, "stdout": r.stdout, "stderr": r.stderr}


@pytest.fixture(scope="session")
def demo_dir(demo_mix) -> Path:
    """The data dir of the built demo datasets (the build must have succeeded)."""
    d, run = demo_mix
    assert run["returncode"] == 0, run["stderr"][-3000:]
    return d


# -- the default set: members listed in tests/slow_members.txt run only with -m slow ---------------

SLOW_MEMBERS = Path(__file__).with_name("slow_members.txt")


def _slow_members() -> set[str]:
    lines = (x.split("#", 1)[0].strip() for x in SLOW_MEMBERS.read_text(encoding="utf-8").splitlines())
    return {x for x in lines if x}


@pytest.hookimpl(tryfirst=True)  # before pytest's own -m selection
def pytest_collection_modifyitems(config, items):
    """Mark the listed test ids slow. A listed id whose file was collected whole but that matched
    nothing is an error (a renamed test or member must be renamed in the list too)."""
    listed = _slow_members()
    seen = set()
    for item in items:
        if item.nodeid in listed:
            item.add_marker(pytest.mark.slow)
            seen.add(item.nodeid)
    whole_files = {i.nodeid.split("::", 1)[0] for i in items} if not any("::" in a for a in config.args) else set()
    stale = sorted(x for x in listed - seen if x.split("::", 1)[0] in whole_files)
    if stale:
        raise pytest.UsageError(f"{SLOW_MEMBERS}: {len(stale)} listed test id(s) not collected (renamed?): {', '.join(stale[:5])}")
