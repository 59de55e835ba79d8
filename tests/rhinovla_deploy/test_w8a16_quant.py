"""W8A16: error bounds of the per-channel quantizer, fused == reference, quantize_ on a tiny RhinoVLA."""

from __future__ import annotations

import json

import pytest
import torch
from torch import nn

from rhinovla_deploy.errors import DeployError
from rhinovla_deploy.quant import HAS_INT8PACK_MM, W8A16Config, W8A16Linear, quantize_, quantize_per_channel, weight_bytes
from rhinovla_model.w8a16 import KERNELS, choose_kernel


def test_per_channel_error_is_at_most_half_a_step():
    torch.manual_seed(0)
    w = torch.randn(96, 80) * torch.logspace(-3, 1, 96)[:, None]  # rows of very different scales
    q, s = quantize_per_channel(w)
    assert q.dtype == torch.int8 and s.shape == (96,)
    assert int(q.abs().max()) <= 127
    err = (q.float() * s[:, None] - w).abs()
    assert bool((err <= s[:, None] / 2 + 1e-7).all()), "per-element error exceeds scale / 2"


def test_zero_rows_are_exact():
    w = torch.zeros(4, 32)
    w[1] = 1.0
    q, s = quantize_per_channel(w)
    assert torch.equal(q.float() * s[:, None], w)


@pytest.mark.skipif(not HAS_INT8PACK_MM, reason="this torch has no _weight_int8pack_mm")
@pytest.mark.parametrize("k,n,m", [(64, 48, 1), (72, 64, 31), (1024, 3072, 31), (40, 24, 5), (256, 512, 300), (200, 4100, 33)])
@pytest.mark.parametrize("kernel", ["gemv", "gemv_fp32", "tiles"])
def test_every_kernel_matches_the_reference(k, n, m, kernel):
    """The CPU gemv (bf16), the CUDA gemv's form (fp32 activations; run here on CPU) and the tiles kernel
    (several tiles when K*N > tile_elems) give the reference's output, within bf16 rounding."""
    torch.manual_seed(1)
    lin = nn.Linear(k, n)
    cfg = W8A16Config(tile_elems=64 * 1024)  # small tiles: (256, 512) and (200, 4100) split into several
    layer = W8A16Linear.from_linear(lin, cfg)
    ref = W8A16Linear.from_linear(lin, W8A16Config(reference=True))
    x = torch.randn(2, m, k)
    y, yr = KERNELS[kernel](layer, x), ref(x)
    assert y.shape == (2, m, n) and y.dtype == x.dtype
    tol = 2e-2 * yr.abs().max().item() + 1e-3  # bf16 accumulation/rounding differences only
    assert (y - yr).abs().max().item() <= tol, kernel
    y32 = lin(x)  # and close to the float layer (quantization error)
    assert ((y - y32).abs().mean() / y32.abs().mean()).item() < 0.02


def test_the_kernel_is_chosen_by_shape_and_device():
    cfg = W8A16Config()
    big, small = (2048, 6144), (64, 128)
    pick = lambda dev, m, kn: choose_kernel(dev, m, *kn, cfg)
    gemv = "gemv" if HAS_INT8PACK_MM else "tiles"
    assert [pick("cpu", m, big) for m in (1, 8, 31, 32, 33, 230, 768)] == [gemv] * 4 + ["tiles"] * 3
    assert [pick("cuda", m, big) for m in (1, 32, 33)] == ["gemv_fp32" if HAS_INT8PACK_MM else "tiles"] * 2 + ["tiles"]
    assert [pick("cpu", m, small) for m in (1, 31, 768)] == ["tiles"] * 3  # dispatch-bound: fewest calls
    assert pick("mps", 1, big) == "tiles" and choose_kernel("cpu", 1, *big, W8A16Config(reference=True)) == "reference"
    layer = W8A16Linear.from_linear(nn.Linear(*big), cfg)
    assert layer.kernel_for(31) == gemv and layer.kernel_for(230) == "tiles" and layer.fused == HAS_INT8PACK_MM


def test_no_call_materialises_a_whole_float_weight(monkeypatch):
    """Each forward dequantizes at most one tile (tile_elems elements) of float weight, whatever M."""
    lin = nn.Linear(512, 1024, bias=False)
    layer = W8A16Linear.from_linear(lin, W8A16Config(tile_elems=1 << 16))
    seen = []
    real = torch.nn.functional.linear
    monkeypatch.setattr(torch.nn.functional, "linear", lambda x, w, b=None: seen.append(w.numel()) or real(x, w, b))
    monkeypatch.setattr(W8A16Linear, "dequantize", lambda self: pytest.fail("the whole weight was dequantized"))
    for m in (1, 64, 500):
        layer(torch.randn(m, 512))
    assert seen and max(seen) <= 1 << 16 and sum(seen) == 2 * 512 * 1024  # two calls took the tiles (M = 64, 500)


