"""Hardware profiles for the emulator: one YAML per device in schemas/hardware/ (or a calibrated file), validated on load.

    hw = load_hardware("r1")                  # schemas/hardware/r1.yaml
    hw = load_hardware("local")               # written by `rhinovla-deploy calibrate --hardware local`
    hw.dram_gbs, hw.source("dram_gbs")        # 200.0, "spec"
    st = hw.stack("eager"); st.op_us          # the numbers of one software stack on this device

Every number is `{value: NUMBER, source: spec | measured | fitted | assumed, note: ...}`:
    spec      a vendor sheet figure (the note says which)
    measured  a microbenchmark on the device; `command:` says how to re-run it
    fitted    fitted to named figures; `fitted_to:` lists them (microbenchmark shapes or report figures)
    assumed   none of these: a guess the note justifies; reports list every assumed number they rest on
Device numbers sit at the top level; the numbers of each software stack (sdk: eager PyTorch, compiled
graph, vendor runtime; see stacks.py) under `stacks: {name: {...}}`. Validation collects every problem of
the file and raises once, one line per field.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from rhinovla_data.contract.errors import SchemaError
from rhinovla_data.contract.schema import load_yaml
from rhinovla_deploy.errors import DeployError

HARDWARE_DIR = Path(__file__).resolve().parents[1] / "schemas" / "hardware"
SOURCES = ("spec", "measured", "fitted", "assumed")
DEVICES = ("cpu", "accelerator")  # cpu: host dispatch and kernels in series; accelerator: kernels queue behind the host

# device field -> (what it is, must be > 0)
FIELDS: dict[str, tuple[str, bool]] = {
    "int8_tops": ("INT8 matrix peak, TOPS", False),
    "fp16_tflops": ("16-bit matrix peak, TFLOPS (the rate GEMM efficiencies are fractions of)", True),
    "cores": ("compute cores", True),
    "dram_gbs": ("DRAM bandwidth, GB/s", True),
    "memory_efficiency": ("fraction of dram_gbs a streaming kernel reaches", True),
    "cache_mib": ("last-level cache / on-chip scratchpad, MiB (fused intermediates, weights that stay on chip)", False),
    "cache_gbs": ("bandwidth of data that fits cache_mib, GB/s (0 = as DRAM)", False),
}
# stack field -> (what it is, must be > 0); stacks.py says which fields each stack kind needs
STACK_FIELDS: dict[str, tuple[str, bool]] = {
    "gemm_efficiency_max": ("GEMM fraction of the matrix peak at large sizes", True),
    "gemm_rows_half": ("GEMM rows (tokens) at which efficiency is half its max; 0 = flat", False),
    "gemm_weight_half": ("GEMM weight elements (K*N) at which efficiency is half; 0 = flat", False),
    "gemm_overlap_loss": ("fraction of the shorter of compute / weight streaming a GEMM does not hide", False),
    "conv_efficiency": ("conv (patch embedding) efficiency relative to a GEMM of the same M, K, N", True),
    "attention_efficiency": ("fused attention (SDPA) fraction of the matrix peak at large Sq", True),
    "attention_rows_half": ("attention query rows at which its efficiency is half; 0 = flat", False),
    "attention_hd_half": ("attention head dim at which its efficiency is half; 0 = flat", False),
    "w8a16_efficiency_max": ("W8A16 GEMM (int8 weights, 16-bit activations) fraction of the matrix peak at large sizes", True),
    "w8a16_rows_half": ("W8A16 GEMM rows at which its efficiency is half; 0 = flat", False),
    "w8a16_weight_half": ("W8A16 GEMM weight elements at which its efficiency is half; 0 = flat", False),
    "dequant_gelems": ("int8 -> 16-bit weight dequantization inside the GEMM, G elements/s per row tile; 0 = inside the w8a16 curve", False),
    "dequant_rows": ("rows per tile of the fused W8A16 kernel (weights are dequantized once per tile)", True),
    "simple_gelems": ("simple elementwise kernels (add, mul, where, compare), G elements/s", True),
    "transcendental_gelems": ("transcendental kernels (exp, silu, gelu, rsqrt, pow), G elements/s", True),
    "copy_gelems": ("copies and casts (to, cat, contiguous), G elements/s", True),
    "norm_gelems": ("fused norm kernels (layer_norm), G elements/s", True),
    "op_us": ("host dispatch per torch call (eager): Python + dispatcher, us", False),
    "queue_depth": ("kernels the host may issue ahead of the device before a launch blocks (eager on an accelerator)", True),
    "launch_us": ("per-kernel launch/scheduling overhead, us", False),
    "host_ms": ("per inference: input upload, sync, result download, ms", False),
    "step_us": ("per denoising step: loop sync, us", False),
}
_CURVES = ("gemm_efficiency_max", "gemm_rows_half", "gemm_weight_half", "gemm_overlap_loss", "attention_efficiency",
           "attention_rows_half", "attention_hd_half", "w8a16_efficiency_max", "w8a16_rows_half", "w8a16_weight_half",
           "dequant_gelems", "dequant_rows")
_OVERHEADS = ("launch_us", "host_ms", "step_us")
# stack -> the numbers a profile gives it (stacks.py holds what each stack does with them)
STACK_KINDS: dict[str, tuple[str, ...]] = {
    "eager": _CURVES + ("conv_efficiency", "simple_gelems", "transcendental_gelems", "copy_gelems", "norm_gelems", "op_us", "queue_depth") + _OVERHEADS,
    "compiled": _CURVES + _OVERHEADS,
    "vendor": _CURVES + _OVERHEADS,
}


@dataclass(frozen=True)
class Number:
    value: float
    source: str
    note: str = ""
    command: str = ""
    fitted_to: tuple[str, ...] = ()

    def to_dict(self) -> dict:
        d = {"value": self.value, "source": self.source}
        d.update({k: v for k, v in (("note", self.note), ("command", self.command)) if v})
        if self.fitted_to:
            d["fitted_to"] = list(self.fitted_to)
        return d


@dataclass(frozen=True)
class Stack:
    name: str
    numbers: dict[str, Number]

    def __getattr__(self, item: str) -> float:
        nums = object.__getattribute__(self, "numbers")
        if item in nums:
            return nums[item].value
        raise AttributeError(f"stack {object.__getattribute__(self, 'name')!r} has no {item!r}")

    def has(self, item: str) -> bool:
        return item in self.numbers


@dataclass(frozen=True)
class Hardware:
    name: str
    description: str
    path: str
    device: str
    dtype: str
    numbers: dict[str, Number]
    stacks: dict[str, Stack] = field(default_factory=dict)
    default_stack: str = ""
    info: dict = field(default_factory=dict)

    def __getattr__(self, item: str) -> float:
        nums = object.__getattribute__(self, "numbers")
        if item in nums:
            return nums[item].value
        raise AttributeError(item)

    @property
    def values(self) -> dict[str, float]:
        return {k: n.value for k, n in self.numbers.items()}

    def source(self, field_: str) -> str:
        return self.numbers[field_].source

    def stack(self, name: str | None = None) -> Stack:
        name = name or self.default_stack
        if name not in self.stacks:
            raise DeployError(f"hardware {self.name!r} has no numbers for stack {name!r} (has: {', '.join(self.stacks)})")
        return self.stacks[name]

    def replace(self, stack: str | None = None, **values: float) -> Hardware:
        """A copy with some numbers changed (sensitivity studies: `hw.replace(dram_gbs=100)`, `hw.replace("vendor", launch_us=2)`)."""
        if stack is None:
            unknown = set(values) - set(FIELDS)
            if unknown:
                raise DeployError(f"hardware {self.name!r}: unknown fields {sorted(unknown)} (known: {', '.join(FIELDS)})")
            nums = {**self.numbers, **{k: Number(float(v), "assumed", "changed by replace()") for k, v in values.items()}}
            return Hardware(self.name, self.description, self.path, self.device, self.dtype, nums, self.stacks, self.default_stack, self.info)
        st = self.stack(stack)
        unknown = set(values) - set(STACK_FIELDS)
        if unknown:
            raise DeployError(f"stack {stack!r}: unknown fields {sorted(unknown)} (known: {', '.join(STACK_FIELDS)})")
        new = Stack(stack, {**st.numbers, **{k: Number(float(v), "assumed", "changed by replace()") for k, v in values.items()}})
        return Hardware(self.name, self.description, self.path, self.device, self.dtype, self.numbers,
                        {**self.stacks, stack: new}, self.default_stack, self.info)

    def assumed(self, stack: str | None = None) -> list[str]:
        """Every number labelled `assumed` that a prediction on `stack` rests on."""
        out = [k for k, n in self.numbers.items() if n.source == "assumed"]
        return out + [f"stacks.{self.stack(stack).name}.{k}" for k, n in self.stack(stack).numbers.items() if n.source == "assumed"]

    def to_dict(self) -> dict:
        return {"name": self.name, "description": self.description, "device": self.device, "dtype": self.dtype,
                "default_stack": self.default_stack, **({"info": self.info} if self.info else {}),
                **{k: n.to_dict() for k, n in self.numbers.items()},
                "stacks": {s: {k: n.to_dict() for k, n in st.numbers.items()} for s, st in self.stacks.items()}}


def user_dir() -> Path:
    """Where calibrated profiles go (`local.yaml`): $RHINOVLA_HARDWARE_DIR, else ~/.cache/rhinovla/hardware."""
    return Path(os.environ.get("RHINOVLA_HARDWARE_DIR") or Path.home() / ".cache" / "rhinovla" / "hardware")


def known_hardware() -> dict[str, Path]:
    out = {p.stem: p for p in sorted(HARDWARE_DIR.glob("*.yaml"))}
    if user_dir().is_dir():
        out.update({p.stem: p for p in sorted(user_dir().glob("*.yaml")) if p.stem not in out})
    return out


def _number(where: str, entry: object, what: str, positive: bool, problems: list[str]) -> Number | None:
    if not isinstance(entry, dict) or "value" not in entry:
        problems.append(f"{where}: expected {{value: NUMBER, source: {'|'.join(SOURCES)}}}, got {entry!r}")
        return None
    v, src = entry["value"], entry.get("source")
    bad = len(problems)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        problems.append(f"{where}: value {v!r} is not a finite number")
    elif v < 0 or (positive and v == 0):
        problems.append(f"{where}: value {v!r} must be {'> 0' if positive else '>= 0'} ({what})")
    if src not in SOURCES:
        problems.append(f"{where}: source {src!r} is not one of {', '.join(SOURCES)}")
    elif src == "measured" and not entry.get("command"):
        problems.append(f"{where}: source measured needs `command:` (how the microbenchmark is re-run)")
    elif src == "fitted" and not entry.get("fitted_to"):
        problems.append(f"{where}: source fitted needs `fitted_to:` (the figures it was fitted to)")
    elif src == "assumed" and not entry.get("note"):
        problems.append(f"{where}: source assumed needs a `note:` saying why this guess")
    unknown = sorted(set(entry) - {"value", "source", "note", "command", "fitted_to"})
    if unknown:
        problems.append(f"{where}: unknown keys {unknown}")
    if len(problems) > bad:
        return None
    return Number(float(v), src, str(entry.get("note", "")), str(entry.get("command", "")), tuple(map(str, entry.get("fitted_to") or ())))


def parse_hardware(raw: object, path: str) -> Hardware:
    problems: list[str] = []
    if not isinstance(raw, dict):
        raise DeployError(f"{path}: expected a mapping of fields, got {type(raw).__name__}")
    nums: dict[str, Number] = {}
    for f, (what, positive) in FIELDS.items():
        if f not in raw:
            problems.append(f"{f}: missing ({what})")
        elif (n := _number(f, raw[f], what, positive, problems)) is not None:
            nums[f] = n
    device, dtype = raw.get("device"), raw.get("dtype")
    if device not in DEVICES:
        problems.append(f"device: {device!r} is not one of {', '.join(DEVICES)}")
    if dtype not in ("float32", "float16", "bfloat16"):
        problems.append(f"dtype: {dtype!r} is not one of float32, float16, bfloat16 (the deployment dtype the graph is traced in)")
    stacks: dict[str, Stack] = {}
    raw_stacks = raw.get("stacks")
    if not isinstance(raw_stacks, dict) or not raw_stacks:
        problems.append(f"stacks: expected a mapping of software stacks ({', '.join(STACK_KINDS)}) to their numbers, got {raw_stacks!r}")
        raw_stacks = {}
    for s, body in raw_stacks.items():
        if s not in STACK_KINDS:
            problems.append(f"stacks.{s}: unknown stack (known: {', '.join(STACK_KINDS)})")
            continue
        if not isinstance(body, dict):
            problems.append(f"stacks.{s}: expected a mapping of numbers, got {body!r}")
            continue
        need = STACK_KINDS[s]
        snums = {}
        for f in need:
            what, positive = STACK_FIELDS[f]
            if f not in body:
                problems.append(f"stacks.{s}.{f}: missing ({what})")
            elif (n := _number(f"stacks.{s}.{f}", body[f], what, positive, problems)) is not None:
                snums[f] = n
        extra = sorted(set(body) - set(need))
        if extra:
            problems.append(f"stacks.{s}: unknown fields {extra} (stack {s} takes: {', '.join(need)})")
        stacks[s] = Stack(s, snums)
    default = raw.get("default_stack", next(iter(raw_stacks), ""))
    if raw_stacks and default not in raw_stacks:
        problems.append(f"default_stack: {default!r} is not one of the file's stacks ({', '.join(raw_stacks)})")
    unknown = sorted(set(raw) - set(FIELDS) - {"name", "description", "device", "dtype", "stacks", "default_stack", "info"})
    if unknown:
        problems.append(f"unknown fields {unknown} (known: {', '.join(FIELDS)}, device, dtype, stacks, default_stack, info)")
    if problems:
        raise DeployError(f"{len(problems)} problem(s) in hardware spec {path}:\n" + "\n".join(f"  {path}: {p}" for p in problems))
    return Hardware(str(raw.get("name", Path(path).stem)), str(raw.get("description", "")), path, device, dtype, nums, stacks,
                    default, dict(raw.get("info") or {}))


def load_hardware(name_or_path: str | Path) -> Hardware:
    """A known name (`r1`, `orin`, ... = schemas/hardware/*.yaml; `local` = the calibrated profile) or a path to a YAML file."""
    known = known_hardware()
    s = str(name_or_path)
    if s in known:
        path = known[s]
    elif s.endswith((".yaml", ".yml")) or Path(s).is_file():
        path = Path(s)
        if not path.is_file():
            raise DeployError(f"hardware spec {s}: no such file (known hardware: {', '.join(known)})")
    elif s == "local":
        raise DeployError(f"no local profile in {user_dir()}: run `rhinovla-deploy calibrate --hardware local` first")
    else:
        raise DeployError(f"unknown hardware {s!r}; known hardware: {', '.join(known)} (or a path to a .yaml spec)")
    try:
        raw = load_yaml(path)  # strict and bounded: duplicate keys and alias bombs are refused
    except SchemaError as err:
        raise DeployError(f"hardware spec {path}: {'; '.join(err.problems)}") from err
    return parse_hardware(raw, str(path))


def write_hardware(hw_doc: dict, path: str | Path) -> Path:
    """Validate a profile document and write it (temporary name, then rename)."""
    path = Path(path)
    parse_hardware(hw_doc, str(path))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(yaml.safe_dump(hw_doc, sort_keys=False, width=120), encoding="utf-8")
    tmp.replace(path)
    return path
