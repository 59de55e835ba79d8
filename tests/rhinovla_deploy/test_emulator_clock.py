"""The emulator's two clocks on fixed inputs (issue 30, item 4): hand-counted timelines.

The eager stack's cost handler is replaced by fixed (host, kernel) seconds per op, so each test is a
timeline one can count on paper: the accelerator runs each kernel once it is free and the op is issued,
the host may be at most `queue_depth` kernels ahead, each op is charged what it moved the timeline, and
the VLM op shares are those charges.
"""

from __future__ import annotations

import dataclasses

import pytest

from rhinovla_deploy import emulator
from rhinovla_deploy.graphs import Graph
from rhinovla_deploy.hardware import load_hardware
from rhinovla_deploy.stacks import STACKS, OpCost
from rhinovla_deploy.trace import Op

MS = 1e-3


def _op(name: str, stage: str, kind: str, category: str = "other") -> Op:
    return Op(name=name, stage=stage, kind=kind, category=category, flops=1.0)


def _graph(vision: list[Op], vlm: list[Op]) -> Graph:
    return Graph(model="fake", views=1, horizon=1, prompt_tokens=0, vision_batched=vision, vision_single=vision, preprocess=[],
                 vlm=vlm, expert_step=[], info={})


@pytest.fixture
def fixed_costs(monkeypatch):
    """Install a cost table {op name: (host ms, kernel ms)} as the eager stack's handler."""
    table: dict[str, tuple[float, float]] = {}

    def cost(op, hw, st, opts, ctx):
        host, kernel = table[op.name]
        return OpCost(op, kernel * MS, 0.0, 0.0, 1 if kernel > 0 else 0, host * MS)

    monkeypatch.setitem(STACKS, "eager", dataclasses.replace(STACKS["eager"], cost=cost))
    emulator._OPS_CACHE.clear()
    return table


def _hw(depth: int):
    return load_hardware("orin").replace("eager", queue_depth=depth, host_ms=0, step_us=0)


def test_vlm_shares_charge_what_each_op_moved_the_timeline(fixed_costs):
    """up_proj: host 1, kernel 10 -> the device runs to 11; a host-only op (2 ms) runs under that kernel
    and costs nothing; q_proj: host 1 (at 4, hidden), kernel 1 -> 12. Charges 11 / 0 / 1 of a 12 ms stage.
    Adding host and kernel in series (the old accounting) would give 11 / 2 / 2 of 15."""
    fixed_costs.update({"l.0.mlp.up_proj": (1, 10), "l.0.self_attn.host": (2, 0), "l.0.self_attn.q_proj": (1, 1)})
    g = _graph([], [_op("l.0.mlp.up_proj", "vlm_backbone", "gemm", "mlp"), _op("l.0.self_attn.host", "vlm_backbone", "host"),
                    _op("l.0.self_attn.q_proj", "vlm_backbone", "gemm", "attn_proj")])
    r = emulator.run(g, _hw(1024), "eager", (), steps=1)
    assert r["stages"]["vlm_backbone"]["latency_ms"] == pytest.approx(12.0)
    assert r["vlm_op_shares"] == pytest.approx({"mlp": 11 / 12, "attn_proj": 1 / 12, "other": 0.0})
    top = {o["name"]: o["latency_ms"] for o in r["ops"]}
    assert top == pytest.approx({"l.*.mlp.up_proj": 11.0, "l.*.self_attn.host": 0.0, "l.*.self_attn.q_proj": 1.0})
    assert r["total_ms"] == pytest.approx(12.0)


def test_on_a_cpu_host_and_kernel_add_up(fixed_costs):
    """device: cpu runs both on one thread: the same ops cost 11 + 2 + 2 = 15, shares in that proportion."""
    fixed_costs.update({"l.0.mlp.up_proj": (1, 10), "l.0.self_attn.host": (2, 0), "l.0.self_attn.q_proj": (1, 1)})
    g = _graph([], [_op("l.0.mlp.up_proj", "vlm_backbone", "gemm", "mlp"), _op("l.0.self_attn.host", "vlm_backbone", "host"),
                    _op("l.0.self_attn.q_proj", "vlm_backbone", "gemm", "attn_proj")])
    cpu = dataclasses.replace(_hw(1), device="cpu")
    r = emulator.run(g, cpu, "eager", (), steps=1)
    assert r["stages"]["vlm_backbone"]["latency_ms"] == pytest.approx(15.0)
    assert r["vlm_op_shares"] == pytest.approx({"mlp": 11 / 15, "attn_proj": 2 / 15, "other": 2 / 15})


@pytest.mark.parametrize("depth,vision_ms,vlm_ms", [(1024, 101.0, 0.0), (2, 101.0, 20.0), (1, 101.0, 30.0)])
def test_the_host_runs_at_most_a_queue_ahead(fixed_costs, depth, vision_ms, vlm_ms):
    """Vision: 10 kernels of host 1 / device 10 ms (the device ends at 101). VLM: 5 host-only ops of 8 ms.
    Unbounded, the host is done issuing at 10 and the 40 ms of VLM host work hide under the vision
    kernels: the VLM stage is charged 0, its host time slid into the vision stage. With a queue of Q,
    issuing kernel i waits for kernel i - Q, so the host leaves vision at 101 - 10 Q and the VLM's 40 ms
    end at 141 - 10 Q: 20 ms past the device for Q = 2, 30 ms for Q = 1."""
    fixed_costs.update({f"v.{i}.proj": (1, 10) for i in range(10)} | {f"l.{i}.host": (8, 0) for i in range(5)})
    g = _graph([_op(f"v.{i}.proj", "vision_encoder", "gemm") for i in range(10)],
               [_op(f"l.{i}.host", "vlm_backbone", "host") for i in range(5)])
    r = emulator.run(g, _hw(depth), "eager", (), steps=1)
    assert r["stages"]["vision_encoder"]["latency_ms"] == pytest.approx(vision_ms)
    assert r["stages"]["vlm_backbone"]["latency_ms"] == pytest.approx(vlm_ms)
    assert r["total_ms"] == pytest.approx(vision_ms + vlm_ms)


def test_the_real_pi05_orin_eager_shares_add_up():
    r = emulator.emulate("pi05", "orin", stack="eager", optimizations="none")
    assert sum(r["vlm_op_shares"].values()) == pytest.approx(1.0)
    assert "stacks.eager.queue_depth" in r["assumed"]
    assert sum(s["latency_ms"] for s in r["stages"].values()) == pytest.approx(r["total_ms"])
