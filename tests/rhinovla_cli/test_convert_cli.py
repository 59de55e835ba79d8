"""The command lines: the README's demo job, --list, --help and the exit codes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from rhinovla_cli.convert import main as convert_main
from rhinovla_cli.validate import main as validate_main


def test_demo_converts_and_validates(tmp_path, capsys):
    out = tmp_path / "agibot_demo"
    assert convert_main(["agibot", "--demo", "--out", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "demo: generated a raw AgiBot World tree with 6 episodes" in text
    assert "| agibot_g1 " in text and "VALID" in text
    # the summary's seconds are the conversion's; validation has its own line, with lerobot's import when it paid it
    import re

    assert re.search(r"^validation: \d+\.\d s( \(\d+\.\d s of it importing lerobot, torch, transformers and datasets for its "
                     r"LeRobotDataset check\))?; the summary's seconds are the conversion's alone$", text, re.M), text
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
    (tmp_path / "raw").mkdir()
    assert convert_main(["agibot", str(tmp_path / "raw"), "--out", str(tmp_path / "out")]) == 2
    assert "not an AgiBot raw tree (expected task_info/ and proprio_stats/ of AgiBot World Beta, or A2D episode folders" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_validate_reports_a_missing_dataset(tmp_path, capsys):
    assert validate_main([str(tmp_path / "nothing")]) == 2  # usage, like the other commands
    assert f"error: {tmp_path / 'nothing'}: no such directory" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert validate_main([str(tmp_path / "empty")]) == 1  # a directory that is no dataset: a violation
    assert "missing: not a LeRobot dataset" in capsys.readouterr().out


def test_a_command_prints_no_media_or_torchcodec_chatter(tmp_path):
    """The demo has a truncated mp4 (libav: "moov atom not found") and lerobot probes torchcodec."""
    exe = Path(sys.executable).with_name("rhinovla-convert")
    r = subprocess.run([str(exe), "agibot", "--demo", "--out", str(tmp_path / "d"), "--quiet"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    for noise in ("moov atom", "Starting second pass", "libtorchcodec", "Traceback", "FFmpeg version"):
        assert noise not in r.stderr, f"{noise!r} on stderr:\n{r.stderr[-2000:]}"


@pytest.mark.slow
def test_log_level_debug_lets_libav_talk(tmp_path):
    exe = Path(sys.executable).with_name("rhinovla-convert")
    r = subprocess.run([str(exe), "agibot", "--demo", "--out", str(tmp_path / "v"), "--quiet", "--log-level", "debug"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0 and "moov atom" in r.stderr


def test_repo_id_names_the_dataset_under_lerobots_home_and_push_uses_lerobot(tmp_path, monkeypatch, capsys):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    monkeypatch.setenv("HF_LEROBOT_HOME", str(tmp_path / "home"))
    pushed = []
    monkeypatch.setattr(LeRobotDataset, "push_to_hub", lambda self, **kw: pushed.append((self.repo_id, str(self.root))))
    assert convert_main(["galbot", "--demo", "lerobot", "--repo-id", "me/galbot_demo", "--quiet", "--push-to-hub"]) == 0
    root = tmp_path / "home" / "me" / "galbot_demo"
    assert (root / "meta" / "rhinovla.json").is_file()
    assert pushed == [("me/galbot_demo", str(root))]  # lerobot's own push_to_hub, on the finished dataset
    assert "pushed" in capsys.readouterr().out
    assert convert_main(["galbot", "--demo", "lerobot", "--out", str(tmp_path / "x"), "--push-to-hub"]) == 2
    assert "--push-to-hub needs --repo-id" in capsys.readouterr().err
    assert convert_main(["galbot", "--demo", "lerobot", "--repo-id", "not a repo id"]) == 2
    assert convert_main(["galbot", "--demo", "lerobot"]) == 2
    assert "give --out OUT_DIR, or --repo-id USER/NAME" in capsys.readouterr().err


def test_every_command_has_log_level_and_episode_options_say_what_they_select(capsys):
    import contextlib

    from rhinovla_cli import deploy, inspect, mix, model, stats, train

    for main in (convert_main, validate_main, stats.main, mix.main, inspect.main, train.main, model.main, deploy.main):
        with contextlib.suppress(SystemExit):
            main(["--help"])
        assert "--log-level" in capsys.readouterr().out, main.__module__
    for family, words in (("agibot", "SOURCE episode ids"), ("agibot-g2", "SOURCE episode indices"), ("oxe", "SOURCE episode positions")):
        with contextlib.suppress(SystemExit):
            convert_main([family, "--help"])
        assert words in " ".join(capsys.readouterr().out.split()), family
    with contextlib.suppress(SystemExit):
        inspect.main(["--help"])
    assert "dataset episode indices" in " ".join(capsys.readouterr().out.split())


def test_writer_flag_selects_lerobots_writer_and_defaults_to_the_file_level_one():
    from rhinovla_cli.convert import build_parser, run_options

    parser = build_parser()
    assert run_options(parser.parse_args(["agibot", "--demo", "--writer", "lerobot"])).writer == "lerobot"
    assert run_options(parser.parse_args(["agibot", "--demo"])).writer == "file"
    with pytest.raises(SystemExit):
        parser.parse_args(["agibot", "--demo", "--writer", "fast"])
