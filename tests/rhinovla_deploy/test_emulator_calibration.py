"""RhinoVLA on R1 vs the paper (SPEC section 7), the report's JSON contract, the graph is traced not typed."""

from __future__ import annotations

import pytest

from rhinovla_deploy.calibrate import PAPER_R1, PAPER_R1_BASELINE_HZ, PAPER_R1_SEQUENTIAL_VISION_MS
from rhinovla_deploy.emulator import emulate

TOL = 0.10


@pytest.fixture(scope="module")
def r1():
    return emulate("rhinovla", "r1", ladder=True)


@pytest.mark.parametrize("stage", ["vision_encoder", "vlm_backbone", "action_expert", "others"])
def test_stage_within_10_percent_of_paper(r1, stage):
    got, want = r1["stages"][stage]["latency_ms"], PAPER_R1[stage]
    assert abs(got / want - 1) <= TOL, f"{stage}: emulator {got:.2f} ms vs paper {want:.2f} ms"


def test_total_and_hz(r1):
    assert abs(r1["total_ms"] / PAPER_R1["total"] - 1) <= TOL
    assert abs(r1["hz"] / 11.69 - 1) <= TOL
    assert r1["hz"] == pytest.approx(1000 / r1["total_ms"])
    assert sum(s["latency_ms"] for s in r1["stages"].values()) == pytest.approx(r1["total_ms"])


def test_ladder_baseline_and_order(r1):
    names = [s["name"] for s in r1["ladder"]]
    assert names == ["baseline", "compilation", "mixed_precision", "parallel_encoding"]
    hz = [s["hz"] for s in r1["ladder"]]
    assert abs(hz[0] / PAPER_R1_BASELINE_HZ - 1) <= TOL, f"baseline {hz[0]:.2f} Hz vs paper {PAPER_R1_BASELINE_HZ}"
    assert hz == sorted(hz), f"every optimization should help on R1: {hz}"
    assert hz[-1] == pytest.approx(r1["hz"])


def test_sequential_vs_batched_encoding():
    seq = emulate("rhinovla", "r1", optimizations="compile,w8a16")["stages"]["vision_encoder"]["latency_ms"]
    bat = emulate("rhinovla", "r1")["stages"]["vision_encoder"]["latency_ms"]
    assert abs(seq / PAPER_R1_SEQUENTIAL_VISION_MS - 1) <= TOL, seq
    assert abs(bat / PAPER_R1["vision_encoder"] - 1) <= TOL, bat


def test_json_contract(r1):
    assert {"hardware", "model", "stages", "total_ms", "hz", "ladder", "vlm_op_shares", "ops"} <= set(r1)
    assert r1["hardware"] == "r1" and r1["model"] == "rhinovla"
    assert set(r1["stages"]) == {"vision_encoder", "vlm_backbone", "action_expert", "others"}
    assert all("latency_ms" in v for v in r1["stages"].values())
    assert all({"name", "hz"} <= set(s) for s in r1["ladder"])
    assert set(r1["vlm_op_shares"]) == {"mlp", "attn_proj", "other"}
    assert sum(r1["vlm_op_shares"].values()) == pytest.approx(1.0)
    assert r1["ops"] and {"name", "stage", "kind", "latency_ms"} <= set(r1["ops"][0])
    assert set(r1["required_tflops"]) == {"5", "10", "20"}


def test_mlp_dominates_vlm(r1):
    """SPEC section 7: the MLP projections dominate VLM latency."""
    sh = r1["vlm_op_shares"]
    assert sh["mlp"] > sh["attn_proj"] > sh["other"]


def test_graph_comes_from_the_model_code():
    """Sizes are read off the traced modules: the full preset's parameter counts and token counts."""
    from rhinovla_deploy.graphs import build_graph

    g = build_graph("rhinovla")
    text_w = sum(o.weight_elems for o in g.vlm if o.kind == "gemm")
    assert 1.35e9 < text_w < 1.45e9  # 28 x (q 2048x2048, k/v 2048x1024, o, 3 x 2048x6144)
    expert_w = sum(o.weight_elems for o in g.expert_step if o.kind == "gemm")
    assert 0.38e9 < expert_w < 0.42e9  # "0.40B" (SPEC section 6)
    up = [o for o in g.vlm if o.name.endswith("layers.0.mlp.up_proj")][0]
    assert (up.m, up.k, up.n) == (3 * 66 + 32, 2048, 6144)
    att = [o for o in g.expert_step if o.kind == "attention"][0]
    assert (att.m, att.s_k, att.heads) == (31, 3 * 66 + 32 + 31, 16)  # suffix attends to prefix + itself
    # vision attention is per image (block diagonal), 256 patches each
    va = [o for o in g.vision(True) if o.kind == "attention"]
    assert len(va) == 24 * 3 and {(o.m, o.s_k) for o in va} == {(256, 256)}
