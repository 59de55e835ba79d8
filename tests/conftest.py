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
