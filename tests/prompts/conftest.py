"""Shared fixtures: the shipped descriptor spec compiled against the shipped rule parameters."""

from pathlib import Path

import pytest

from toolkit.prompts import load_renderer
from toolkit.spec.descriptors import load_descriptors
from toolkit.spec.rules import load_rulespec

ROOT = Path(__file__).resolve().parents[2]
DESCRIPTORS = ROOT / "rulespecs" / "descriptors.yaml"
TEMPLATES = ROOT / "templates"
RULES = ROOT / "rulespecs" / "deconfliction.yaml"


@pytest.fixture(scope="session")
def parameters() -> dict[str, float]:
    return load_rulespec(RULES).parameters


@pytest.fixture(scope="session")
def descriptors(parameters):
    return load_descriptors(DESCRIPTORS, parameters)


@pytest.fixture(scope="session")
def renderer(parameters):
    return load_renderer(DESCRIPTORS, TEMPLATES, parameters)


def line_of(text: str, needle: str) -> int:
    return next(n for n, line in enumerate(text.splitlines(), 1) if needle in line)
