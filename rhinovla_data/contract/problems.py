"""One collector for config validation: every problem of a file is reported at once.

    problems = Problems()
    problems.unknown_keys("views[0]", row, VIEW_KEYS)
    problems.add("fps", f"expected a positive integer, got {fps!r}")
    problems.raise_for(path)          # SchemaError listing `path: where: problem` lines

It is a list of strings, so helpers that take `problems: list[str]` can append to it directly.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable, Iterator, Mapping

from rhinovla_data.contract.errors import RhinoVLAError, SchemaError


def did_you_mean(name: str, known: Iterable[str]) -> str:
    """' (did you mean 'x'?)' for a close match among `known`, else ''."""
    close = difflib.get_close_matches(str(name), list(known), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def known_list(known: Iterable[str], *, sort: bool = False) -> str:
    items = [str(k) for k in known]
    return ", ".join(sorted(items) if sort else items)


def check_selection(where: str, flag: str, wanted: Iterable, found: Iterable) -> None:
    """Refuse ids that a selection flag (--episodes, --tasks) names and the source does not hold.

    Raised while planning, so a typo exits 2 before anything is written instead of converting nothing.
    """
    found = set(found)
    missing = [w for w in dict.fromkeys(wanted) if w not in found]
    if missing:
        order = sorted(found, key=lambda x: (len(str(x)), str(x)))
        shown = ", ".join(map(str, order[:12])) + (f", ... ({len(order)} in all)" if len(order) > 12 else "")
        raise RhinoVLAError(
            f"{where}: {flag} {', '.join(map(str, missing))}: not in the source (it holds {shown or 'none'})"
        )


class Problems(list[str]):
    def add(self, where: str, message: str) -> None:
        self.append(f"{where}: {message}" if where else message)

    def unknown_keys(self, where: str, doc: Mapping, known: Iterable[str]) -> list[str]:
        """One problem per key of `doc` not in `known` ("unknown key (known: ...)"); returns those keys.

        `known` is listed in its own order, or sorted when it is a set.
        """
        sort = isinstance(known, (set, frozenset))
        known = list(known)
        bad = [k for k in doc if k not in known]
        for key in bad:
            self.add(f"{where}.{key}" if where else str(key), f"unknown key (known: {known_list(known, sort=sort)})")
        return bad

    def mappings(self, where: str, rows: Iterable, known: Iterable[str], *, label: str | None = None,
                 expected: str = "a mapping") -> Iterator[tuple[str, int, dict]]:
        """The rows of a list that are mappings, as (where of the row, index, row).

        A row that is not a mapping is a problem ("must be a mapping"); unknown keys of the others
        are reported. A row is named by its `label` key when it has one (`views[head_camera]`),
        else by its index (`views[2]`).
        """
        known = known if isinstance(known, (set, frozenset)) else list(known)
        for i, row in enumerate(rows):
            if not isinstance(row, dict):
                self.add(f"{where}[{i}]", f"must be {expected}" if expected == "a mapping" else f"expected {expected}, got {row!r}")
                continue
            here = f"{where}[{row.get(label, f'#{i}') if label else i}]"
            self.unknown_keys(here, row, known)
            yield here, i, row

    def unknown_value(self, where: str, what: str, value: object, known: Iterable[str]) -> None:
        known = list(known)
        self.add(where, f"unknown {what} {value!r} (known: {known_list(known)})")

    def raise_for(self, path: str, error: type[SchemaError] = SchemaError) -> None:
        if self:
            raise error(str(path), list(self))
