"""Hardware specs for the emulator: one YAML per device in schemas/hardware/, validated on load.

    hw = load_hardware("r1")                 # schemas/hardware/r1.yaml
    hw = load_hardware("my_board.yaml")      # any file with the same fields
    hw.fp16_tflops, hw.source("dram_gbs")    # 250.0, "vendor"

Each field is `{value: NUMBER, source: vendor | assumption, note: "..."}`: `vendor` = a published
figure, `assumption` = ours (the note says which were calibrated, and against what).
Validation collects every problem of the file and raises once, one line per field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import yaml

from rhinovla_deploy.errors import DeployError

HARDWARE_DIR = Path(__file__).resolve().parents[1] / "schemas" / "hardware"
SOURCES = ("vendor", "assumption")

# field -> (what it is, unit); all must be present, finite and >= 0 (> 0 where marked)
FIELDS: dict[str, tuple[str, bool]] = {
    "int8_tops": ("INT8 peak, TOPS", True),
    "fp16_tflops": ("FP16 peak, TFLOPS (W8A16 GEMMs compute at this rate)", True),
    "cores": ("compute cores", True),
    "dram_gbs": ("DRAM bandwidth, GB/s", True),
    "scratchpad_mib": ("on-chip scratchpad / shared memory that fused intermediates may live in, MiB", False),
    "memory_efficiency": ("fraction of DRAM bandwidth a streaming kernel reaches", True),
    "gemm_efficiency_max": ("GEMM fraction of FP16 peak at large sizes", True),
    "gemm_rows_half": ("GEMM rows (tokens) at which the efficiency is half its max; 0 = flat", False),
    "gemm_weight_half": ("GEMM weight elements (K*N) at which the efficiency is half; 0 = flat", False),
    "attention_efficiency": ("fused attention fraction of FP16 peak", True),
    "launch_us": ("per-kernel launch/scheduling overhead, us (fusion cuts the number of kernels)", False),
    "host_ms": ("per inference: input upload, sync, result download, ms", False),
    "step_us": ("per denoising step: loop sync, us", False),
}


@dataclass(frozen=True)
class Hardware:
    name: str
    description: str
    path: str
    values: dict[str, float]
    sources: dict[str, str]
    notes: dict[str, str]

    def __getattr__(self, item: str) -> float:
        values = object.__getattribute__(self, "values")
        if item in values:
            return values[item]
        raise AttributeError(item)

    def source(self, field: str) -> str:
        return self.sources[field]

    def replace(self, **values: float) -> Hardware:
        """A copy with some numbers changed (sensitivity studies: `hw.replace(dram_gbs=100)`)."""
        unknown = set(values) - set(FIELDS)
        if unknown:
            raise DeployError(f"hardware {self.name!r}: unknown fields {sorted(unknown)} (known: {', '.join(FIELDS)})")
        return Hardware(self.name, self.description, self.path, {**self.values, **values}, self.sources, self.notes)

    def to_dict(self) -> dict:
        return {"name": self.name, "description": self.description,
                **{k: {"value": v, "source": self.sources[k], **({"note": self.notes[k]} if self.notes.get(k) else {})}
                   for k, v in self.values.items()}}


def known_hardware() -> dict[str, Path]:
    return {p.stem: p for p in sorted(HARDWARE_DIR.glob("*.yaml"))}


def parse_hardware(raw: object, path: str) -> Hardware:
    problems: list[str] = []
    if not isinstance(raw, dict):
        raise DeployError(f"{path}: expected a mapping of fields, got {type(raw).__name__}")
    values, sources, notes = {}, {}, {}
    for field, (what, positive) in FIELDS.items():
        if field not in raw:
            problems.append(f"{field}: missing ({what})")
            continue
        entry = raw[field]
        if not isinstance(entry, dict) or "value" not in entry:
            problems.append(f"{field}: expected {{value: NUMBER, source: vendor|assumption}}, got {entry!r}")
            continue
        v, src = entry["value"], entry.get("source")
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            problems.append(f"{field}: value {v!r} is not a finite number")
        elif v < 0 or (positive and v == 0):
            problems.append(f"{field}: value {v!r} must be {'> 0' if positive else '>= 0'} ({what})")
        if src not in SOURCES:
            problems.append(f"{field}: source {src!r} is not one of {', '.join(SOURCES)}")
        values[field], sources[field], notes[field] = float(v) if isinstance(v, (int, float)) else v, src, entry.get("note", "")
    unknown = sorted(set(raw) - set(FIELDS) - {"name", "description"})
    if unknown:
        problems.append(f"unknown fields {unknown} (known: {', '.join(FIELDS)})")
    if problems:
        raise DeployError(f"{len(problems)} problem(s) in hardware spec {path}:\n" + "\n".join(f"  {path}: {p}" for p in problems))
    return Hardware(str(raw.get("name", Path(path).stem)), str(raw.get("description", "")), path, values, sources, notes)


def load_hardware(name_or_path: str | Path) -> Hardware:
    """A known name (`r1`, `orin`, ... = schemas/hardware/*.yaml) or a path to a YAML file."""
    known = known_hardware()
    s = str(name_or_path)
    if s in known:
        path = known[s]
    elif s.endswith((".yaml", ".yml")) or Path(s).is_file():
        path = Path(s)
        if not path.is_file():
            raise DeployError(f"hardware spec {s}: no such file (known hardware: {', '.join(known)})")
    else:
        raise DeployError(f"unknown hardware {s!r}; known hardware: {', '.join(known)} (or a path to a .yaml spec)")
    try:
        raw = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise DeployError(f"hardware spec {path}: not valid YAML: {err}") from err
    return parse_hardware(raw, str(path))
