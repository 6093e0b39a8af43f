"""Shared test set-up: small thread pools (2-core CI), offscreen rendering, repo paths."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session", autouse=True)
def _small_thread_pools() -> None:
    import torch

    torch.set_num_threads(1)


@pytest.fixture
def repo() -> Path:
    """The repository root (where params.yaml and dvc.yaml live)."""
    return REPO
