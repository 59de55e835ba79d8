"""Fixtures of the client environments (client_envs.py builds and caches them)."""

from __future__ import annotations

from pathlib import Path

import pytest
from client_envs import client_python


@pytest.fixture(scope="session")
def lerobot051() -> Path:
    """lerobot 0.5.1 (the reference trainer's pin) on the project's torch: opens datasets, reads rows, decodes no video."""
    return client_python("lerobot-0.5.1")


@pytest.fixture(scope="session")
def lerobot051_torch210() -> Path:
    """lerobot 0.5.1 with every version the reference trainer pins (torch 2.10.0 CUDA build: ~3 GB once)."""
    return client_python("lerobot-0.5.1-torch-2.10")
