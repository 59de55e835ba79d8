"""Per-slot normalization of 72-D state/action from masked statistics, and its inverse.

    norm = Normalizer.from_stats(sidecar["norm_stats"]["0"], mode="quantile")
    z = norm.normalize("action", action, action_mask)     # (..., 72)
    x = norm.unnormalize("action", z, action_mask)

Both are affine per slot, x_n = (x - center) / scale:
- `quantile`: center = (q99 + q01) / 2, scale = (q99 - q01) / 2, so [q01, q99] maps onto [-1, 1]
  (no clipping: values outside the 1-99 % range land outside [-1, 1]).
- `zscore`:   center = mean, scale = std.
A scale under `min_scale` (0.01 by default: a slot that barely moves) is replaced by 1.0, the
rule of the RhinoVLA reference trainer, so a constant slot never explodes.
Masked slots are exactly 0.0 after normalize AND after unnormalize (np.where, not a multiply,
so neither inf nor -0.0 leaks through). A slot active in the mask but without statistics is an
error: the statistics are stale or from another robot. Works on numpy arrays and torch tensors.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from rhinovla_data.contract.norm_stats import KINDS, StatsError, check_stats

Mode = Literal["quantile", "zscore"]
MODES = ("quantile", "zscore")
MIN_SCALE = 0.01


def affine_params(block: dict[str, list[Any]], mode: Mode, min_scale: float = MIN_SCALE) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(center, scale, has_stats) (D,) float64 from one stats block ({stat: [D]}); scale floored to 1.0."""
    if mode not in MODES:
        raise ValueError(f"unknown normalization mode {mode!r}; known: {', '.join(MODES)}")
    keys = ("q01", "q99") if mode == "quantile" else ("mean", "std")
    a = np.array([np.nan if x is None else x for x in block[keys[0]]], dtype=np.float64)
    b = np.array([np.nan if x is None else x for x in block[keys[1]]], dtype=np.float64)
    has = np.isfinite(a) & np.isfinite(b)
    if mode == "quantile":
        center, scale = (a + b) / 2, (b - a) / 2
    else:
        center, scale = a, b
    center = np.where(has, center, 0.0)
    scale = np.where(has & (scale >= min_scale), scale, 1.0)
    return center, scale, has


@dataclass(frozen=True)
class Normalizer:
    mode: Mode
    center: dict[str, np.ndarray]  # kind -> (72,) float64
    scale: dict[str, np.ndarray]
    has_stats: dict[str, np.ndarray]

    @classmethod
    def from_stats(cls, stats: dict[str, Any], mode: Mode = "quantile", *, min_scale: float = MIN_SCALE, where: str = "norm_stats") -> Normalizer:
        check_stats(stats, where)
        c, s, h = {}, {}, {}
        for kind in KINDS:
            c[kind], s[kind], h[kind] = affine_params(stats[kind], mode, min_scale)
        return cls(mode, c, s, h)

    def _check(self, kind: str, mask) -> None:
        m = np.asarray(mask.detach().cpu() if hasattr(mask, "detach") else mask, dtype=bool)
        bad = m & ~self.has_stats[kind]
        if bad.any():
            slots = sorted({int(i) for i in np.nonzero(bad)[-1]})
            raise StatsError(
                f"{kind}: slots {slots} are active in the mask but have no statistics "
                "(rule: stats must cover every active slot; recompute them with rhinovla-stats)"
            )

    def _params(self, kind: str, like):
        c, s = self.center[kind], self.scale[kind]
        if hasattr(like, "detach"):  # torch tensor
            import torch

            return torch.as_tensor(c, dtype=like.dtype, device=like.device), torch.as_tensor(s, dtype=like.dtype, device=like.device)
        dtype = like.dtype if np.issubdtype(np.asarray(like).dtype, np.floating) else np.float32
        return c.astype(dtype), s.astype(dtype)

    @staticmethod
    def _where(mask, value):
        if hasattr(value, "detach"):
            import torch

            return torch.where(mask.to(torch.bool), value, torch.zeros((), dtype=value.dtype, device=value.device))
        return np.where(np.asarray(mask, dtype=bool), value, np.zeros((), dtype=value.dtype))

    def normalize(self, kind: str, x, mask):
        """x (..., 72) in slot units -> normalized; masked slots exactly 0."""
        self._check(kind, mask)
        c, s = self._params(kind, x)
        return self._where(mask, (x - c) / s)

    def unnormalize(self, kind: str, x, mask):
        """Inverse of normalize; masked slots exactly 0."""
        self._check(kind, mask)
        c, s = self._params(kind, x)
        return self._where(mask, x * s + c)
