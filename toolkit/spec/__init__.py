"""Pydantic models of every declared file, loaded with file and line in each error."""

from toolkit.spec.source import SpecError, load, read_yaml, validate

__all__ = ["SpecError", "load", "read_yaml", "validate"]
