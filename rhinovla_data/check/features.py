"""Validation rules on info.json's feature declarations: the contract's per-frame features (SPEC
section 3) with their dtypes and shapes, and the names of the video features."""

from __future__ import annotations

from typing import Any

from rhinovla_data.check.report import ValidationReport
from rhinovla_data.check.sidecar_rules import VIEW_MAP
from rhinovla_data.contract.columns import ACTION_MASK, CURRENT_TO_LEGACY, STATE_MASK
from rhinovla_data.contract.schema import SLOT_DIM, view_registry

CONTRACT = "contract features"
# feature -> (accepted dtypes, shape)
DECLARED = {
    "observation.state": (("float32",), [SLOT_DIM]),
    "action": (("float32",), [SLOT_DIM]),
    "mask.state": (("bool", "uint8"), [SLOT_DIM]),
    "mask.action": (("bool", "uint8"), [SLOT_DIM]),
    "instance_id": (("int64",), [1]),
}


def video_keys(features: dict[str, Any]) -> set[str]:
    return {k for k, ft in features.items() if isinstance(ft, dict) and ft.get("dtype") == "video"}


def check_features(report: ValidationReport, features: dict[str, Any]) -> None:
    """The contract's features are declared with their dtype and shape; every video feature is
    named observation.images.{role}_{modality}."""
    for key, (dtype, shape) in DECLARED.items():
        ft = features.get(key)
        if ft is None and CURRENT_TO_LEGACY.get(key) in features:
            report.add(CONTRACT, f"meta/info.json features.{CURRENT_TO_LEGACY[key]}",
                       f"legacy mask name (rule: the masks are {STATE_MASK} / {ACTION_MASK}, SPEC section 3; run rhinovla-stats DIR --migrate)")
        elif ft is None:
            report.add(CONTRACT, f"meta/info.json features.{key}", "missing")
        elif not isinstance(ft, dict) or ft.get("dtype") not in dtype or list(ft.get("shape", [])) not in (shape, [] if shape == [1] else shape):
            got = (ft.get("dtype"), ft.get("shape")) if isinstance(ft, dict) else (ft, None)
            report.add(CONTRACT, f"features.{key}", f"dtype {got[0]} shape {got[1]}, expected {'/'.join(dtype)} {shape}")
    registry = view_registry()
    for k in sorted(video_keys(features)):
        try:
            registry.parse_feature_key(k)
        except KeyError as err:
            report.add(VIEW_MAP, f"features.{k}", err.args[0])
