"""Shared fixtures for the model-core tests (the reference orthosis of docs/conventions.md)."""

from __future__ import annotations

import os

import pytest
from hypothesis import settings

from controller.model.params import default_params

# In CI (CI=true, as .ci/run is called) the property tests draw the same examples on every run
# (derandomized, no example database): a run there checks what was checked here, and a fresh
# random search is what a developer's run (or AIRGAIT_FUZZ, tests/test_cli_property.py) is for.
settings.register_profile("ci", derandomize=True, database=None, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")


@pytest.fixture(scope="session")
def params():
    """The built-in reference orthosis (immutable, so one instance serves every test)."""
    return default_params()
