"""Shared pytest fixtures: seeding and the batch-shape x dtype grid (see gsc_torch.testing)."""

from __future__ import annotations

import random

import numpy as np
import pytest
import torch

from gsc_torch.data import find_data_root
from gsc_torch.testing import BATCH_SHAPES, DTYPES


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Tests marked ``realdata`` need the ETH/UCY recordings: skipped without them (GSC_DATA_ROOT)."""
    if find_data_root() is not None:
        return
    skip = pytest.mark.skip(reason="ETH/UCY data not found: set GSC_DATA_ROOT to the folder holding eth_ucy/")
    for item in items:
        if item.get_closest_marker("realdata") is not None:
            item.add_marker(skip)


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
