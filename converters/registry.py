"""Registry of converter families: name -> Converter. `rhinovla-convert` builds its subcommands from it."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass


@dataclass(frozen=True)
class Converter:
    name: str
    help: str
    robots: tuple[str, ...]  # robot mappings (schemas/robots/*.yaml) this family reads
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]  # returns the process exit code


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
