"""The house rules of the package layout, checked on the source (ast) and in fresh interpreters.

    rhinovla_cli  ->  converters, rhinovla_model, rhinovla_deploy  ->  rhinovla_data
    inside rhinovla_data:  tools -> {train, write -> check} -> sources -> contract   (train never -> write)

Every import statement counts, also those inside functions: a lazy import is still an arrow.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("rhinovla_cli", "converters", "rhinovla_model", "rhinovla_deploy", "rhinovla_data", "schemas")

# package (or sub-package) -> what it may import of ours, besides itself
ALLOWED = {
    "rhinovla_cli": {"converters", "rhinovla_model", "rhinovla_deploy", "rhinovla_data", "schemas"},
    "converters": {"rhinovla_data", "schemas"},
    "rhinovla_model": {"rhinovla_data", "schemas"},
    "rhinovla_deploy": {"rhinovla_model", "rhinovla_data", "schemas"},
    "rhinovla_data.contract": {"schemas"},
    "rhinovla_data.sources": {"rhinovla_data.contract", "schemas"},
    "rhinovla_data.check": {"rhinovla_data.contract", "rhinovla_data.sources", "schemas"},
    "rhinovla_data.write": {"rhinovla_data.contract", "rhinovla_data.sources", "rhinovla_data.check", "schemas"},
    "rhinovla_data.train": {"rhinovla_data.contract", "rhinovla_data.sources", "schemas"},
    "rhinovla_data.tools": {
        "rhinovla_data.contract", "rhinovla_data.sources", "rhinovla_data.check", "rhinovla_data.train", "rhinovla_data.write", "schemas",
    },
}


def _module_name(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, imported module) of every import in the file, relative ones resolved."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    here = _module_name(path).split(".")
    pkg = here if path.name == "__init__.py" else here[:-1]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = ".".join(pkg[: len(pkg) - node.level + 1] + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            out.append((node.lineno, base))
            out += [(node.lineno, f"{base}.{a.name}") for a in node.names]  # `from pkg import module`
    return out


def _ours(name: str) -> bool:
    return name.split(".")[0] in PACKAGES


def _unit(module: str) -> str:
    """The layer a module belongs to: a top package, or a sub-package of rhinovla_data."""
    parts = module.split(".")
    if parts[0] == "rhinovla_data" and len(parts) > 1 and f"rhinovla_data.{parts[1]}" in ALLOWED:
        return f"rhinovla_data.{parts[1]}"
    return parts[0]


def _existing(module: str) -> str | None:
    """The longest prefix of `module` that is a module or package of ours (drops imported names)."""
    parts = module.split(".")
    while parts:
        p = REPO.joinpath(*parts)
        if p.with_suffix(".py").is_file() or (p / "__init__.py").is_file():
            return ".".join(parts)
        parts = parts[:-1]
    return None


def _graph() -> dict[str, set[tuple[int, str]]]:
    graph = {}
    for top in PACKAGES:
        for path in sorted((REPO / top).rglob("*.py")):
            src = _module_name(path)
            deps = set()
            for line, name in _imports(path):
                if _ours(name) and (target := _existing(name)) and target != src:
                    deps.add((line, target))
            graph[src] = deps
    return graph


def test_every_arrow_points_down():
    bad = []
    for src, deps in _graph().items():
        unit = _unit(src)
        if src.startswith("rhinovla_data.") and unit == "rhinovla_data":
            unit = "rhinovla_data.contract"  # a module directly in rhinovla_data/ would be a layering hole
            bad.append(f"{src}: modules belong in a sub-package of rhinovla_data")
        for line, target in sorted(deps):
            tunit = _unit(target)
            if tunit == unit or target == "rhinovla_data" or (tunit == "rhinovla_data" and unit.startswith("rhinovla_data")):
                continue
            allowed = ALLOWED.get(unit, set())
            if tunit not in allowed and tunit.split(".")[0] not in allowed:
                bad.append(f"{src}:{line} imports {target} ({unit} -> {tunit} is not allowed)")
    assert not bad, "\n".join(bad)


def test_no_import_cycles():
    graph = {m: {t for _, t in deps} for m, deps in _graph().items()}
    # an arrow to a package also reaches its __init__; modules are nodes, edges as imported
    state: dict[str, int] = {}
    cycles = []

    def visit(node: str, stack: list[str]) -> None:
        state[node] = 1
        for nxt in sorted(graph.get(node, ())):
            if nxt not in graph:
                continue
            if state.get(nxt) == 1:
                cycles.append(" -> ".join(stack[stack.index(nxt):] + [nxt]) if nxt in stack else f"{node} -> {nxt}")
            elif nxt not in state:
                visit(nxt, stack + [nxt])
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node, [node])
    assert not cycles, "\n".join(cycles)


def test_the_rules_catch_a_forbidden_arrow(tmp_path):
    """The walker itself: a train -> write import and a relative import are seen."""
    f = REPO / "rhinovla_data" / "train" / "_probe_layout.py"
    f.write_text("def f():\n    from rhinovla_data.write import writer\n    from ..write.stats import stream_norm_stats\n")
    try:
        names = [n for _, n in _imports(f)]
        assert "rhinovla_data.write.writer" in names and "rhinovla_data.write.stats" in names
        with pytest.raises(AssertionError, match="rhinovla_data.train -> rhinovla_data.write is not allowed"):
            test_every_arrow_points_down()
    finally:
        f.unlink()


def _modules_after(code: str) -> set[str]:
    prog = code + "\nimport json, sys\nprint(json.dumps(sorted(sys.modules)))"
    p = subprocess.run([sys.executable, "-c", prog], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    return set(json.loads(p.stdout.strip().splitlines()[-1]))


def test_training_data_loads_no_writer():
    mods = _modules_after("import rhinovla_data.train.loader, rhinovla_data.train.sampler")
    assert "lerobot.datasets.dataset_writer" not in mods
    assert not any(m.startswith("rhinovla_data.write") for m in mods), sorted(m for m in mods if m.startswith("rhinovla_data.write"))


def test_inference_loads_no_writer_and_no_converter():
    mods = _modules_after("import rhinovla_model.policy")
    bad = sorted(m for m in mods if m.startswith(("rhinovla_data.write", "converters", "rhinovla_cli", "lerobot.datasets.dataset_writer")))
    assert not bad, bad


def test_fixture_generators_are_not_converters():
    from converters.registry import load_converters

    convs = load_converters()
    mods = {c.convert.__module__ for c in convs.values()}
    assert not any(m.startswith("converters.fixtures") for m in mods)
    assert (REPO / "converters" / "fixtures").is_dir() and not list((REPO / "converters").glob("*_fixtures.py"))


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


def test_console_scripts_live_in_the_cli_layer():
    scripts = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))["project"]["scripts"]
    assert sorted(scripts) == sorted(f"rhinovla-{n}" for n in ("convert", "validate", "stats", "mix", "inspect", "train", "model", "deploy"))
    for name, target in scripts.items():
        assert target == f"rhinovla_cli.{name.removeprefix('rhinovla-')}:main", (name, target)
