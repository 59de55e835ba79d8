"""The README's reference of slot names and view roles, generated from `schemas/` (never by hand).

    uv run python -m rhinovla_data.contract.schema_doc README.md   # rewrite the block in place

The block sits between BEGIN and END in README.md; tests/test_readme_schema.py fails when it
differs from what `render()` makes of schemas/slots72.yaml and schemas/views.yaml.
"""

from __future__ import annotations

import sys
from pathlib import Path

from rhinovla_data.contract.schema import load_yaml, schema_dir, slot_space, view_registry

BEGIN = "<!-- BEGIN generated from schemas/ by rhinovla_data/contract/schema_doc.py: do not edit -->"
END = "<!-- END generated -->"


def _span(indices: list[int]) -> str:
    return f"D{indices[0]}" if len(indices) == 1 else f"D{indices[0]}-D{indices[-1]}"


def render() -> str:
    """Markdown: every slot name by group (index range, unit), then the view roles and modalities."""
    space, registry = slot_space(), view_registry()
    slots_doc = load_yaml(Path(space.path))
    views_doc = load_yaml(schema_dir() / "views.yaml")
    lines = [
        f"Slot names (`slots:` in a robot YAML), schema version {space.version}, {space.dim} slots:",
        "",
        "| slots | group | unit | names |",
        "|---|---|---|---|",
    ]
    for group in space.groups:
        members = [s for s in space.slots if s.group == group]
        if not members:
            continue
        units = ", ".join(dict.fromkeys(s.unit for s in members))
        meaning = slots_doc["groups"].get(group, "")
        names = ", ".join(f"`{s.name}`" for s in members)
        lines.append(f"| {_span([s.index for s in members])} | {group}: {meaning} | {units} | {names} |")
    lines += ["", "View roles (`role:`), the feature key being `observation.images.{role}_{modality}`:", "",
              "| role | camera |", "|---|---|"]
    lines += [f"| `{r}` | {views_doc['roles'][r]} |" for r in registry.roles]
    lines += ["", "Modalities (`modality:`): " + "; ".join(f"`{m}` {views_doc['modalities'][m]}" for m in registry.modalities) + "."]
    return "\n".join(lines)


def block() -> str:
    return f"{BEGIN}\n{render()}\n{END}"


def replace_block(text: str) -> str:
    """`text` with its generated block replaced by the current one (ValueError when it has none)."""
    start, end = text.find(BEGIN), text.find(END)
    if start < 0 or end < start:
        raise ValueError(f"no generated block ({BEGIN!r} ... {END!r})")
    return text[:start] + block() + text[end + len(END):]


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if not args:
        print(block())
        return 0
    path = Path(args[0])
    path.write_text(replace_block(path.read_text(encoding="utf-8")), encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
