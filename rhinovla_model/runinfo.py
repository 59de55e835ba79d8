"""What a training run records about itself, so it can be judged and repeated: RUN_DIR/run.json.

    record_invocation(run_dir, options, mix_path, start_step)

run.json holds one entry per invocation (the first run, then every --resume): the full TrainOptions, the
command line, the code revision (`git rev-parse HEAD` of this checkout and whether its tree had local
changes; the package version when it is not a git checkout), the mixture file's sha256, the step it started
from and the UTC time. The mixture YAML itself is copied to RUN_DIR/mix.yaml on the first invocation (and
to mix.step_N.yaml when a resume reads a different one), so the run's data recipe travels with it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import subprocess
import sys
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from rhinovla_data.contract.atomic import write_text_atomic

REPO = Path(__file__).resolve().parents[1]


def code_revision(root: Path = REPO) -> dict[str, Any]:
    """{"git_commit", "dirty", "version"}: git fields are None outside a git checkout (or without git)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        ver = version("rhinovla")
    except PackageNotFoundError:
        ver = None
    out: dict[str, Any] = {"git_commit": None, "dirty": None, "version": ver}
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10)
        if head.returncode == 0:
            out["git_commit"] = head.stdout.strip()
            st = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                                text=True, timeout=10)
            out["dirty"] = bool(st.stdout.strip()) if st.returncode == 0 else None
    except (OSError, subprocess.TimeoutExpired):
        pass
    return out


def record_invocation(run_dir: Path, options: Any, mix_path: str | Path, start_step: int) -> dict[str, Any]:
    """Append this invocation to RUN_DIR/run.json and keep the mixture file beside it; returns the entry."""
    run_dir, mix_path = Path(run_dir), Path(mix_path)
    text = mix_path.read_text(encoding="utf-8")
    digest = hashlib.sha256(text.encode()).hexdigest()
    entry = {"options": dataclasses.asdict(options), "argv": list(sys.argv), "code": code_revision(),
             "mix": {"path": str(mix_path), "sha256": digest}, "start_step": int(start_step),
             "time_utc": datetime.now(UTC).isoformat(timespec="seconds")}
    path = run_dir / "run.json"
    doc = json.loads(path.read_text(encoding="utf-8")) if path.is_file() else {"invocations": []}
    first = not doc["invocations"]
    known = {e["mix"]["sha256"] for e in doc["invocations"]}
    if first or digest not in known:
        write_text_atomic(run_dir / ("mix.yaml" if first else f"mix.step_{start_step}.yaml"), text)
    doc["invocations"].append(entry)
    write_text_atomic(path, json.dumps(doc, indent=1))
    return entry
