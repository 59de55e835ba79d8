"""Every command starts fast: `--help` (and `rhinovla-convert --list`) import no heavy library.

Run in a fresh interpreter, as a console script would: each CLI module is imported and its
`main` run with `--help`, then `sys.modules` is inspected. torch, lerobot, transformers, datasets,
PyAV, OpenCV, h5py, pyarrow, rerun, ... are imported only inside the code paths that need them
(function-level imports, or `rhinovla_data.contract.lazy.lazy_import`), so a typo'd command or a
`--help` answers in well under a second instead of the ~10 s those imports cost (issue 14 item 3).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
CLIS = ("convert", "validate", "stats", "mix", "inspect", "deploy", "train", "model")
HEAVY = (
    "torch", "torchvision", "lerobot", "transformers", "datasets", "huggingface_hub", "safetensors", "av", "cv2", "PIL", "h5py",
    "pyarrow", "pandas", "rerun", "ray", "rosbags", "mcap", "matplotlib", "scipy", "peft", "accelerate",
)


def _run(calls: list[tuple[str, list[str]]]) -> dict:
    """Run `rhinovla_cli.<name>.main(argv)` for each call in one fresh interpreter; what it loaded and printed."""
    prog = (
        "import contextlib, importlib, io, json, sys\n"
        f"calls = {calls!r}\n"
        "out = {}\n"
        "for name, argv in calls:\n"
        "    buf = io.StringIO()\n"
        "    with contextlib.redirect_stdout(buf), contextlib.suppress(SystemExit):\n"
        "        importlib.import_module('rhinovla_cli.' + name).main(argv)\n"
        "    out[name + ' ' + ' '.join(argv)] = buf.getvalue()\n"
        "print(json.dumps({'modules': sorted(sys.modules), 'out': out}))\n"
    )
    p = subprocess.run([sys.executable, "-c", prog], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


def _heavy(modules: list[str]) -> list[str]:
    return sorted({m.split(".")[0] for m in modules} & set(HEAVY))


def test_help_of_every_command_imports_no_heavy_library():
    calls = [(name, ["--help"]) for name in CLIS] + [("convert", ["agibot", "--help"]), ("deploy", ["emulate", "--help"])]
    res = _run(calls)
    assert _heavy(res["modules"]) == [], f"--help imported {_heavy(res['modules'])}"
    for call, text in res["out"].items():
        assert "usage: rhinovla-" in text, (call, text[:300])  # each really printed its help


def test_convert_list_imports_no_heavy_library_and_lists_every_family_and_robot():
    res = _run([("convert", ["--list"])])
    assert _heavy(res["modules"]) == [], f"--list imported {_heavy(res['modules'])}"
    from converters.registry import load_converters

    listed = res["out"]["convert --list"]
    for conv in load_converters().values():
        assert f"| {conv.name} " in listed, conv.name
        for robot in conv.robots:  # the lerobot family's robots come from the shipped mappings, loaded at import
            assert f"| {robot} " in listed, (conv.name, robot)


@pytest.mark.parametrize("name", ["av", "cv2", "pyarrow.parquet"])
def test_lazy_import_loads_on_first_attribute_only(name):
    code = (
        "import sys\n"
        "from rhinovla_data.contract.lazy import lazy_import\n"
        f"m = lazy_import({name!r})\n"
        f"before = {name!r} in sys.modules\n"
        "m.__name__, repr(m)\n"  # the proxy's own attributes do not load it
        f"still = {name!r} in sys.modules\n"
        "dir(m)\n"
        f"print(before, still, {name!r} in sys.modules, m.__file__ == sys.modules[{name!r}].__file__)\n"
    )
    p = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout.split() == ["False", "False", "True", "True"]
