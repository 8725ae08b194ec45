"""Shared fixtures: the repository root and the shipped specs."""

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def root() -> Path:
    return ROOT


@pytest.fixture
def default_spec() -> Path:
    return ROOT / "rulespecs" / "deconfliction.yaml"
