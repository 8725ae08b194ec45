"""Qualitative descriptors (rulespecs/descriptors.yaml): thresholds that turn numbers into words.

The prompts show words, not numbers, so a model can follow the rules only as far as the
words carry the rules' thresholds. A descriptor is therefore written in the rule condition
language itself (toolkit.spec.expr: the same parser, typed checks and three-valued missing
values; `toolkit prompts check` compiles it with toolkit.rules.codegen): its `quantity` is a number expression over
`ownship`, one `intruder` and the rule parameters, and each edge and point is a number
arithmetic over the parameters alone (`safe_distance_m`, `ttc_horizon_decisions *
decision_interval_s`), so edges move with the parameters and `toolkit prompts check` can
reason about the very quantity a template describes. Loading checks everything that would
make a value's word ambiguous or undefined, naming the file, line and field. Finite,
strictly increasing edges with a declared closure give every number exactly one bin (+-inf
fall in the outer ones); a NaN is an error, and a null gets the `missing` word or is an error.
"""

from __future__ import annotations

import ast
import bisect
import json
import math
import numbers
import os
import re
from dataclasses import dataclass, field
from typing import Annotated, Any, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field

from toolkit.files import sha256_text
from toolkit.spec.actions import default_action_set
from toolkit.spec.expr import ARITH, INTRUDER, NUM, Expr, ExprError, Scope, parse
from toolkit.spec.source import Source, read_yaml, set_overrides, validate

Label = Annotated[str, Field(min_length=1)]
NAME = re.compile(r"[A-Za-z_]\w*")
NEXT_SPEED = re.compile(r"next_speed\(\s*['\"]([^'\"]*)['\"]\s*\)")  # in a quantity: an action's target speed


class DescriptorError(ValueError):
    """A value a descriptor cannot name: unknown descriptor, NaN, a null without `missing`."""


