"""One exception family for the toolkit. Messages name where (file, episode, field) and the rule."""

from __future__ import annotations


class RhinoVLAError(Exception):
    """Base class of every error this toolkit raises on purpose."""


class SchemaError(RhinoVLAError):
    """A schema or robot-mapping file breaks a rule. Raised before anything is written.

    Collects every problem of a file and reports them together, one line each:
    `schemas/robots/x.yaml: state[2].slots[0]: unknown slot 'arm0_j7' (known: ...)`.
    """

    def __init__(self, path: str, problems: list[str]):
        self.path = str(path)
        self.problems = list(problems)
        lines = "\n".join(f"  {self.path}: {p}" for p in self.problems)
        super().__init__(f"{len(self.problems)} problem(s) in {self.path}:\n{lines}")


class EpisodeError(RhinoVLAError):
    """One source episode cannot be converted; it is quarantined, the rest go on.

    `reasons` lists every problem found in the episode, each naming the file and field.
    """

    def __init__(self, episode: str, reasons: list[str], file: str | None = None):
        self.episode = episode
        self.file = file
        self.reasons = list(reasons)
        where = f"{file}: " if file else ""
        super().__init__(f"episode {episode}: {where}" + "; ".join(self.reasons))
