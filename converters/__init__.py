"""Per-format converters. Each module registers itself; the CLI's choices come from the registry."""

from converters.registry import CONVERTERS, Converter, get_converter, register

__all__ = ["CONVERTERS", "Converter", "get_converter", "register"]