def test_artifact_config_round_trips_and_old_artifacts_take_the_defaults():
    from pathlib import Path

    from rhinovla_model.artifact import w8a16_config
    from rhinovla_model.errors import ArtifactError

    cfg = W8A16Config(gemv_max_rows=8, tile_elems=4096)
    assert w8a16_config({"w8a16": cfg.to_dict()}, Path("c.json")) == cfg
    assert w8a16_config({"w8a16": {"act_dtype": "bfloat16", "reference": False}}, Path("c.json")) == W8A16Config()
    with pytest.raises(ArtifactError, match=r"c\.json: w8a16 has unknown keys \['rows'\]"):
        w8a16_config({"w8a16": {"rows": 3}}, Path("c.json"))


def test_quantize_replaces_only_filtered_linears_and_halves_bytes():
    model = nn.Sequential(nn.Linear(64, 128), nn.ReLU(), nn.Sequential(nn.Linear(128, 64), nn.Linear(64, 16)))
    before = weight_bytes(model)["total"]
    quantize_(model, W8A16Config(), filter_fn=lambda name, m: name != "2.1")
    kinds = [type(m).__name__ for m in model.modules() if isinstance(m, (nn.Linear, W8A16Linear))]
    assert kinds == ["W8A16Linear", "W8A16Linear", "Linear"]
    after = weight_bytes(model)
    assert after["fp16_linear_bytes"] == 64 * 16 * 2
    assert after["total"] < 0.6 * before
    assert model(torch.randn(3, 64)).shape == (3, 16)


def test_unregistered_config_is_refused():
    class Other:
        pass

    with pytest.raises(DeployError, match="no quantization handler for Other; registered: W8A16Config"):
        quantize_(nn.Linear(4, 4), Other())


def test_quantize_tiny_rhinovla_end_to_end(tmp_path):
    from rhinovla_deploy.deploy import quantize_model
    from rhinovla_model.config import get_preset
    from rhinovla_model.model import RhinoVLA

    torch.manual_seed(0)
    model = RhinoVLA(get_preset("tiny"), (0, 1))
    with torch.no_grad():  # non-trivial adapters, so the merge matters
        for n, p in model.named_parameters():
            if "lora_B" in n:
                p.normal_(0, 0.02)
    out = tmp_path / "deploy"
    q, rep = quantize_model(model, 1, out, repeats=1)
    assert {p.name for p in out.iterdir()} == {"model.safetensors", "quant_report.json", "config.json"}
    saved = json.loads((out / "quant_report.json").read_text())
    assert saved["action_error"]["mae"] == rep["action_error"]["mae"]
    assert rep["quantization"]["quantized_linears"] > 20
    assert rep["weight_bytes"]["after"] < 0.55 * rep["weight_bytes"]["before"]
    assert rep["weight_bytes"]["left_fp16"] == 0  # every Linear in scope is quantized
    ae = rep["action_error"]
    assert ae["mae"] < 0.02 and ae["max"] < 0.1, ae  # normalized actions ~ N(0, 1)
    assert set(ae["per_group"]) >= {"arm_0", "grippers"}
    assert not any("lora_" in n and p.numel() for n, p in q.named_parameters())  # adapters merged away
    with pytest.raises(DeployError, match="exists; refusing to write over it"):
        quantize_model(model, 1, out, repeats=1)
    with pytest.raises(DeployError, match=r"--instance 7: no adapter for it in this model \(instances: \[0, 1\]\)"):
        quantize_model(model, 7, None)


def _tiny_run(tmp_path):
    """A run dir in rhinovla_model's checkpoint format, holding a tiny random model (no training needed)."""
    from rhinovla_model import checkpoint as ck
    from rhinovla_model.config import get_preset
    from rhinovla_model.model import RhinoVLA

    torch.manual_seed(0)
    cfg = get_preset("tiny")
    model = RhinoVLA(cfg, (0, 3))
    params = model.trainable_parameters()
    opt = torch.optim.AdamW(list(params.values()), lr=1e-3)
    config = {"format": ck.FORMAT, "model": cfg.to_dict(), "instance_ids": [0, 3], "vlm_path": None}
    ck.save_checkpoint(tmp_path / "run", 1, model=model, optimizer=opt, opt_names=list(params), trainer_state={"step": 1},
                       config=config, norm_stats={}, vlm_from_path=False)
    return tmp_path / "run"


