"""Shared fixtures of the torch plugin's tests."""

from __future__ import annotations

import pytest


@pytest.fixture
def one_thread():
    """torch on one CPU thread for the test (training and timing-free checks stay reproducible)."""
    torch = pytest.importorskip("torch")
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
