"""W8A16 weight-only quantization: INT8 weights with one scale per output channel, 16-bit activations.

    quantize_(model, W8A16Config())                                   # every nn.Linear, in place
    quantize_(model, W8A16Config(), filter_fn=lambda name, m: name.startswith("expert."))

Registry style (as torchao's `quantize_`): the config's type selects its handler
(`@register_quantize_handler(W8A16Config)`), the handler turns one nn.Linear into its quantized
replacement; no if/else over config kinds.

The layer itself (W8A16Linear: int8 weights, fused int8 GEMM on CPU) is the model's
(`rhinovla_model.w8a16`): a policy runs a quantized artifact without this package; the tests
check fused == reference within bf16 tolerance.
"""

from __future__ import annotations

from collections.abc import Callable

from torch import nn

from rhinovla_deploy.errors import DeployError
from rhinovla_model.w8a16 import HAS_INT8PACK_MM, K_ALIGN, W8A16Config, W8A16Linear, quantize_per_channel

__all__ = ["HAS_INT8PACK_MM", "K_ALIGN", "W8A16Config", "W8A16Linear", "quantize_", "quantize_per_channel",
           "register_quantize_handler", "weight_bytes"]


_HANDLERS: dict[type, Callable[[nn.Module, object], nn.Module]] = {}


def register_quantize_handler(config_type: type):
    def deco(fn):
        _HANDLERS[config_type] = fn
        return fn

    return deco


@register_quantize_handler(W8A16Config)
def _w8a16(module: nn.Module, config: W8A16Config) -> nn.Module:
    return W8A16Linear.from_linear(module, config)


def quantize_(model: nn.Module, config, filter_fn: Callable[[str, nn.Module], bool] | None = None) -> nn.Module:
    """Replace, in place, every nn.Linear of `model` (that `filter_fn(name, module)` accepts) by the
    handler registered for type(config). Returns the model."""
    handler = _HANDLERS.get(type(config))
    if handler is None:
        raise DeployError(f"no quantization handler for {type(config).__name__}; registered: "
                          f"{', '.join(t.__name__ for t in _HANDLERS)}")
    targets = [(n, m) for n, m in model.named_modules() if isinstance(m, nn.Linear) and (filter_fn is None or filter_fn(n, m))]
    for name, mod in targets:
        parent_name, _, leaf = name.rpartition(".")
        parent = model.get_submodule(parent_name) if parent_name else model
        setattr(parent, leaf, handler(mod, config))
    return model


def weight_bytes(model: nn.Module) -> dict[str, int]:
    """Bytes of the GEMM weights: float Linear weights at 2 bytes (their 16-bit deploy size) and
    W8A16 layers at 1 byte + 2 bytes per scale. Biases and non-GEMM parameters are left out."""
    fp16, int8 = 0, 0
    for m in model.modules():
        if isinstance(m, nn.Linear):
            fp16 += m.weight.numel() * 2
        elif isinstance(m, W8A16Linear):
            int8 += m.qweight.numel() + m.scales.numel() * 2
    return {"fp16_linear_bytes": fp16, "w8a16_linear_bytes": int8, "total": fp16 + int8}
