"""Shared pytest fixtures: seeding and the batch-shape x dtype grid (see gsc_torch.testing)."""

from __future__ import annotations

import random

import numpy as np
import pytest
import torch

from gsc_torch.testing import BATCH_SHAPES, DTYPES


@pytest.fixture(autouse=True)
def _seed() -> None:
    torch.manual_seed(0)
    np.random.seed(0)
    random.seed(0)


@pytest.fixture(params=BATCH_SHAPES, ids=lambda s: f"batch{tuple(s)}")
def batch_shape(request: pytest.FixtureRequest) -> tuple[int, ...]:
    return request.param


@pytest.fixture(params=DTYPES, ids=lambda d: str(d).replace("torch.", ""))
def dtype(request: pytest.FixtureRequest) -> torch.dtype:
    return request.param


