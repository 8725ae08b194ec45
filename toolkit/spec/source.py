"""YAML loading that remembers where every value came from, bounded against hostile files,
and the one `--set` grammar of every file kind.

Every spec error must name the file, the line and the field, so loading keeps a map
from each key path to its line, and pydantic errors are translated through it.

Every input is hostile, so loading is bounded: a file is at most `MAX_FILE_BYTES`, UTF-8
text; nesting is at most `MAX_DEPTH` levels deep; at most `MAX_NODES` values are built,
aliases expanded (a 475-byte "billion laughs" stops here within milliseconds); a recursive
alias, a non-scalar key (`? [a, b]`), a merge key (`<<`), a local or Python tag (`!foo`) and
a non-finite number (`.nan`, `.inf`, `1e999`) are errors with their line. `1e-3` is a float
(YAML 1.2), not YAML 1.1's string. Timestamps such as `2020-01-01` stay text: no spec field
holds a date.

`--set KEY=VALUE` (`set_overrides`): KEY is `name(.name|[index])*`, VALUE a YAML scalar or
flow collection, read with the same bounds. The key is walked through the spec *model*, so an
unknown name is refused with a did-you-mean and the names valid there, and a field the file
omits but the model declares is created. A model may declare one default section
(`SET_DEFAULT`): a key that is not one of its fields is looked up there, so a rule spec's
`--set safe_distance_m=800` is `parameters.safe_distance_m` and an experiment's `max_steps=5`
is `trainer.max_steps`. A scalar set on a `{value: ..., ...}` entry sets its `value`. In a
list of models with a `name`, an item can be named instead of indexed (`components.format`).
Mappings marked `OverrideMap` (overrides meant for another file) keep the rest of the key as
one entry: `descriptor_overrides.intruder_distance.edges[1]=300`.
"""

from __future__ import annotations

import difflib
import math
import os
import re
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

import yaml

from pydantic import BaseModel, ValidationError

from toolkit.files import sha256_file as file_hash  # noqa: F401  (spec hashes for manifests)

M = TypeVar("M", bound=BaseModel)
Loc = tuple[Any, ...]

MAX_FILE_BYTES = 1 << 20     # 1 MiB: the largest shipped spec is under 7 kB
MAX_DEPTH = 64               # nesting levels (the shipped specs use under 8)
MAX_NODES = 100_000          # values built, aliases expanded (the shipped specs build under 2,000)
MAX_SET_BYTES = 64 << 10     # one --set item
_TAGS = {f"tag:yaml.org,2002:{t}" for t in ("str", "int", "float", "bool", "null", "map", "seq", "timestamp")}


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
        self.overridden: set[Loc] = set()  # key paths set by --set: their errors say so

    def line(self, loc: Loc) -> int | None:
        """Line of the deepest known prefix of `loc`."""
        loc = tuple(loc)
        while loc:
            if loc in self.lines:
                return self.lines[loc]
            loc = loc[:-1]
        return self.lines.get((), 1)

    def error(self, loc: Loc, message: str) -> SpecError:
        loc = tuple(loc)
        if any(loc[:len(o)] == o for o in self.overridden):
            message += " (set by --set)"
        return SpecError(message, self.file, self.line(loc), dotted(loc))


def dotted(loc: Loc) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


# -- bounded YAML ------------------------------------------------------------------------
class _BoundedLoader(yaml.SafeLoader):
    """SafeLoader whose composer refuses nesting deeper than MAX_DEPTH (PyYAML composes
    recursively, so 20,000 levels would otherwise end in a RecursionError)."""

    def __init__(self, stream, file: str):
        super().__init__(stream)
        self.file, self.depth = file, 0

    def fetch_flow_collection_start(self, TokenClass):  # noqa: N803 (PyYAML's name)
        """Stop at the bracket past MAX_DEPTH: PyYAML's scanner would otherwise keep up to 1,024
        open brackets as candidate keys and rescan them for each new token."""
        if self.flow_level >= MAX_DEPTH:
            mark = self.get_mark()
            raise SpecError(f"nesting deeper than {MAX_DEPTH} levels", self.file, mark.line + 1)
        super().fetch_flow_collection_start(TokenClass)

    def compose_node(self, parent, index):
        self.depth += 1
        try:
            if self.depth > MAX_DEPTH:
                mark = self.peek_event().start_mark
                raise SpecError(f"nesting deeper than {MAX_DEPTH} levels", self.file, mark.line + 1)
            return super().compose_node(parent, index)
        finally:
            self.depth -= 1


