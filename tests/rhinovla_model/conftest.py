"""Fixtures of the model tests: the tiny preset, fake batches, and the demo mixture built in a tmp dir."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from rhinovla_model.config import get_preset
from rhinovla_model.model import RhinoVLA

REPO = Path(__file__).resolve().parents[2]
MIX = REPO / "configs" / "mix.yaml"


@pytest.fixture(scope="session")
def tiny_cfg():
    return get_preset("tiny")


@pytest.fixture
def tiny_model(tiny_cfg):
    torch.manual_seed(0)
    return RhinoVLA(tiny_cfg, (0, 1, 10))


@pytest.fixture(scope="session")
def demo_data_dir(demo_dir) -> Path:
    """configs/mix.yaml's demo datasets (the shared session factory in tests/conftest.py)."""
    return demo_dir
