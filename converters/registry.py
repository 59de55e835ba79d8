"""One interface for every converter family, and the registry `rhinovla-convert` builds from.

A family is one raw format: one module of this package that defines, at module level,

    NAME = "agibot"                      # the subcommand
    HELP = "AgiBot World Beta raw trees"
    ROBOTS = ("agibot_g1", ...)          # shipped robot mappings it reads (schemas/robots/); () = user files
    SRC_HELP = "RAW_ROOT (...)"          # how the source is named in messages
    def add_arguments(parser): ...       # SRC, --robot and the family's own flags
    def from_args(args) -> Invocation    # command line -> (src, robot, params); checks the mapping
    def convert(src, out, robot, options, **params) -> WriteSummary
    def demo(tmp, invocation, variant) -> Invocation   # writes a small raw input under tmp
    def report(summary, invocation)      # optional: an extra (headers, rows) table after the run
    USER_MAPPING = "--robot FILE.yaml"   # optional: the family reads a user's own mapping this way
    EXAMPLES = "examples: ..."           # optional: the family's own examples, first in its --help
    def answer(args) -> int | None       # optional: a command line it answers without converting
                                         #   (lerobot's --draft-mapping); the exit status, None: convert

`load_converters()` imports every module of the package and builds a `Converter` from it.

The command line adds the run options every family shares (`--out`, `--overwrite`, `--workers`,
... -> `rhinovla_data.write.shards.RunOptions`), runs `convert` and prints the summary; the
conversion loop itself is `rhinovla_data.write.shards.convert_sharded` for every family.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class Invocation:
    """What one command line asks a family to convert: source, robot mapping, family options."""

    src: Any  # a path, or a list of paths (rosbag); None when not given
    robot: str | None  # shipped robot name or mapping YAML path
    params: dict[str, Any] = field(default_factory=dict)  # keyword arguments of `convert`
    label: str = ""  # what the demo generated (printed as "demo: generated ...")

    def with_source(self, src: Any, robot: str | None = None, label: str = "") -> Invocation:
        return replace(self, src=src, robot=self.robot if robot is None else robot, label=label)


@dataclass(frozen=True)
class Converter:
    name: str
    help: str
    robots: tuple[str, ...]  # robot mappings (schemas/robots/*.yaml) this family reads; () = user mapping files
    add_arguments: Callable[[argparse.ArgumentParser], None]
    from_args: Callable[[argparse.Namespace], Invocation]  # also checks the mapping: schema errors before any write
    convert: Callable[..., Any]  # (src, out, robot, options, **params) -> WriteSummary
    demo: Callable[[Path, Invocation, str | None], Invocation]  # writes a small raw input under tmp (variant: --demo's value)
    src_help: str = "SRC"  # how the source is named in messages
    report: Callable[[Any, Invocation], tuple[list[str], list[list[Any]]] | None] | None = None  # an extra table (e.g. bag alignment)
    user_mapping: str | None = None  # how a user's own mapping YAML is given (e.g. "--robot FILE.yaml"), listed by --list
    examples: str = ""  # the family's own --help examples
    answer: Callable[[argparse.Namespace], int | None] | None = None  # answers a command line without converting (exit status), or None


CONVERTERS: dict[str, Converter] = {}


def register(conv: Converter) -> Converter:
    if conv.name in CONVERTERS:
        raise ValueError(f"converter {conv.name!r} registered twice")
    CONVERTERS[conv.name] = conv
    return conv


def get_converter(name: str) -> Converter:
    if name not in CONVERTERS:
        raise KeyError(f"unknown converter {name!r}; known: {', '.join(sorted(CONVERTERS))}")
    return CONVERTERS[name]


def from_module(module: Any) -> Converter:
    """The Converter a family module defines (see the module doc); a missing name is an error."""
    names = ("NAME", "HELP", "ROBOTS", "add_arguments", "from_args", "convert", "demo")
    missing = [n for n in names if not hasattr(module, n)]
    if missing:
        raise TypeError(f"{module.__name__}: a converter module must define {', '.join(missing)}")
    return Converter(
        name=module.NAME,
        help=module.HELP,
        robots=tuple(module.ROBOTS),
        add_arguments=module.add_arguments,
        from_args=module.from_args,
        convert=module.convert,
        demo=module.demo,
        src_help=getattr(module, "SRC_HELP", "SRC"),
        report=getattr(module, "report", None),
        user_mapping=getattr(module, "USER_MAPPING", None),
        examples=getattr(module, "EXAMPLES", ""),
        answer=getattr(module, "answer", None),
    )


def load_converters() -> dict[str, Converter]:
    """Import every converter module of the package and register the family it defines (once)."""
    import importlib
    import pkgutil

    for info in pkgutil.iter_modules([str(Path(__file__).parent)]):
        if info.name == "registry" or info.ispkg:
            continue
        conv = from_module(importlib.import_module(f"converters.{info.name}"))
        if conv.name not in CONVERTERS:
            register(conv)
    return CONVERTERS
