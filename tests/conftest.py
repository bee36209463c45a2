"""Shared fixtures for the model-core tests (the reference orthosis of docs/conventions.md)."""

from __future__ import annotations

import pytest

from controller.model.params import default_params


@pytest.fixture(scope="session")
def params():
    """The built-in reference orthosis (immutable, so one instance serves every test)."""
    return default_params()