def _expanded_size(root: yaml.Node, file: str) -> None:
    """Refuse a node graph that expands (aliases followed) to more than MAX_NODES values, or that
    contains itself; memoised per node, so a billion laughs is refused without being expanded."""
    sizes: dict[int, int] = {}
    active: set[int] = set()

    def size(node: yaml.Node) -> int:
        if id(node) in sizes:
            return sizes[id(node)]
        if id(node) in active:
            raise SpecError("recursive alias: a value contains itself", file, node.start_mark.line + 1)
        active.add(id(node))
        children = node.value if isinstance(node, yaml.SequenceNode) else \
            [n for pair in node.value for n in pair] if isinstance(node, yaml.MappingNode) else []
        total = 1 + sum(size(child) for child in children)
        active.discard(id(node))
        if total > MAX_NODES:
            raise SpecError(f"expands to more than {MAX_NODES} values (aliases followed): refusing to build",
                            file, node.start_mark.line + 1)
        sizes[id(node)] = total
        return total

    size(root)


# YAML 1.2 floats without a dot (`1e-300`, `5E3`) are floats, not the strings YAML 1.1 makes them,
# so that every number in a spec meets the same finite check and model bounds
_BoundedLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float", re.compile(r"^[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"), list("-+0123456789"))


class _Builder:
    """Builds plain data from a composed node graph (checked by `_expanded_size` first)."""

    def __init__(self, file: str):
        self.file, self.lines = file, {}
        self.constructor = yaml.constructor.SafeConstructor()

    def fail(self, node: yaml.Node, message: str, loc: Loc) -> SpecError:
        return SpecError(message, self.file, node.start_mark.line + 1, dotted(loc) or None)

    def build(self, node: yaml.Node, loc: Loc) -> Any:
        self.lines.setdefault(loc, node.start_mark.line + 1)
        if node.tag not in _TAGS:
            raise self.fail(node, f"tag {node.tag!r} is not allowed: specs are plain YAML "
                                  "(mappings, lists, strings, numbers, booleans, null)", loc)
        if isinstance(node, yaml.ScalarNode):
            return self.scalar(node, loc)
        if isinstance(node, yaml.SequenceNode):
            return [self.build(v, loc + (i,)) for i, v in enumerate(node.value)]
        out: dict[Any, Any] = {}
        for key_node, value_node in node.value:
            if not isinstance(key_node, yaml.ScalarNode):
                raise self.fail(key_node, "a key must be a plain scalar, not a list or a mapping "
                                          "(`? [a, b]` keys are not allowed)", loc)
            if key_node.tag == "tag:yaml.org,2002:merge":
                raise self.fail(key_node, "merge keys (<<) are not supported: write the fields out", loc)
            key = self.scalar(key_node, loc)
            if key in out:
                raise self.fail(key_node, f"duplicate key {key!r}", loc + (key,))
            self.lines[loc + (key,)] = key_node.start_mark.line + 1
            out[key] = self.build(value_node, loc + (key,))
        return out

    def scalar(self, node: yaml.ScalarNode, loc: Loc) -> Any:
        """A scalar through SafeLoader's own resolvers (ints, floats, bools, nulls); dates stay text."""
        if node.tag == "tag:yaml.org,2002:timestamp":
            return node.value
        try:
            value = self.constructor.construct_object(node, deep=True)
        except (ValueError, yaml.YAMLError) as exc:
            raise self.fail(node, f"bad {node.tag.rsplit(':', 1)[-1]} {node.value[:40]!r}: {exc}", loc) from None
        if isinstance(value, float) and not math.isfinite(value):
            raise self.fail(node, f"not a finite number: {node.value[:40]!r}", loc)
        return value


def parse_yaml(text: str, file: str = "<string>") -> Source:
    if len(text) > MAX_FILE_BYTES:
        raise SpecError(f"larger than {MAX_FILE_BYTES} bytes", file)
    loader = _BoundedLoader(text, file)
    try:
        node = loader.get_single_node()
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        problem = getattr(exc, "problem", None) or str(exc)
        raise SpecError(f"malformed YAML: {problem}", file, mark.line + 1 if mark else None) from None
    finally:
        loader.dispose()
    if node is None:
        return Source({}, {}, file)
    _expanded_size(node, file)
    builder = _Builder(file)
    data = builder.build(node, ())
    return Source(data, builder.lines, file)


def read_yaml(path: str | os.PathLike) -> Source:
    """Parse a spec file: a regular file of at most MAX_FILE_BYTES of UTF-8 text."""
    path = Path(path)
    if not path.is_file():
        raise SpecError("file not found", path)
    with path.open("rb") as fh:
        raw = fh.read(MAX_FILE_BYTES + 1)
    if len(raw) > MAX_FILE_BYTES:
        raise SpecError(f"larger than {MAX_FILE_BYTES} bytes: not a spec", path)
    if b"\0" in raw:
        raise SpecError("a binary file (NUL bytes): not a YAML spec", path)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[:exc.start].count(b"\n") + 1
        raise SpecError(f"not UTF-8 text (byte {exc.start})", path, line) from None
    return parse_yaml(text, str(path))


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
            msg = f"{msg} (got {str(err['input'])[:80]!r})" if isinstance(err["input"], str) \
                else f"{msg} (got {_short(err['input'])})"
        raise source.error(loc, msg) from None


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:40] + f"...({len(text)} characters)"


