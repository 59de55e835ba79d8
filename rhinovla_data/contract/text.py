"""Text fields of a source (task names, scene texts, sub-task texts): text, or a named problem.

    text, note = as_text(info.get("task_name"), "task_info[648642].task_name")

A source's JSON or metadata may hold a list, a number or a mapping where text belongs. Written
with `str()` they became training prompts such as "['pick', 'place']" or "{'en': ...}". Here:
- a string (or UTF-8 bytes) is the text, whitespace collapsed; None or "" is "" (absent);
- a list of strings is several texts of one field: they are joined with "; " in order and
  `note` says so (the caller keeps it as a warning of the episode);
- anything else (a number, a boolean, a mapping, a nested list, bytes that are not UTF-8) raises
  TextError naming the field and what it holds: the caller quarantines the episode when the text
  is required, or drops the field with a warning when it is optional.
"""

from __future__ import annotations

from typing import Any

JOIN = "; "


class TextError(ValueError):
    """A text field holds something that is not text; the message names the field and the value's type."""


def as_text(value: Any, where: str) -> tuple[str, str | None]:
    """(whitespace-collapsed text, note or None) of a text field; TextError when it is not text (see module doc)."""
    if value is None:
        return "", None
    if isinstance(value, bytes):
        try:
            value = value.decode("utf-8")
        except UnicodeDecodeError as err:
            raise TextError(f"{where}: bytes that are not UTF-8 text (byte {err.start}: {err.reason})") from err
    if isinstance(value, str):
        return " ".join(value.split()), None
    if isinstance(value, (list, tuple)) and all(isinstance(v, (str, bytes)) for v in value):
        parts = [as_text(v, where)[0] for v in value]
        parts = [p for p in parts if p]
        if len(parts) <= 1:
            return (parts[0] if parts else ""), None
        return JOIN.join(parts), f"{where}: a list of {len(parts)} texts, joined with {JOIN!r} in order"
    shown = repr(value)
    shown = shown if len(shown) <= 80 else shown[:77] + "..."
    raise TextError(f"{where}: expected text, got a {type(value).__name__} ({shown}) (rule: text fields hold text)")
