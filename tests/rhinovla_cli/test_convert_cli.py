"""The command lines: the README's demo job, --list, --help and the exit codes."""

from __future__ import annotations

import json
import subprocess
import sys

from rhinovla_cli.convert import main as convert_main
from rhinovla_cli.validate import main as validate_main


def test_demo_converts_and_validates(tmp_path, capsys):
    out = tmp_path / "agibot_demo"
    assert convert_main(["agibot", "--demo", "--out", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "demo: generated a raw AgiBot World tree with 6 episodes" in text
    assert "| agibot_g1 " in text and "VALID" in text
    quarantine = json.loads((out / "meta" / "quarantine.json").read_text())
    assert quarantine["count"] == 1 and "corrupt" in quarantine["episodes"][0]["reasons"][0]
    assert validate_main([str(out)]) == 0
    # a second run refuses to write over the result
    assert convert_main(["agibot", "--demo", "--out", str(out), "--quiet"]) == 2
    assert "refusing to write over it (pass --overwrite to replace it)" in capsys.readouterr().err


def test_list_shows_registered_families_and_robots(capsys):
    assert convert_main(["--list"]) == 0
    text = capsys.readouterr().out
    assert "agibot" in text and "agibot_g1_dexhand" in text


def test_console_scripts_have_help_with_examples():
    for exe in ("rhinovla-convert", "rhinovla-validate"):
        r = subprocess.run([sys.executable, "-m", "rhinovla_cli.convert" if exe == "rhinovla-convert" else "rhinovla_cli.validate", "--help"], capture_output=True, text=True)
        assert r.returncode == 0 and "examples:" in r.stdout, r.stderr


def test_raw_root_that_is_not_an_agibot_tree(tmp_path, capsys):
    assert convert_main(["agibot", str(tmp_path), "--out", str(tmp_path / "out")]) == 2
    assert "not an AgiBot World raw tree (expected task_info/ and proprio_stats/ directories)" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_validate_reports_a_missing_dataset(tmp_path, capsys):
    assert validate_main([str(tmp_path / "nothing")]) == 1
    assert "missing: not a LeRobot dataset" in capsys.readouterr().out
