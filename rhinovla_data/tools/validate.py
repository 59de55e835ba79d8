"""Validation of a converted dataset against the whole contract (SPEC sections 1-3).

    report = validate_dataset("out/agibot_demo")
    report = validate_dataset("out/agibot_demo", full=True)   # decode every frame
    report.ok          # False when any violation
    print(report.format())

The rules live in `rhinovla_data.write.validation` (the writer gates on them before an output
replaces an existing dataset, and write may not import tools); this is their public name.
"""

from __future__ import annotations

from rhinovla_data.write.validation import (
    MAX_EXAMPLES,
    RULES,
    ValidationError,
    ValidationReport,
    Violation,
    rejected_path,
    require_valid,
    validate_dataset,
)

__all__ = ["MAX_EXAMPLES", "RULES", "ValidationError", "ValidationReport", "Violation", "rejected_path", "require_valid", "validate_dataset"]
