"""Exponential moving average of the trainable weights (openpi's default decay 0.99).

    ema = EMA(params, decay=0.99)      # params: {state_dict name: trainable nn.Parameter}
    ema.update(params)                 # after every optimizer step: e = d * e + (1 - d) * p
    ema.tensors()                      # {name: fp32 tensor}: saved as ema.safetensors beside model.safetensors

The averages are fp32 copies on the parameters' device, updated under no_grad; on every rank of a
data-parallel run they are equal, since the weights are. Inference (`RhinoVLAPolicy.from_checkpoint`,
`rhinovla-deploy quantize`, `rhinovla-train eval`) loads them over the raw weights unless told otherwise.
"""

from __future__ import annotations

import torch
from torch import nn


class EMA:
    def __init__(self, params: dict[str, nn.Parameter], decay: float, state: dict[str, torch.Tensor] | None = None):
        if not 0.0 < decay < 1.0:
            raise ValueError(f"EMA decay must be in (0, 1), got {decay}")
        self.decay = float(decay)
        self.shadow = {n: (state[n] if state is not None else p.detach()).float().clone().to(p.device) for n, p in params.items()}

    @torch.no_grad()
    def update(self, params: dict[str, nn.Parameter]) -> None:
        for n, p in params.items():
            self.shadow[n].lerp_(p.detach().float(), 1.0 - self.decay)  # e + (1 - d) (p - e) = d e + (1 - d) p

    def tensors(self) -> dict[str, torch.Tensor]:
        return self.shadow