def test_quantize_run_dir(tmp_path):
    from rhinovla_deploy.deploy import quantize_run

    run = _tiny_run(tmp_path)
    rep = quantize_run(run, 3, tmp_path / "deploy", repeats=1)
    assert rep["instance_id"] == 3 and rep["preset"] == "tiny"
    assert rep["source"].endswith("step_000001 (raw weights)")  # a run without ema.safetensors: its raw weights
    assert (tmp_path / "deploy" / "model.safetensors").is_file()
    assert rep["action_error"]["mae"] < 0.02
    assert json.loads((tmp_path / "deploy" / "norm_stats.json").read_text()) == {}  # the run's, carried as is
    assert json.loads((tmp_path / "deploy" / "config.json").read_text())["vlm_path"] is None


def test_deploy_artifact_reloads_to_the_same_quantized_graph(tmp_path):
    from rhinovla_deploy.deploy import _sample, fixed_batch, quantize_model
    from rhinovla_model.artifact import load_deploy_model
    from rhinovla_model.config import get_preset
    from rhinovla_model.model import RhinoVLA

    torch.manual_seed(0)
    model = RhinoVLA(get_preset("tiny"), (0, 1))
    with torch.no_grad():
        for n, p in model.named_parameters():
            if "lora_B" in n:
                p.normal_(0, 0.02)
    q, _ = quantize_model(model, 1, tmp_path / "deploy", repeats=1)
    loaded, doc = load_deploy_model(tmp_path / "deploy")
    assert doc["instance_id"] == 1 and loaded.expert.merged_instance == 1
    assert sum(isinstance(m, W8A16Linear) for m in loaded.modules()) == sum(isinstance(m, W8A16Linear) for m in q.modules())
    want, got = q.state_dict(), loaded.state_dict()
    assert set(want) == set(got) and all(torch.equal(want[k], got[k]) for k in want)
    batch = fixed_batch(q, 1)
    noise = torch.randn(1, 30, 72, generator=torch.Generator().manual_seed(1))
    assert torch.equal(_sample(q, batch, 3, noise), _sample(loaded, batch, 3, noise))


def test_emulate_a_run_dir(tmp_path):
    from rhinovla_deploy.emulator import emulate

    rep = emulate(_tiny_run(tmp_path), "r1", optimizations="none")
    assert rep["settings"]["source"] == "rhinovla_model (tiny preset) traced on meta"
    assert 0 < rep["total_ms"] < emulate("rhinovla", "r1", optimizations="none")["total_ms"]


@pytest.mark.parametrize("grad", [False, True])
def test_tiles_workspace_is_shared_without_aliasing_outputs(grad):
    """Large tiles are dequantized into one reused per-thread workspace: a layer's output must not change
    when another layer (or the same one) runs next, and under autograd the backward must still be right."""
    from rhinovla_model import w8a16

    cfg = W8A16Config(tile_elems=1 << 16)
    torch.manual_seed(0)
    lins = [nn.Linear(256, 1024), nn.Linear(512, 384)]  # tiles of 256 x 256 / 128 x 512 fp32 = 256 KiB each
    layers = [W8A16Linear.from_linear(lin, cfg) for lin in lins]
    xs = [torch.randn(40, 256, requires_grad=grad), torch.randn(50, 512, requires_grad=grad)]  # M > 32: the tiles
    with torch.set_grad_enabled(grad):
        ys = [layer(x) for layer, x in zip(layers, xs)]
        again = [layer(x) for layer, x in zip(layers, xs)]
    refs = [x.detach() @ layer.dequantize().t() + layer.bias for layer, x in zip(layers, xs)]
    for y, y2, ref in zip(ys, again, refs):
        torch.testing.assert_close(y.detach(), ref, rtol=1e-5, atol=1e-4)
        torch.testing.assert_close(y.detach(), y2.detach(), rtol=0, atol=0)
    if not grad:  # the no-grad calls went through the workspace (one fp32 buffer of >= one tile)
        assert w8a16._SCRATCH.pool[(torch.device("cpu"), torch.float32)].numel() >= 1 << 16
    if grad:
        ys[0].sum().backward()
        torch.testing.assert_close(xs[0].grad, layers[0].dequantize().sum(0).expand(40, 256), rtol=1e-5, atol=1e-4)
