"""Import layering of rhinovla_model: no model <-> loss cycle, no rhinovla_cli/converters imports, light CLI --help."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def _modules_after(code: str) -> set[str]:
    """Top-level names of sys.modules after running `code` in a fresh interpreter."""
    prog = code + "\nimport json, sys\nprint(json.dumps(sorted(sys.modules)))"
    p = subprocess.run([sys.executable, "-c", prog], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    return set(json.loads(p.stdout.strip().splitlines()[-1]))


def test_loss_does_not_import_the_model():
    mods = _modules_after("import rhinovla_model.loss")
    assert "rhinovla_model.masks" in mods and "rhinovla_model.model" not in mods


def test_model_package_never_imports_cli_or_converters():
    mods = _modules_after("import rhinovla_model.train, rhinovla_model.info, rhinovla_model.policy")
    bad = sorted(m for m in mods if m.split(".")[0] in ("rhinovla_cli", "converters"))
    assert not bad, bad


def test_cli_help_does_not_import_torch():
    code = (
        "import contextlib, io\n"
        "import rhinovla_cli.model, rhinovla_cli.train\n"
        "for main in (rhinovla_cli.train.main, rhinovla_cli.model.main):\n"
        "    with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):\n"
        "        main(['--help'])\n"
    )
    assert "torch" not in _modules_after(code)


def test_console_scripts_point_at_the_cli_layer():
    scripts = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))["project"]["scripts"]
    assert scripts["rhinovla-train"] == "rhinovla_cli.train:main"
    assert scripts["rhinovla-model"] == "rhinovla_cli.model:main"
