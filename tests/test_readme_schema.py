"""README.md lists the 72 slot names and the view roles as generated from schemas/ (issue 26 section 5):
this fails whenever the README and the schemas disagree, and says how to regenerate the block."""

from __future__ import annotations

from pathlib import Path

from rhinovla_data.contract.schema import slot_space, view_registry
from rhinovla_data.contract.schema_doc import BEGIN, END, block, render

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_slot_and_role_reference_matches_schemas():
    text = README.read_text(encoding="utf-8")
    assert text.count(BEGIN) == 1 and text.count(END) == 1, "README.md must hold the generated block once"
    found = text[text.index(BEGIN): text.index(END) + len(END)]
    assert found == block(), "README.md is out of date with schemas/: run `uv run python -m rhinovla_data.contract.schema_doc README.md`"


def test_the_reference_names_every_slot_and_role():
    ref = render()
    assert all(f"`{s.name}`" in ref for s in slot_space().slots) and len(slot_space().slots) == 72
    assert all(f"| `{r}` |" in ref for r in view_registry().roles)
