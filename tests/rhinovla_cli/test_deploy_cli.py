"""`rhinovla-deploy` end to end: the console script, its files, its errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from rhinovla_cli.deploy import main

SCRIPT = Path(sys.executable).parent / "rhinovla-deploy"


def test_emulate_console_script(tmp_path):
    out = subprocess.run([str(SCRIPT), "emulate", "--hardware", "r1", "--model", "rhinovla", "--ladder",
                          "--json", str(tmp_path / "r1.json"), "--plot", str(tmp_path / "r1.png"),
                          "--markdown", str(tmp_path / "r1.md")], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    rep = json.loads((tmp_path / "r1.json").read_text())
    assert {"hardware", "model", "stages", "total_ms", "hz", "ladder", "vlm_op_shares", "ops"} <= set(rep)
    assert len(rep["ladder"]) == 4
    assert (tmp_path / "r1.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    md = (tmp_path / "r1.md").read_text()
    assert "| vision encoder |" in md and "paper (ms)" in md
    assert "| total |" in out.stdout


def test_emulate_bad_input_exit_2(tmp_path, capsys):
    assert main(["emulate", "--hardware", "tpu9", "--json", str(tmp_path / "x.json")]) == 2
    assert "known hardware: " in capsys.readouterr().err
    assert main(["emulate", "--model", "pi05", "--optimizations", "fp4", "--json", str(tmp_path / "x.json")]) == 2
    assert not (tmp_path / "x.json").exists()


def test_quantize_demo(tmp_path, capsys):
    out = tmp_path / "deploy"
    assert main(["quantize", "--demo", "--instance", "0", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "weight bytes" in printed
    assert "not loadable as a policy: " in printed and "norm_stats.json: missing" in printed  # --demo has no run statistics
    rep = json.loads((out / "quant_report.json").read_text())
    assert rep["instance_id"] == 0 and rep["action_error"]["per_group"]
    assert main(["quantize", "--demo", "--instance", "0", "--out", str(out)]) == 2  # refuses to overwrite


def test_quantize_bad_run_dir(tmp_path, capsys):
    assert main(["quantize", str(tmp_path), "--instance", "0", "--out", str(tmp_path / "d")]) == 2
    assert "no checkpoint" in capsys.readouterr().err
