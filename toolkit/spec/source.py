"""YAML loading that remembers where every value came from.

Every spec error must name the file, the line and the field, so loading keeps a map
from each key path to its line, and pydantic errors are translated through it.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, TypeVar

import yaml

from pydantic import BaseModel, ValidationError

from toolkit.files import sha256_file as file_hash  # noqa: F401  (spec hashes for manifests)

M = TypeVar("M", bound=BaseModel)
Loc = tuple[Any, ...]


class SpecError(ValueError):
    """A spec problem, printed as one line: `file:line: field: message`."""

    def __init__(self, message: str, file: str | os.PathLike | None = None,
                 line: int | None = None, field: str | None = None):
        self.file, self.line, self.field, self.message = file, line, field, message
        where = f"{file}:{line}" if file and line else str(file or "<spec>")
        super().__init__(f"{where}: {field + ': ' if field else ''}{message}")


class Source:
    """A parsed YAML document with the line of every key path (1-based)."""

    def __init__(self, data: Any, lines: dict[Loc, int], file: str):
        self.data, self.lines, self.file = data, lines, file

    def line(self, loc: Loc) -> int | None:
        """Line of the deepest known prefix of `loc`."""
        loc = tuple(loc)
        while loc:
            if loc in self.lines:
                return self.lines[loc]
            loc = loc[:-1]
        return self.lines.get((), 1)

    def error(self, loc: Loc, message: str) -> SpecError:
        return SpecError(message, self.file, self.line(loc), dotted(loc))


def dotted(loc: Loc) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def _construct(node: yaml.Node, loc: Loc, lines: dict[Loc, int], file: str) -> Any:
    lines.setdefault(loc, node.start_mark.line + 1)
    if isinstance(node, yaml.MappingNode):
        out: dict[Any, Any] = {}
        for key_node, value_node in node.value:
            key = yaml.safe_load(yaml.serialize(key_node)) if not isinstance(key_node, yaml.ScalarNode) \
                else _scalar(key_node)
            if key in out:
                raise SpecError(f"duplicate key {key!r}", file, key_node.start_mark.line + 1, dotted(loc + (key,)))
            lines[loc + (key,)] = key_node.start_mark.line + 1
            out[key] = _construct(value_node, loc + (key,), lines, file)
        return out
    if isinstance(node, yaml.SequenceNode):
        return [_construct(v, loc + (i,), lines, file) for i, v in enumerate(node.value)]
    return _scalar(node)


def _scalar(node: yaml.ScalarNode) -> Any:
    """A scalar through SafeLoader's own resolvers (ints, floats, bools, nulls, dates)."""
    return yaml.SafeLoader("").construct_object(node, deep=True)


def parse_yaml(text: str, file: str = "<string>") -> Source:
    try:
        node = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        problem = getattr(exc, "problem", None) or str(exc)
        raise SpecError(f"malformed YAML: {problem}", file, mark.line + 1 if mark else None) from None
    lines: dict[Loc, int] = {}
    data = {} if node is None else _construct(node, (), lines, file)
    return Source(data, lines, file)


def read_yaml(path: str | os.PathLike) -> Source:
    path = Path(path)
    if not path.is_file():
        raise SpecError("file not found", path)
    return parse_yaml(path.read_text(encoding="utf-8"), str(path))


def validate(model: type[M], source: Source, context: dict | None = None) -> M:
    """Validate `source.data` as `model`, turning the first pydantic error into a SpecError."""
    if not isinstance(source.data, dict):
        raise source.error((), f"expected a mapping at the top level, got {type(source.data).__name__}")
    try:
        return model.model_validate(source.data, context={"source": source, **(context or {})})
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = tuple(err["loc"])
        msg = err["msg"]
        if err["type"] == "extra_forbidden":
            msg = "unknown field"
        elif "input" in err and err["type"] not in ("missing",) and not isinstance(err["input"], (dict, list)):
            msg = f"{msg} (got {err['input']!r})"
        raise source.error(loc, msg) from None


def load(model: type[M], path: str | os.PathLike, context: dict | None = None) -> M:
    return validate(model, read_yaml(path), context)


def parse_overrides(items: list[str] | None) -> dict[str, Any]:
    """`["a=1", "b.c=x"]` -> `{"a": 1, "b.c": "x"}`, values parsed as YAML scalars."""
    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise SpecError(f"--set expects key=value, got {item!r}")
        out[key.strip()] = yaml.safe_load(value) if value.strip() else ""
    return out


def apply_overrides(source: Source, overrides: dict[str, Any], section: str | None = None) -> None:
    """Set dotted keys in `source.data` in place (under `section` when the key is not found at the top)."""
    for key, value in overrides.items():
        path = key.split(".")
        node = source.data
        if section and path[0] not in node and isinstance(node.get(section), dict):
            path = [section, *path]
        for part in path[:-1]:
            if not isinstance(node, dict) or part not in node:
                raise SpecError(f"--set {key}: no such field", source.file, None, key)
            node = node[part]
        if not isinstance(node, dict) or path[-1] not in node:
            raise SpecError(f"--set {key}: no such field", source.file, None, key)
        current = node[path[-1]]
        if isinstance(current, dict) and "value" in current and not isinstance(value, dict):
            current["value"] = value
        else:
            node[path[-1]] = value
