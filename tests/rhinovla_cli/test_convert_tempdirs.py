"""`rhinovla-convert --demo` leaves no temp tree behind (issue 17 item 9): not its generated raw
input, not its archive extractions, also when it is stopped with SIGTERM half-way."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time


def test_sigterm_mid_run_removes_the_demo_tree_and_the_archive_extractions(tmp_path):
    temp = tmp_path / "tmp"
    temp.mkdir()
    out = tmp_path / "out"
    # agibot-g2's demo writes archives (a raw tree) and the run extracts each into a scratch dir
    cmd = [sys.executable, "-m", "rhinovla_cli.convert", "agibot-g2", "--demo", "--out", str(out), "--quiet"]
    proc = subprocess.Popen(cmd, env={**os.environ, "TMPDIR": str(temp)}, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    ours = lambda: sorted(p.name for p in temp.iterdir() if p.name.startswith("rhinovla-"))  # noqa: E731
    while time.time() < deadline and proc.poll() is None and not any("-demo-" not in n and not n.endswith(".owner") for n in ours()):
        time.sleep(0.02)
    seen = ours()
    assert any("agibot-g2-demo-" in n for n in seen) and any("-demo-" not in n for n in seen), seen  # raw tree + an extraction
    proc.send_signal(signal.SIGTERM)
    err = proc.communicate(timeout=60)[1]
    assert proc.returncode == 128 + signal.SIGTERM, err[-2000:]
    assert ours() == []
    assert not out.exists()