EDGE_BOUND = 1e9  # |edge| and |point|: beyond any distance, speed or time a descriptor names
Edge = Annotated[float, Field(ge=-EDGE_BOUND, le=EDGE_BOUND)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class DescriptorSpec(_Strict):
    quantity: str = Field(min_length=1, description="what the templates pass, in the condition language, "
                                                    "e.g. intruder.speed_mps - ownship.speed_mps")
    unit: str = Field(min_length=1)
    closed: Literal["left", "right"] = Field(description="right: bins (lo, hi]; left: bins [lo, hi)")
    edges: list[Edge | str] = Field(min_length=1, max_length=64,
                                    description="finite numbers within +-1e9, or number expressions over "
                                                "the rule parameters")
    labels: list[Label] = Field(max_length=65)
    points: dict[Edge | str, Label] = Field(default_factory=dict, max_length=64,
                                            description="exact values (numbers or parameter expressions) "
                                                        "with their own word")
    missing: Label | None = Field(None, description="the word for a null value")
    description: str = ""


class DescriptorFile(_Strict):
    SET_DEFAULT: ClassVar[str] = "descriptors"  # `--set intruder_distance.edges[1]=300`

    name: str = ""
    description: str = ""
    descriptors: dict[str, DescriptorSpec] = Field(min_length=1)


def _num(x: float) -> str:
    return f"{x:g}"


@dataclass(frozen=True)
class Descriptor:
    """One compiled descriptor: resolved edges, and the word for any value."""

    name: str
    quantity: str
    unit: str
    closed: str
    edges: tuple[float, ...]
    edge_text: tuple[str, ...]   # as written: "400", "safe_distance_m", "2 * safe_distance_m"
    labels: tuple[str, ...]
    points: tuple[tuple[float, str], ...]
    missing: str | None
    expr: Expr = field(compare=False, repr=False)                 # the quantity about intruders[QUANTITY_SLOT]
    expanded: str = field(compare=False, repr=False)  # the quantity about `intruder`, next_speed(...) written out
    parameters: dict[str, float] = field(compare=False, repr=False)

    def _check(self, value: Any) -> None:
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise DescriptorError(f"{self.name}: expected a number or null, got {value!r}")
        if math.isnan(value):
            raise DescriptorError(f"{self.name}: NaN has no bin")

    def index(self, value: float) -> int:
        """The bin of a number: right-closed puts an edge value in the bin below it, left-closed above."""
        self._check(value)
        return (bisect.bisect_left if self.closed == "right" else bisect.bisect_right)(self.edges, value)

    def _point(self, value: Any) -> tuple[float, str] | None:
        return next(((p, word) for p, word in self.points if value == p), None)

    def label(self, value: float | None) -> str:
        if value is None:
            if self.missing is None:
                raise DescriptorError(f"{self.name}: no word for a missing value (declare `missing`)")
            return self.missing
        point = self._point(value)
        return point[1] if point else self.labels[self.index(value)]

    def interval(self, k: int) -> str:
        lo = _num(self.edges[k - 1]) if k > 0 else "-inf"
        hi = _num(self.edges[k]) if k < len(self.edges) else "+inf"
        left = "[" if self.closed == "left" and k > 0 else "("
        right = "]" if self.closed == "right" and k < len(self.edges) else ")"
        return f"{left}{lo}, {hi}{right}"

    def condition(self, k: int) -> str:
        """Bin k in terms of the edges as written, e.g. `collision_distance_m < x <= safe_distance_m`."""
        lo_op, hi_op = ("<", "<=") if self.closed == "right" else ("<=", "<")
        if k == len(self.edges):
            text = f"x {'>' if self.closed == 'right' else '>='} {self.edge_text[-1]}"
        else:
            text = (f"{self.edge_text[k - 1]} {lo_op} " if k > 0 else "") + f"x {hi_op} {self.edge_text[k]}"
        holes = [f", x != {_num(p)}" for p, _ in self.points if self.index(p) == k]
        return text + "".join(holes)

    def where(self, value: float | None) -> tuple[str, str, str]:
        """(label, interval, condition) of a value: what `toolkit describe` prints."""
        if value is None:
            return self.label(None), "missing", "x is null"
        point = self._point(value)
        if point:
            return point[1], f"{{{_num(point[0])}}}", f"x = {_num(point[0])}"
        k = self.index(value)
        return self.labels[k], self.interval(k), self.condition(k)

    def bins(self) -> list[tuple[str, str, str]]:
        """Every (interval, condition, label) row, points and the missing word included."""
        rows = [(self.interval(k), self.condition(k), word) for k, word in enumerate(self.labels)]
        rows += [(f"{{{_num(p)}}}", f"x = {_num(p)}", word) for p, word in self.points]
        return rows + ([("missing", "x is null", self.missing)] if self.missing is not None else [])


class DescriptorSet:
    """All descriptors of one file, compiled against one set of rule parameters."""

    def __init__(self, descriptors: dict[str, Descriptor], file: str, sha256: str):
        self.descriptors, self.file, self.sha256 = descriptors, file, sha256

    def __getitem__(self, name: str) -> Descriptor:
        try:
            return self.descriptors[name]
        except KeyError:
            raise DescriptorError(f"unknown descriptor {name!r}; {self.file} declares "
                                  f"{', '.join(self.descriptors)}") from None

    def __iter__(self):
        return iter(self.descriptors.values())

    def describe(self, name: str, value: float | None) -> str:
        return self[name].label(value)


QUANTITY_SLOT = 0  # `intruder` in a quantity is compiled as intruders[0], with the described intruder there


class _Intruder(ast.NodeTransformer):
    """`intruder.x` -> `intruders[slot].x`: a quantity over one intruder as a rule expression."""

    def __init__(self, slot: int):
        self.slot = slot

    def visit_Name(self, node: ast.Name) -> ast.AST:
        if node.id != "intruder":
            return node
        return ast.Subscript(ast.Name("intruders", ast.Load()), ast.Constant(self.slot), ast.Load())


def quantity_text(text: str, slot: int) -> str:
    """A quantity as a rule expression about intruder `slot` (`intruder` becomes `intruders[slot]`)."""
    return ast.unparse(_Intruder(slot).visit(ast.parse(text, mode="eval")).body)


def _expression(source: Source, loc: tuple, text: str, scope: Scope) -> Expr:
    try:
        return parse(text, scope, NUM)
    except ExprError as exc:
        raise source.error(loc, str(exc)) from None


def _constant(source: Source, loc: tuple, value: float | str, parameters: dict[str, float]) -> float:
    """An edge or point: a finite number, or an arithmetic expression over the rule parameters."""
    if not isinstance(value, str):
        if not math.isfinite(value):
            raise source.error(loc, f"must be finite, got {value!r}")
        return float(value)
    scope = Scope(parameters)
    try:
        e = parse(value, scope, NUM)
    except ExprError as exc:
        message = str(exc)
        if "undefined name" in message:
            message = f"{message}; an edge or point names only rule parameters: " \
                      f"{', '.join(sorted(parameters)) or 'none'}"
        raise source.error(loc, message) from None
    if any(isinstance(n, (ast.Attribute, ast.Subscript, ast.Call)) for n in ast.walk(e.tree)):
        raise source.error(loc, f"an edge or point is a number expression over rule parameters, "
                                f"not over the observation: {value!r}")
    if not all(isinstance(n, ARITHMETIC_NODES) or type(n) in ARITH for n in ast.walk(e.tree)):
        raise source.error(loc, f"an edge or point is arithmetic (numbers, rule parameters, + - * /), "
                                f"no conditions: {value!r}")
    x = _arithmetic(e.tree, parameters)
    if not (isinstance(x, (int, float)) and math.isfinite(x)):
        raise source.error(loc, f"{value!r} is not a finite number (it evaluates to {x!r})")
    if not abs(x) <= EDGE_BOUND:
        raise source.error(loc, f"{value} = {x:g} is outside +-{EDGE_BOUND:g}")
    return float(x)


ARITHMETIC_NODES = (ast.BinOp, ast.UnaryOp, ast.USub, ast.UAdd, ast.Constant, ast.Name, ast.Load)


def _arithmetic(node: ast.AST, parameters: dict[str, float]) -> float:
    """A checked edge expression (numbers, parameter names, + - * /, signs) evaluated with the
    rule language's semantics, where division by zero is missing (NaN, refused by the caller).
    Walked here, not compiled, so that a spec model needs no compiler; the parser bounds the
    depth."""
    if isinstance(node, ast.Constant):
        try:
            return float(node.value)
        except OverflowError:   # an integer literal beyond any float: refused as not finite
            return math.inf
    if isinstance(node, ast.Name):
        return float(parameters[node.id])
    if isinstance(node, ast.UnaryOp):
        x = _arithmetic(node.operand, parameters)
        return -x if isinstance(node.op, ast.USub) else x
    if isinstance(node, ast.BinOp) and type(node.op) in ARITH:
        a, b = _arithmetic(node.left, parameters), _arithmetic(node.right, parameters)
        if isinstance(node.op, ast.Div):
            return math.nan if b == 0 else a / b
        return a + b if isinstance(node.op, ast.Add) else a - b if isinstance(node.op, ast.Sub) else a * b
    raise AssertionError(f"unchecked edge node {type(node).__name__}")   # refused by _constant


def _key(point: float | str) -> float | int | str:
    """A point's YAML key as written (0, not 0.0), for its line and field name."""
    return int(point) if isinstance(point, float) and point.is_integer() else point


def _written(edge: float | str, value: float) -> str:
    return f"{edge} = {_num(value)}" if isinstance(edge, str) else _num(value)


def _compile(source: Source, name: str, spec: DescriptorSpec, parameters: dict[str, float],
             speeds: dict[str, str]) -> Descriptor:
    loc = ("descriptors", name)
    if not NAME.fullmatch(name):
        raise source.error(loc, "a descriptor name must be an identifier (templates call it by name)")
    quantity, expanded = _quantity(source, loc + ("quantity",), spec.quantity, parameters, speeds)
    edges = [_constant(source, loc + ("edges", k), e, parameters) for k, e in enumerate(spec.edges)]
    for k in range(1, len(edges)):
        if edges[k] <= edges[k - 1]:
            raise source.error(loc + ("edges", k), "edges must be strictly increasing: "
                               f"{_written(spec.edges[k], edges[k])} is not above "
                               f"{_written(spec.edges[k - 1], edges[k - 1])}")
    if len(spec.labels) != len(edges) + 1:
        raise source.error(loc + ("labels",), f"{len(spec.labels)} labels for {len(edges)} edges; "
                           f"need {len(edges) + 1}, one per bin")
    words = [(w, loc + ("labels", k)) for k, w in enumerate(spec.labels)] + \
        [(w, loc + ("points", _key(p))) for p, w in spec.points.items()] + \
        ([(spec.missing, loc + ("missing",))] if spec.missing is not None else [])
    seen: set[str] = set()
    for word, where in words:
        if word in seen:
            raise source.error(where, f"duplicate label {word!r}: two bins would read the same")
        seen.add(word)
    points: dict[float, str] = {}
    for p, word in spec.points.items():
        x = _constant(source, loc + ("points", _key(p)), p, parameters)
        if x in points:
            raise source.error(loc + ("points", _key(p)), f"point {_written(p, x)} is given twice")
        points[x] = word
    return Descriptor(name, spec.quantity, spec.unit, spec.closed, tuple(edges),
                      tuple(str(e) if isinstance(e, str) else _num(e) for e in spec.edges),
                      tuple(spec.labels), tuple(sorted(points.items())), spec.missing, quantity, expanded,
                      dict(parameters))


def _quantity(source: Source, loc: tuple, text: str, parameters: dict[str, float],
              speeds: dict[str, str]) -> tuple[Expr, str]:
    """The quantity checked in the condition language with `intruder` as one intruder (and
    `next_speed('<action>')` the rule spec's speeds), then compiled about intruders[QUANTITY_SLOT];
    it may not range over `intruders`. Also its text with next_speed written out."""
    e = _expression(source, loc, text, Scope(parameters, extra={"intruder": INTRUDER}, actions=speeds))
    if any(isinstance(n, ast.Name) and n.id == "intruders" for n in ast.walk(e.tree)):
        raise source.error(loc, "a quantity describes the ownship and one `intruder`; it cannot read `intruders`")
    expanded = ast.unparse(e.tree)
    return _expression(source, loc, quantity_text(expanded, QUANTITY_SLOT), Scope(parameters)), expanded


def split_overrides(source: Source, overrides: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """(descriptor overrides, the rest): keys that start with `descriptors` or a descriptor's name."""
    declared = source.data.get("descriptors") if isinstance(source.data, dict) else None
    names = set(declared if isinstance(declared, dict) else ()) | {"descriptors"}
    mine = {k: v for k, v in overrides.items() if re.split(r"[.\[]", k, 1)[0] in names}
    return mine, {k: v for k, v in overrides.items() if k not in mine}


def _check_actions(source: Source, name: str, spec: DescriptorSpec, actions) -> None:
    """A quantity's `next_speed('<action>')` must name an action of the rule spec."""
    for action in NEXT_SPEED.findall(spec.quantity):
        if action not in actions:
            raise source.error(("descriptors", name, "quantity"),
                               f"next_speed({action!r}): {actions.file} declares no such action "
                               f"({', '.join(actions.names)})")


def compile_descriptors(source: Source, parameters: dict[str, float],
                        overrides: dict[str, Any] | None = None, actions=None) -> DescriptorSet:
    """Override, validate and resolve against the rule parameters and the rule spec's actions
    (default: the documented default vocabulary), which `next_speed(...)` in a quantity names;
    the hash is of the overridden data."""
    set_overrides(source, overrides, DescriptorFile)
    spec = validate(DescriptorFile, source)
    actions = actions if actions is not None else default_action_set()
    for name, d in spec.descriptors.items():
        _check_actions(source, name, d, actions)
    speeds = actions.speed_exprs()
    compiled = {name: _compile(source, name, d, parameters, speeds) for name, d in spec.descriptors.items()}
    digest = sha256_text(json.dumps(source.data, sort_keys=True, separators=(",", ":"), default=str))
    return DescriptorSet(compiled, source.file, digest)


def load_descriptors(path: str | os.PathLike, parameters: dict[str, float],
                     overrides: dict[str, Any] | None = None, actions=None) -> DescriptorSet:
    return compile_descriptors(read_yaml(path), parameters, overrides, actions)


__all__ = ["Descriptor", "DescriptorError", "DescriptorSet", "compile_descriptors", "load_descriptors",
           "split_overrides"]
