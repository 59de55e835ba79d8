"""Validation rules on the sidecar document meta/rhinovla.json itself (SPEC section 3): its keys and
format, the slot schema and view registry it was written against (version and sha256), its view
map against info.json's video features and against the mapping document it carries, and that
document against the sha256 recorded for it (and in info.json's provenance)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rhinovla_data.check.meta import check_provenance
from rhinovla_data.check.report import ValidationReport
from rhinovla_data.contract.errors import SchemaError
from rhinovla_data.contract.schema import file_sha256, load_yaml, schema_dir, slot_space, view_registry
from rhinovla_data.contract.sidecar import LEGACY_SIDECAR_FORMAT, SIDECAR, SIDECAR_FORMAT

SIDECAR_RULE = "sidecar present and matching"
VIEW_MAP = "view map matches video features"
MAPPING_DOC = "mapping document matches its sha256"
KEYS = ("format", "slot_schema_version", "robot", "instance_id", "view_map", "mapping", "norm_stats")


def check_sidecar(report: ValidationReport, info: dict[str, Any], sidecar: dict[str, Any], video_keys: set[str]) -> None:
    """Every rule on the sidecar document (the per-episode file and the statistics have their own)."""
    _check_versions(report, info, sidecar)
    vm = sidecar.get("view_map") if isinstance(sidecar.get("view_map"), dict) else {}
    check_view_map(report, vm, video_keys)
    mapping = sidecar.get("mapping") if isinstance(sidecar.get("mapping"), dict) else {}
    doc = mapping.get("document") if isinstance(mapping.get("document"), dict) else None
    if doc is not None:
        _check_views_against_document(report, vm, doc)
        check_document_sha256(report, mapping, doc)
    check_provenance(report, info, sidecar)


def _check_versions(report: ValidationReport, info: dict[str, Any], sidecar: dict[str, Any]) -> None:
    space, registry = slot_space(), view_registry()
    for key in KEYS:
        if key not in sidecar:
            report.add(SIDECAR_RULE, f"{SIDECAR}.{key}", "missing")
    if sidecar.get("format") not in (SIDECAR_FORMAT, LEGACY_SIDECAR_FORMAT):
        report.add(SIDECAR_RULE, f"{SIDECAR}.format", f"{sidecar.get('format')!r}, expected {SIDECAR_FORMAT!r}")
    if sidecar.get("slot_schema_version") != space.version:
        report.add(SIDECAR_RULE, f"{SIDECAR}.slot_schema_version",
                   f"{sidecar.get('slot_schema_version')!r}, this toolkit's slot schema is version {space.version}")
    elif "slot_schema_sha256" in sidecar and sidecar["slot_schema_sha256"] != space.sha256:
        report.add(SIDECAR_RULE, f"{SIDECAR}.slot_schema_sha256", f"{str(sidecar['slot_schema_sha256'])[:16]}..., the slot schema of version "
                   f"{space.version} ({Path(space.path).name}) has sha256 {space.sha256[:16]}... (the slots may not mean what the data assumes)")
    if "view_registry_version" in sidecar and sidecar["view_registry_version"] != registry.version:
        report.add(SIDECAR_RULE, f"{SIDECAR}.view_registry_version",
                   f"{sidecar['view_registry_version']!r}, this toolkit's view registry is version {registry.version}")
    if info.get("robot_type") != sidecar.get("robot"):
        report.add(SIDECAR_RULE, f"{SIDECAR}.robot", f"{sidecar.get('robot')!r} != info.json robot_type {info.get('robot_type')!r}")


def check_view_map(report: ValidationReport, vm: dict[str, Any], video_keys: set[str]) -> None:
    """The view map names exactly the video features, each by its role and modality."""
    registry = view_registry()
    for k in sorted(set(vm) - video_keys):
        report.add(VIEW_MAP, f"{SIDECAR}.view_map.{k}", "no such video feature")
    for k in sorted(video_keys - set(vm)):
        report.add(VIEW_MAP, f"features.{k}", "video feature missing from the sidecar view map")
    for k, v in vm.items():
        if k in video_keys:
            try:
                if registry.feature_key(v.get("role"), v.get("modality")) != k:
                    report.add(VIEW_MAP, f"{SIDECAR}.view_map.{k}", f"role/modality {v.get('role')}/{v.get('modality')} do not name this key")
            except (KeyError, AttributeError) as err:
                report.add(VIEW_MAP, f"{SIDECAR}.view_map.{k}", str(err.args[0] if err.args else err))


def _check_views_against_document(report: ValidationReport, vm: dict[str, Any], doc: dict[str, Any]) -> None:
    """Each view map entry is a view of the mapping document: same camera, role and modality, and a
    source among the view's candidates (the converter picks one per dataset)."""
    registry = view_registry()
    declared = {}
    for row in doc.get("views") or []:
        if isinstance(row, dict):
            try:
                declared[registry.feature_key(row.get("role"), row.get("modality"))] = row
            except KeyError:
                continue  # a mapping problem, not the dataset's: the converter refused such a view
    for k, v in vm.items():
        if not isinstance(v, dict):
            report.add(VIEW_MAP, f"{SIDECAR}.view_map.{k}", f"a {type(v).__name__}, not an object")
            continue
        row = declared.get(k)
        if row is None:
            report.add(VIEW_MAP, f"{SIDECAR}.view_map.{k}", f"the mapping document ({SIDECAR}.mapping.document.views) declares no such view")
            continue
        for field in ("camera", "role", "modality"):
            if v.get(field) != row.get(field):
                report.add(VIEW_MAP, f"{SIDECAR}.view_map.{k}.{field}", f"{v.get(field)!r}, the mapping document says {row.get(field)!r}")
        candidates = row.get("source") if isinstance(row.get("source"), list) else [row.get("source")]
        if v.get("source") not in candidates:
            report.add(VIEW_MAP, f"{SIDECAR}.view_map.{k}.source", f"{v.get('source')!r} is none of the mapping document's sources {candidates}")


def check_document_sha256(report: ValidationReport, mapping: dict[str, Any], doc: dict[str, Any]) -> None:
    """The carried mapping document is the YAML whose sha256 is recorded. The sha256 is of the
    file's bytes, so it is checked against the shipped robot file of that name (schemas/robots/)
    when that file has the recorded sha256; a mapping the toolkit does not ship is noted, not checked."""
    name, want = mapping.get("file"), mapping.get("sha256")
    if not isinstance(name, str) or not isinstance(want, str):
        return
    path = schema_dir() / "robots" / Path(name).name
    try:
        if not path.is_file() or file_sha256(path) != want:
            report.note(f"{SIDECAR}.mapping.document: not checked against its sha256 {want[:12]}... (no file {name} with that sha256 "
                        "ships in schemas/robots/; a user mapping)")
            return
        shipped = load_yaml(path)
    except (OSError, SchemaError):
        return
    if shipped != doc:
        changed = sorted(k for k in set(shipped) | set(doc) if shipped.get(k) != doc.get(k))
        report.add(MAPPING_DOC, f"{SIDECAR}.mapping.document", f"differs from {name} (sha256 {want[:12]}...) in {', '.join(changed[:6])}")
