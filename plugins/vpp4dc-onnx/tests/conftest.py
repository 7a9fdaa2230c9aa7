"""Fixtures of the ONNX plugin's tests (the models themselves: sad_models.py)."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def sad_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The plain SAD model (NCHW, RGB, dynamic, positive pixels) and its sidecar description."""
    from sad_models import build_sad_model

    return build_sad_model(tmp_path_factory.mktemp("onnx") / "sad.onnx")


