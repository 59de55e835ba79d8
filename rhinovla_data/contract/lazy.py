"""Heavy libraries imported on first use, so every command's `--help` and `--list` start at once.

    av = lazy_import("av")                  # instead of `import av`
    pq = lazy_import("pyarrow.parquet")     # instead of `import pyarrow.parquet as pq`

The name is bound at module level as before; the library is imported (and enters `sys.modules`)
the first time an attribute of it is read, e.g. `av.open(...)` or `except av.error.FFmpegError`.
Until then nothing of it is loaded. `tests/test_layout.py` checks that the command-line layer
imports none of torch, lerobot, transformers, datasets, av, cv2, h5py, pyarrow, ... for `--help`.
"""

from __future__ import annotations

import importlib
import types


class LazyModule(types.ModuleType):
    """Stands for module `name`; imports it on the first attribute read and forwards to it."""

    def __init__(self, name: str):
        super().__init__(name, f"lazily imported {name}")
        self.__dict__["_lazy_module"] = None

    def _load(self) -> types.ModuleType:
        module = self.__dict__["_lazy_module"]
        if module is None:
            module = importlib.import_module(self.__name__)
            self.__dict__["_lazy_module"] = module
        return module

    def __getattr__(self, attr: str):  # only reached for names not set on the proxy itself
        return getattr(self._load(), attr)

    def __dir__(self) -> list[str]:
        return dir(self._load())

    def __repr__(self) -> str:
        state = "loaded" if self.__dict__["_lazy_module"] is not None else "not loaded yet"
        return f"<lazy module {self.__name__!r} ({state})>"


def lazy_import(name: str) -> types.ModuleType:
    """Module `name` (dotted) as a proxy that imports it on first attribute access."""
    return LazyModule(name)
