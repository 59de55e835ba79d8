"""Hardware YAML validation and the emulator's bad-input errors."""

from __future__ import annotations

import pytest
import yaml

from rhinovla_deploy.emulator import emulate, parse_optimizations
from rhinovla_deploy.errors import DeployError
from rhinovla_deploy.hardware import FIELDS, HARDWARE_DIR, known_hardware, load_hardware


def test_shipped_specs_load_and_label_every_number():
    assert {"r1", "orin"} <= set(known_hardware())
    for name in known_hardware():
        hw = load_hardware(name)
        assert set(hw.values) == set(FIELDS)
        assert set(hw.sources.values()) <= {"vendor", "assumption"}
    r1 = load_hardware("r1")
    assert (r1.int8_tops, r1.cores, r1.dram_gbs) == (500, 8, 200)
    assert r1.source("int8_tops") == "vendor"
    orin = load_hardware("orin")
    assert orin.fp16_tflops * orin.gemm_efficiency_max == pytest.approx(17.2)


def _write(tmp_path, doc):
    p = tmp_path / "board.yaml"
    p.write_text(yaml.safe_dump(doc))
    return p


def test_missing_and_negative_fields_are_all_named(tmp_path):
    doc = yaml.safe_load((HARDWARE_DIR / "r1.yaml").read_text())
    del doc["dram_gbs"]
    doc["launch_us"]["value"] = -1
    doc["cores"]["source"] = "rumour"
    with pytest.raises(DeployError) as err:
        load_hardware(_write(tmp_path, doc))
    msg = str(err.value)
    assert "3 problem(s)" in msg
    assert "dram_gbs: missing (DRAM bandwidth, GB/s)" in msg
    assert "launch_us: value -1 must be >= 0" in msg
    assert "cores: source 'rumour' is not one of vendor, assumption" in msg


def test_custom_file_runs(tmp_path):
    doc = yaml.safe_load((HARDWARE_DIR / "r1.yaml").read_text())
    doc["dram_gbs"]["value"] = 100
    r = emulate("rhinovla", _write(tmp_path, doc))
    assert r["total_ms"] > emulate("rhinovla", "r1")["total_ms"]


def test_unknown_names_list_the_known_ones(tmp_path):
    with pytest.raises(DeployError, match=r"unknown hardware 'tpu9'; known hardware: .*orin.*r1"):
        load_hardware("tpu9")
    with pytest.raises(DeployError, match=r"no such file"):
        load_hardware(tmp_path / "nope.yaml")
    with pytest.raises(DeployError, match=r"unknown model 'gpt5'; known models: rhinovla, pi05"):
        emulate("gpt5", "r1")
    with pytest.raises(DeployError, match=r"unknown optimization\(s\) \['fp4'\]; known: compile, w8a16, parallel_encoding"):
        parse_optimizations("compile,fp4")
    with pytest.raises(DeployError, match=r"steps = 0"):
        emulate("rhinovla", "r1", steps=0)
    with pytest.raises(DeployError, match=r"views = 0"):
        emulate("rhinovla", "r1", views=0)


def test_optimization_lists():
    assert parse_optimizations("all") == ("compile", "w8a16", "parallel_encoding")
    assert parse_optimizations("none") == ()
    assert parse_optimizations("parallel_encoding, compile") == ("compile", "parallel_encoding")
