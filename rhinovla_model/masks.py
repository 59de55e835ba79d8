"""Slot masks of a batch: reserved slots D61-D71 forced off (shared by the model and the loss).

A leaf module (imports only the slot schema), so `rhinovla_model.loss` and `rhinovla_model.model`
can both use it without importing each other.
"""

from __future__ import annotations

from typing import Any

import torch

from rhinovla_data.contract.schema import slot_space


def reserved_mask() -> torch.Tensor:
    """(72,) bool, True on the reserved slots."""
    m = torch.zeros(slot_space().dim, dtype=torch.bool)
    m[list(slot_space().reserved_indices)] = True
    return m


def batch_masks(batch: dict[str, Any]) -> tuple[torch.Tensor, torch.Tensor]:
    """(state_mask (B, 72), action_mask (B, 72)) as bool, reserved slots off.

    The action mask the model sees is the slots supervised at any step of the chunk
    (`loss_mask.any(H)`), or `action_mask` when the batch carries one (inference).
    """
    res = reserved_mask()
    sm = batch["state_mask"].bool() & ~res.to(batch["state_mask"].device)
    am = batch["action_mask"].bool() if "action_mask" in batch else batch["loss_mask"].bool().any(dim=1)
    return sm, am & ~res.to(am.device)