def load(model: type[M], path: str | os.PathLike, context: dict | None = None) -> M:
    return validate(model, read_yaml(path), context)


# -- the one --set grammar -------------------------------------------------------------------
KEY = re.compile(r"[A-Za-z0-9_][\w-]*(?:\.[A-Za-z0-9_][\w-]*|\[\d+\])*")
_PART = re.compile(r"\[(\d+)\]|\.?([^.\[]+)")


class _OverrideKeys:
    """Marks a `dict[str, Any]` field whose keys are themselves --set keys of another file
    (`descriptor_overrides`, `scenario_overrides`): the rest of a --set key is one entry."""


OverrideMap = typing.Annotated[dict[str, Any], _OverrideKeys()]


def parse_overrides(items: list[str] | None, file: str | os.PathLike | None = None) -> dict[str, Any]:
    """`["a=1", "b.c=[1, 2]"]` -> `{"a": 1, "b.c": [1, 2]}`: values read as bounded YAML (finite numbers).
    `file` is the spec the items override, named in every error."""
    out: dict[str, Any] = {}
    where = str(file) if file else "--set"
    for item in items or []:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise SpecError(f"--set expects KEY=VALUE, got {item[:80]!r}", where)
        split_key(key, where)
        if len(text) > MAX_SET_BYTES:
            raise SpecError(f"--set {key}: value longer than {MAX_SET_BYTES} bytes", where, None, key)
        try:
            value = parse_yaml(text, where).data if text.strip() else ""
        except SpecError as exc:
            raise SpecError(f"--set {key}: bad value {text[:40]!r}: {exc.message}", where, None, key) from None
        out[key] = value
    return out


def split_key(key: str, file: str | None = None) -> list[str | int]:
    """`a.b[1].c` -> ["a", "b", 1, "c"]."""
    if not KEY.fullmatch(key):
        raise SpecError(f"--set {key[:80]}: a key is NAME, then .NAME or [INDEX] parts, e.g. "
                        "traffic.per_route or intruder_distance.edges[1]", file, None, key[:80])
    return [int(m[1]) if m[1] is not None else m[2] for m in _PART.finditer(key)]


def _options(ann: Any) -> list[Any]:
    """The alternatives of a (possibly Optional / Union / Annotated) annotation, None dropped."""
    while typing.get_origin(ann) is typing.Annotated:
        ann = typing.get_args(ann)[0]
    if typing.get_origin(ann) in (typing.Union, types.UnionType):
        return [a for arg in typing.get_args(ann) for a in _options(arg) if a is not type(None)]
    return [ann]


def _is_model(ann: Any) -> bool:
    return isinstance(ann, type) and issubclass(ann, BaseModel)


def _kind(ann: Any) -> str:
    """'model', 'dict' (a mapping or TypedDict), 'overrides', 'list', 'any' (open nested data) or 'leaf'."""
    if _is_model(ann):
        return "model"
    if ann is _OverrideKeys:
        return "overrides"
    if ann is Any:
        return "any"
    origin = typing.get_origin(ann)
    if origin is dict or (isinstance(ann, type) and issubclass(ann, dict)) or typing.is_typeddict(ann):
        return "dict"
    if origin is list:
        return "list"
    return "leaf"


def _pick(ann: Any, current: Any, last: bool) -> Any:
    """The alternative of a union that a --set path continues into: the one the data already has,
    else the first container (a path goes on), else the annotation itself."""
    options = _options(ann)
    if len(options) == 1:
        return options[0]
    fits = {dict: ("model", "dict", "overrides", "any"), list: ("list", "any")}
    for option in options:
        if type(current) in fits and _kind(option) in fits[type(current)]:
            return option
    if not last:
        return next((o for o in options if _kind(o) != "leaf"), options[0])
    return ann


