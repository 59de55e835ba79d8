"""The report of a dataset validation: every violation of every rule, counted and listed by rule."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# Per rule, at most this many occurrences are listed; the count says how many there were.
MAX_EXAMPLES = 5


@dataclass(frozen=True)
class Violation:
    rule: str
    where: str
    detail: str

    def __str__(self) -> str:
        return f"[{self.rule}] {self.where}: {self.detail}"


@dataclass
class ValidationReport:
    root: str
    violations: list[Violation] = field(default_factory=list)
    checked: list[str] = field(default_factory=list)
    episodes: int = 0
    frames: int = 0
    counts: dict[str, int] = field(default_factory=dict)  # rule -> number of violations (may exceed the listed ones)
    decoded_frames: int = 0  # full mode: frames decoded, and the seconds it took
    decode_seconds: float = 0.0
    notes: list[str] = field(default_factory=list)  # what was not checked and why (not violations)

    @property
    def ok(self) -> bool:
        return not self.violations

    @property
    def failed_rules(self) -> list[str]:
        """The rules with at least one violation, in checking order."""
        return [r for r in self.checked if r in self.counts] + sorted(set(self.counts) - set(self.checked))

    def add(self, rule: str, where: str, detail: str, count: int = 1) -> None:
        """Record a violation; `count` > 1 when this example stands for several of the same kind."""
        self.counts[rule] = self.counts.get(rule, 0) + count
        if sum(1 for v in self.violations if v.rule == rule) < MAX_EXAMPLES:
            self.violations.append(Violation(rule, where, detail))

    def note(self, text: str) -> None:
        if text not in self.notes:
            self.notes.append(text)

    def add_many(self, rule: str, hits: np.ndarray, describe) -> None:
        """Record every True of a boolean hit array; the first few are listed via describe(index)."""
        total = int(np.count_nonzero(hits))
        if not total:
            return
        listed = sum(1 for v in self.violations if v.rule == rule)
        for idx in np.argwhere(hits)[: max(0, MAX_EXAMPLES - listed)]:
            self.violations.append(Violation(rule, *describe(tuple(int(i) for i in idx))))
        self.counts[rule] = self.counts.get(rule, 0) + total

    def format(self) -> str:
        lines = [f"{self.root}: {self.episodes} episodes, {self.frames} frames, {len(self.checked)} rules checked"]
        by_rule: dict[str, list[Violation]] = {}
        for v in self.violations:
            by_rule.setdefault(v.rule, []).append(v)
        for rule in self.checked:
            vs = by_rule.get(rule, [])
            n = self.counts.get(rule, len(vs))
            lines.append(f"  {'FAIL' if vs else 'ok  '}  {rule}" + (f"  ({n} violation(s))" if vs else ""))
            for v in vs[:MAX_EXAMPLES]:
                lines.append(f"          {v.where}: {v.detail}")
            if n > len(vs[:MAX_EXAMPLES]):
                lines.append(f"          ... and {n - len(vs[:MAX_EXAMPLES])} more")
        for note in self.notes:
            lines.append(f"  note  {note}")
        if self.decoded_frames:
            rate = self.decode_seconds / self.decoded_frames * 1000
            lines.append(f"  decoded every frame: {self.decoded_frames} frames in {self.decode_seconds:.1f}s ({rate:.2f}s per 1000 frames)")
        lines.append("VALID" if self.ok else f"INVALID: {sum(self.counts.values())} violation(s)")
        return "\n".join(lines)
