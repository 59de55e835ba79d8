"""Every norm of the model normalizes 16-bit activations of any magnitude (issue 30, item 1).

In fp16, x.pow(2) overflows for |x| > 256, so a norm that takes its statistics in the input dtype
returns 0 (rsqrt(inf)); the fix is fp32 statistics, cast back. The class: every norm module of a
tiny RhinoVLA (the expert's AdaRMS and Q/K RMSNorm, Qwen3-VL's text and vision norms), at fp16 and
bf16, on generated activations from 1e-3 to 1e4 (fp16's largest finite value is 65504), against the
same module in float64.
"""

from __future__ import annotations

import copy

import pytest
import torch
from torch import nn

from rhinovla_model.expert import AdaRMS, RMSNorm, rms_norm

MAGNITUDES = (1e-3, 1.0, 300.0, 1e4)
TOL = {torch.float16: 4e-3, torch.bfloat16: 3e-2}  # relative to max |y|: a few ulps of the 16-bit result


def test_the_issue_example_no_longer_collapses():
    x = torch.full((1, 1, 1024), 300.0).half()
    n = RMSNorm(1024, 1e-6).half()
    assert torch.allclose(n(x).float(), torch.ones(1, 1, 1024))  # was 0: 300^2 = 9e4 > fp16 max
    assert rms_norm(x, 1e-6).dtype == torch.float32


def _norm_modules(model: nn.Module) -> dict[str, nn.Module]:
    """One module per norm class of the model (the first of each type), AdaRMS included."""
    out = {}
    for name, m in model.named_modules():
        kind = type(m).__name__
        if (isinstance(m, (AdaRMS, nn.LayerNorm)) or "Norm" in kind) and kind not in out:
            out[kind] = (name, m)
    return out


def _run(mod: nn.Module, x: torch.Tensor, c: torch.Tensor | None):
    y = mod(x, c) if isinstance(mod, AdaRMS) else mod(x)
    return y[0] if isinstance(y, tuple) else y


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16], ids=["fp16", "bf16"])
def test_every_norm_of_the_model_is_exact_in_16_bits(tiny_model, dtype):
    mods = _norm_modules(tiny_model)
    # the class: the expert's AdaRMS and Q/K RMSNorm, and the VLM's own norms
    assert {"AdaRMS", "RMSNorm", "Qwen3VLTextRMSNorm", "LayerNorm"} <= set(mods), sorted(mods)
    g = torch.Generator().manual_seed(0)
    bad = []
    for kind, (name, mod) in mods.items():
        ref = copy.deepcopy(mod).double()
        low = copy.deepcopy(mod).to(dtype)
        with torch.no_grad():
            for p in list(ref.parameters()):  # non-trivial gains / modulation (AdaRMS starts at weight 0)
                p.copy_(1 + 0.1 * torch.randn(p.shape, generator=g, dtype=torch.float64))
            for p_low, p_ref in zip(low.parameters(), ref.parameters(), strict=True):
                p_low.copy_(p_ref.to(dtype))
                p_ref.copy_(p_low.double())  # the reference uses exactly the 16-bit weights
        d = mod.mod.in_features if isinstance(mod, AdaRMS) else mod.weight.shape[-1]  # width D
        for scale in MAGNITUDES:
            x = (torch.randn(2, 5, d, generator=g, dtype=torch.float64) * scale).to(dtype)  # (B, T, D) 16-bit
            c = torch.randn(2, d, generator=g, dtype=torch.float64) * 0.1 if isinstance(mod, AdaRMS) else None
            with torch.no_grad():
                y = _run(low, x, None if c is None else c.to(dtype))
                want = _run(ref, x.double(), c)
            assert y.dtype == dtype, (kind, y.dtype)
            err = float((y.double() - want).abs().max() / want.abs().max())
            if not torch.isfinite(y).all() or err > TOL[dtype]:
                bad.append(f"{kind} ({name}) at |x| ~ {scale:g}: relative error {err:.3g}")
    assert not bad, "\n".join(bad)