def _value_type(ann: Any) -> Any:
    """The value annotation of a dict / list / TypedDict field (Any when open)."""
    if typing.is_typeddict(ann):
        return Any
    args = typing.get_args(ann)
    return args[-1] if args else Any


def _hint(part: Any, names: list[str]) -> str:
    close = difflib.get_close_matches(str(part), names, n=1)
    return (f" (did you mean {close[0]!r}?)" if close else "") + \
        (f"; valid: {', '.join(names)}" if names else "; none declared")


def set_overrides(source: Source, overrides: dict[str, Any] | None, model: type[BaseModel]) -> None:
    """Apply `--set` items to `source.data` in place, each key walked through `model` (see the module
    docstring); `validate(model, source)` then types every value."""
    if not overrides:
        return
    if not isinstance(source.data, dict):
        raise source.error((), f"expected a mapping at the top level, got {type(source.data).__name__}")
    for key, value in overrides.items():
        _set_one(source, key, split_key(key, source.file), value, model)


def _set_one(source: Source, key: str, parts: list, value: Any, model: type[BaseModel]) -> None:
    node, ann, loc, k = source.data, model, (), 0

    def no_such(names: list[str]) -> SpecError:
        return source.error(loc, f"--set {key}: no such field{_hint(parts[k], names)}")

    while True:
        last = k == len(parts) - 1
        part = parts[k]
        ann = _pick(ann, node, False)
        kind = _kind(ann)
        if kind == "model" and isinstance(node, dict):
            fields = list(ann.model_fields)
            default = getattr(ann, "SET_DEFAULT", None)
            if part not in ann.model_fields and default and isinstance(part, str):
                parts.insert(k, default)
                part, last = default, False
            if part not in ann.model_fields:
                raise no_such(fields)
            info = ann.model_fields[part]
            child = _OverrideKeys if any(isinstance(m, _OverrideKeys) for m in info.metadata) else info.annotation
        elif kind == "overrides":
            node[dotted(tuple(parts[k:]))] = value
            source.overridden.add(loc)
            return
        elif kind in ("dict", "any") and isinstance(node, dict):
            value_ann = _value_type(ann) if kind == "dict" else Any
            match = next((kk for kk in node if str(kk) == str(part)), None)
            if match is None and _kind(_pick(value_ann, None, last)) == "model":
                raise no_such([str(kk) for kk in node])  # entries of models are declared in the file
            part = part if match is None else match
            child = value_ann
        elif kind in ("list", "any") and isinstance(node, list):
            item_ann = _value_type(ann) if kind == "list" else Any
            if isinstance(part, str):  # a named item: components.format
                named = [i for i, item in enumerate(node) if isinstance(item, dict) and item.get("name") == part]
                if not named:
                    raise no_such([str(item.get("name")) for item in node if isinstance(item, dict)
                                   and "name" in item] or [f"[0]..[{len(node) - 1}]"])
                part = named[0]
            elif part >= len(node):
                raise source.error(loc, f"--set {key}: no such field ({dotted(loc)} has {len(node)} items)")
            child = item_ann
        else:
            what = "a list" if isinstance(node, list) else type(node).__name__ if node is not None else "null"
            raise source.error(loc, f"--set {key}: {dotted(loc) or 'the file'} is {what}, not a mapping or list"
                               + (f" (use [INDEX])" if isinstance(node, list) else ""))
        if isinstance(node, list) and not isinstance(part, int):
            raise source.error(loc, f"--set {key}: {dotted(loc)} is a list: use [INDEX]")
        if isinstance(node, dict) and isinstance(part, int):
            raise source.error(loc, f"--set {key}: {dotted(loc) or 'the file'} is a mapping: use .NAME")
        loc = loc + (part,)
        if last:
            current = node.get(part) if isinstance(node, dict) else node[part]
            target = _pick(child, current, True)
            if _is_model(target) and "value" in target.model_fields and not isinstance(value, (dict, list)):
                if not isinstance(current, dict):
                    current = node[part] = {}
                current["value"] = value  # a scalar on a {value, unit, ...} entry sets its value
                loc = loc + ("value",)
            else:
                node[part] = value
            source.overridden.add(loc)
            return
        present = part in node if isinstance(node, dict) else True
        if not present or node[part] is None:
            if _kind(_pick(child, None, False)) == "list":
                raise source.error(loc, f"--set {key}: {dotted(loc)} is not in the file; set the whole list")
            node[part] = {}  # a field the file omits but the model declares: --set creates it
        node, ann, k = node[part], child, k + 1
