"""Command-line conventions shared by the commands (issue 28 item 7).

`--repo-id USER/NAME` names a dataset as lerobot does ($HF_LEROBOT_HOME/USER/NAME) on
rhinovla-validate, -inspect and -stats, as on rhinovla-convert; a DATASET_DIR that does not
exist is a usage error (exit 2) for each; `rhinovla-convert galbot --demo` needs no argument.
"""

from __future__ import annotations

import json
import shutil

import pytest

from rhinovla_cli.convert import main as convert_main
from rhinovla_cli.inspect import main as inspect_main
from rhinovla_cli.stats import main as stats_main
from rhinovla_cli.validate import main as validate_main
from rhinovla_data.contract.sidecar import read_sidecar


@pytest.fixture
def lerobot_home(demo_dir, tmp_path, monkeypatch):
    home = tmp_path / "lerobot_home"
    shutil.copytree(demo_dir / "demo" / "galbot_g1", home / "rhinovla" / "galbot")
    monkeypatch.setenv("HF_LEROBOT_HOME", str(home))
    return home


def test_repo_id_resolves_through_hf_lerobot_home_on_every_command(lerobot_home, tmp_path, capsys):
    root = lerobot_home / "rhinovla" / "galbot"
    assert validate_main(["--repo-id", "rhinovla/galbot", "--no-decode"]) == 0
    assert str(root) in capsys.readouterr().out
    assert stats_main(["--repo-id", "rhinovla/galbot"]) == 0
    assert str(root) in capsys.readouterr().out and read_sidecar(root)["robot"] == "galbot_g1"
    out = tmp_path / "ep0.rrd"
    assert inspect_main(["--repo-id", "rhinovla/galbot", "--episode", "0", "--save", str(out)]) == 0
    assert out.stat().st_size > 0
    # with DATASET_DIRs too: both are processed
    assert validate_main([str(root), "--repo-id", "rhinovla/galbot", "--no-decode"]) == 0
    assert capsys.readouterr().out.count(str(root)) >= 2


def exit_code(main, argv: list[str]) -> int:
    """The exit status, whether `main` returns it or argparse raises it."""
    try:
        return main(argv)
    except SystemExit as exc:
        return int(exc.code)


@pytest.mark.parametrize("main", [validate_main, stats_main, inspect_main])
def test_a_missing_dataset_or_a_bad_repo_id_is_a_usage_error(main, lerobot_home, tmp_path, capsys):
    extra = ["--save", str(tmp_path / "x.rrd")] if main is inspect_main else []
    assert main([str(tmp_path / "missing"), *extra]) == 2
    assert "missing" in capsys.readouterr().err
    assert main(["--repo-id", "rhinovla/nothing_here", *extra]) == 2
    assert str(lerobot_home / "rhinovla" / "nothing_here") in capsys.readouterr().err
    assert exit_code(main, ["--repo-id", "not-a-repo-id", *extra]) == 2
    assert "expected USER/NAME" in capsys.readouterr().err
    assert not (tmp_path / "x.rrd").exists()


def test_galbot_demo_needs_no_argument_like_agibot(tmp_path, capsys):
    out = tmp_path / "galbot"
    assert convert_main(["galbot", "--demo", "--out", str(out), "--quiet", "--no-validate"]) == 0
    assert "protobuf MCAP recording" in capsys.readouterr().out  # the default demo: mcap
    assert json.loads((out / "meta" / "info.json").read_text())["total_episodes"] == 3
