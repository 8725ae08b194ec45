"""The condition language of rule specs: a typed, whitelisted subset of Python expressions.

A condition is parsed with `ast` and checked against what the spec declares (parameters,
features, observation fields, a few builtins); anything else is rejected at load time with
the offending text. toolkit.rules.codegen compiles the checked tree.
"""

from __future__ import annotations

import ast
import copy
import difflib
import math
import re
from dataclasses import dataclass, field
from typing import Literal, get_args, get_origin

from toolkit.spec.observation import INTRUDER_FIELDS, OWNSHIP_FIELDS, STRING_DOMAINS, Intruder, Ownship

NUM, BOOL, STR, INTRUDER, INTRUDERS = "number", "bool", "string", "intruder", "intruders"
MAX_INTRUDERS = 2

# Bounds on one expression (a condition or a feature), checked before anything walks it:
MAX_TEXT = 20_000   # characters
MAX_NODES = 2_000   # syntax-tree nodes: a 50,000-term `and` chain is refused here
MAX_DEPTH = 40      # nesting levels; a chain `a + b - c ...` or `a and b and c ...` is one level
MAX_LITERAL = 2 ** 53  # |number literal|: every integer up to it is exact in a double


def _field_types(model) -> dict[str, str]:
    out = {}
    for name, info in model.model_fields.items():
        ann = info.annotation
        if ann is bool:
            out[name] = BOOL
        elif get_origin(ann) is Literal or ann is str or str in get_args(ann):   # Optional[str]: last_action
            out[name] = STR
        else:  # float, int, Optional[float]
            assert any(t in (float, int) for t in (ann, *get_args(ann))), (name, ann)
            out[name] = NUM
    return out


OWNSHIP_TYPES = _field_types(Ownship)
INTRUDER_TYPES = _field_types(Intruder)
assert set(OWNSHIP_TYPES) == set(OWNSHIP_FIELDS) and set(INTRUDER_TYPES) == set(INTRUDER_FIELDS)

BUILTINS = {
    "any": "any(<condition> for i in intruders): some present intruder satisfies it",
    "all": "all(<condition> for i in intruders): every present intruder satisfies it (true if none)",
    "len": "len(intruders): how many intruders are present (0, 1 or 2)",
    "min": "min(a, b, ...)", "max": "max(a, b, ...)", "abs": "abs(x)",
    "known": "known(x): x is not missing (an absent intruder, a null time to collision)",
    "coin": "coin(id_a, id_b): a seeded fair coin on the unordered pair; coin(a, b) == not coin(b, a)",
    "next_speed": "next_speed('<action>') or, in overrides, next_speed(action): the target speed the action "
                  "asks for (before the simulator clips it to the speed range)",
}
CMP = {ast.Lt: "<", ast.LtE: "<=", ast.Gt: ">", ast.GtE: ">=", ast.Eq: "==", ast.NotEq: "!="}
ARITH = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/"}


class ExprError(ValueError):
    """A condition problem; `text` is the offending fragment."""

    def __init__(self, message: str, text: str = ""):
        self.text = text
        shown = text if len(text) <= 120 else text[:117] + "..."
        super().__init__(f"{message}: {shown!r}" if text else message)


@dataclass
class Scope:
    """What a condition may name: parameters (numbers), features (typed), and `action` in
    overrides; `domains`: the values a string name or field may take (`action` and
    `last_action`: the spec's actions); `actions`: the spec's actions in order, each with the
    condition-language text of the speed it leads to (what `next_speed(...)` expands to;
    toolkit.spec.actions)."""

    parameters: dict[str, float]
    features: dict[str, str] = field(default_factory=dict)
    extra: dict[str, str] = field(default_factory=dict)
    domains: dict[str, tuple[str, ...]] = field(default_factory=dict)
    actions: dict[str, str] = field(default_factory=dict)


@dataclass
class Expr:
    """A checked condition or feature expression."""

    text: str
    tree: ast.expr
    type: str
    names: set[str]


def parse(text: str, scope: Scope, want: str | None = None) -> Expr:
    text = re.sub(r"\s*\n\s*", " ", str(text)).strip()  # YAML folded blocks keep newlines
    if len(text) > MAX_TEXT:
        raise ExprError(f"expression too long ({len(text):,} characters; at most {MAX_TEXT:,})")
    try:
        tree = ast.parse(text, mode="eval").body
    except SyntaxError as exc:
        raise ExprError(f"syntax error ({exc.msg})", text[:200]) from None
    except (RecursionError, MemoryError, ValueError) as exc:  # the parser's own limits
        raise ExprError(f"expression too deeply nested or too large ({type(exc).__name__})", text[:200]) from None
    _check_size(tree, text)
    try:
        tree = _NextSpeed(scope, text).expand(tree)
        checker = _Checker(scope, text)
        typ = checker.type_of(tree, {})
    except RecursionError:   # a long flat chain (1+1+...+1) nests as deep as it is long
        raise ExprError("expression too deeply nested", text[:200]) from None
    if want and typ != want:
        raise ExprError(f"expected a {want} expression, got a {typ}", text)
    return Expr(text, tree, typ, checker.names)


def arith_chain(node: ast.BinOp) -> tuple[ast.AST, list[tuple[ast.operator, ast.AST]]]:
    """The left spine of `a + b - c * d ...` as (a, [(op, operand), ...]), in evaluation order,
    without recursion: a 300-term sum is one chain, not 300 nested levels. Everything that
    walks a checked tree walks arithmetic through this."""
    ops = []
    while isinstance(node, ast.BinOp):
        ops.append((node.op, node.right))
        node = node.left
    return node, ops[::-1]


def _check_size(tree: ast.AST, text: str) -> None:
    """MAX_NODES and MAX_DEPTH, counted without recursion (the tree may be anything)."""
    stack, nodes = [(tree, 1)], 0
    while stack:
        node, depth = stack.pop()
        nodes += 1
        if nodes > MAX_NODES:
            raise ExprError(f"expression too large (more than {MAX_NODES:,} syntax nodes)", text[:200])
        if depth > MAX_DEPTH:
            raise ExprError(f"expression nested too deeply (more than {MAX_DEPTH} levels)", segment(text, node)[:200])
        for child in ast.iter_child_nodes(node):
            same_chain = isinstance(node, ast.BinOp) and child is node.left
            stack.append((child, depth if same_chain else depth + 1))


def segment(text: str, node: ast.AST) -> str:
    return ast.get_source_segment(text, node) or ast.unparse(node)


class _NextSpeed(ast.NodeTransformer):
    """Expands `next_speed(...)` before checking, so every backend sees plain conditions.

    `next_speed('<name>')` becomes that action's speed expression. `next_speed(action)` (the
    selected action, in overrides) is lifted to the comparison it sits in: `C[next_speed(action)]`
    becomes `(action == 'a1' and C[speed of a1]) or (action == 'a2' and ...)`, one clause per
    declared action, so the atoms are the same `action == ...` tests and action-free
    comparisons a hand-written override would have."""

    def __init__(self, scope: Scope, text: str):
        self.scope, self.text = scope, text

    def expand(self, tree: ast.expr) -> ast.expr:
        tree = self.visit(tree)
        for node in ast.walk(tree):
            if self._call(node) is not None:
                raise ExprError("next_speed(action) must sit inside a comparison", segment(self.text, node))
        return tree

    def _call(self, node: ast.AST) -> ast.expr | None:
        """The argument of a next_speed call, checked; None if `node` is not one."""
        if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "next_speed"):
            return None
        if len(node.args) != 1 or node.keywords:
            raise ExprError("write next_speed('<action>') or next_speed(action)", segment(self.text, node))
        arg = node.args[0]
        if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
            if arg.value not in self.scope.actions:
                raise ExprError(f"unknown action (the spec declares {', '.join(self.scope.actions)})",
                                segment(self.text, node))
            return arg
        if isinstance(arg, ast.Name) and arg.id == "action" and "action" in self.scope.extra:
            return arg
        raise ExprError("next_speed takes an action name in quotes, or `action` in an override",
                        segment(self.text, node))

    def _speed(self, name: str, call: ast.Call) -> ast.expr:
        """The action's speed expression, without source positions (they would point into the
        wrong text; errors inside it show it unparsed)."""
        tree = ast.parse(self.scope.actions[name], mode="eval").body
        for node in ast.walk(tree):
            if isinstance(node, ast.Name) and node.id not in ("ownship", *self.scope.parameters):
                raise ExprError(f"next_speed({name!r}) needs the rule parameter {node.id!r}", segment(self.text, call))
            for attr in ("lineno", "col_offset", "end_lineno", "end_col_offset"):
                if hasattr(node, attr):
                    delattr(node, attr)
        return tree

    def visit_Call(self, node: ast.Call):
        arg = self._call(node)
        if isinstance(arg, ast.Constant):
            return self._speed(arg.value, node)
        return self.generic_visit(node)

    def visit_Compare(self, node: ast.Compare):
        node = self.generic_visit(node)
        if not any(isinstance(self._call(n), ast.Name) for n in ast.walk(node)):
            return node
        clauses = []
        for name in self.scope.actions:
            test = ast.Compare(left=ast.Name(id="action", ctx=ast.Load()), ops=[ast.Eq()],
                               comparators=[ast.Constant(name)])
            clauses.append(ast.BoolOp(op=ast.And(), values=[test, _Substitute(self, name).visit(copy.deepcopy(node))]))
        lifted = clauses[0] if len(clauses) == 1 else ast.BoolOp(op=ast.Or(), values=clauses)
        return ast.copy_location(lifted, node)


class _Substitute(ast.NodeTransformer):
    def __init__(self, owner: _NextSpeed, name: str):
        self.owner, self.name = owner, name

    def visit_Call(self, node: ast.Call):
        if self.owner._call(node) is not None:
            return self.owner._speed(self.name, node)
        return self.generic_visit(node)


class _Checker:
    def __init__(self, scope: Scope, text: str):
        self.scope, self.text, self.names = scope, text, set()

    def fail(self, message: str, node: ast.AST):
        raise ExprError(message, segment(self.text, node))

    def type_of(self, node: ast.AST, local: dict[str, str]) -> str:
        t = self._type(node, local)
        node._type = t  # type: ignore[attr-defined]
        return t

    def _type(self, node, local):
        if isinstance(node, ast.Constant):
            if isinstance(node.value, bool):
                return BOOL
            if isinstance(node.value, (int, float)):
                if isinstance(node.value, float) and not math.isfinite(node.value):
                    self.fail("a number must be finite", node)
                if abs(node.value) > MAX_LITERAL:
                    self.fail(f"a number must be at most 2^53 = {MAX_LITERAL:,} in magnitude", node)
                return NUM
            if isinstance(node.value, str):
                return STR
            self.fail("only numbers, strings, true and false are allowed as constants", node)
        if isinstance(node, ast.Name):
            n = node.id
            if n in local:
                return local[n]
            if n == "ownship":
                self.fail("use a field of the ownship, e.g. ownship.speed_mps", node)
            if n == "intruders":
                return INTRUDERS
            if n in ("true", "false"):
                return BOOL
            for table, typ in ((self.scope.features, None), (self.scope.extra, None)):
                if n in table:
                    self.names.add(n)
                    return table[n]
            if n in self.scope.parameters:
                self.names.add(n)
                return NUM
            self.fail("undefined name (not a parameter, feature or observation field)", node)
        if isinstance(node, ast.Attribute):
            base = node.value
            if isinstance(base, ast.Name) and base.id == "ownship":
                if node.attr not in OWNSHIP_TYPES:
                    self.fail(f"ownship has no field {node.attr!r}", node)
                return OWNSHIP_TYPES[node.attr]
            if self.type_of(base, local) == INTRUDER:
                if node.attr not in INTRUDER_TYPES:
                    self.fail(f"an intruder has no field {node.attr!r}", node)
                return INTRUDER_TYPES[node.attr]
            self.fail("attributes are allowed only on ownship and intruders", node)
        if isinstance(node, ast.Subscript):
            if not (isinstance(node.value, ast.Name) and node.value.id == "intruders"):
                self.fail("only intruders[0] and intruders[1] can be indexed", node)
            idx = node.slice
            if not (isinstance(idx, ast.Constant) and type(idx.value) is int and 0 <= idx.value < MAX_INTRUDERS):
                self.fail("intruder index must be 0 or 1", node)
            return INTRUDER
        if isinstance(node, ast.BoolOp):
            for v in node.values:
                if self.type_of(v, local) != BOOL:
                    self.fail("and/or need conditions on both sides", v)
            return BOOL
        if isinstance(node, ast.UnaryOp):
            t = self.type_of(node.operand, local)
            if isinstance(node.op, ast.Not):
                if t != BOOL:
                    self.fail("'not' needs a condition", node)
                return BOOL
            if isinstance(node.op, (ast.USub, ast.UAdd)) and t == NUM:
                return NUM
            self.fail("unsupported unary operator", node)
        if isinstance(node, ast.BinOp):
            first, chain = arith_chain(node)
            if self.type_of(first, local) != NUM:
                self.fail("arithmetic needs numbers", node)
            parent = node
            for op, right in reversed(chain):  # the spine's nodes, outermost first
                if type(op) not in ARITH:
                    self.fail("only + - * / are allowed", parent)
                if self.type_of(right, local) != NUM:
                    self.fail("arithmetic needs numbers", parent)
                parent._type = NUM  # type: ignore[attr-defined]
                parent = parent.left
            return NUM
        if isinstance(node, ast.Compare):
            if any(type(op) not in CMP for op in node.ops):
                self.fail("only < <= > >= == != comparisons are allowed", node)
            types = [self.type_of(x, local) for x in (node.left, *node.comparators)]
            if any(t not in (NUM, STR, BOOL) for t in types) or len(set(types)) != 1:
                self.fail("comparison needs two numbers, two strings or two conditions", node)
            if types[0] != NUM and any(type(op) not in (ast.Eq, ast.NotEq) for op in node.ops):
                self.fail("strings and conditions compare only with == and !=", node)
            if types[0] == STR:
                operands = [node.left, *node.comparators]
                for a, b in zip(operands, operands[1:]):
                    self._check_constant(a, b)
                    self._check_constant(b, a)
            return BOOL
        if isinstance(node, ast.IfExp):
            if self.type_of(node.test, local) != BOOL:
                self.fail("'if' needs a condition", node.test)
            a, b = self.type_of(node.body, local), self.type_of(node.orelse, local)
            if a != b or a not in (NUM, BOOL):
                self.fail("both branches of 'x if c else y' must be numbers or both conditions", node)
            return a
        if isinstance(node, ast.Call):
            return self._call(node, local)
        self.fail(f"{type(node).__name__} is not part of the condition language", node)

    def _domain(self, node: ast.AST) -> tuple[str, tuple[str, ...]] | None:
        """(what it is, allowed values) of a string with a finite declared domain."""
        if isinstance(node, ast.Attribute) and node.attr in STRING_DOMAINS:
            return segment(self.text, node), STRING_DOMAINS[node.attr]
        if isinstance(node, ast.Attribute) and node.attr in self.scope.domains:   # last_action
            return segment(self.text, node), self.scope.domains[node.attr]
        if isinstance(node, ast.Name) and node.id in self.scope.domains:
            return node.id, self.scope.domains[node.id]
        return None

    def _check_constant(self, field_node: ast.AST, const: ast.AST) -> None:
        """`config == 'Z'` can never hold: a load error naming the nearest valid value."""
        domain = self._domain(field_node)
        if domain is None or not isinstance(const, ast.Constant) or const.value in domain[1]:
            return
        what, values = domain
        nearest = difflib.get_close_matches(const.value, values, n=1, cutoff=0.0)[0]
        self.fail(f"{const.value!r} is not a value of {what} (one of {', '.join(values)}); "
                  f"did you mean {nearest!r}?", const)

    def _call(self, node: ast.Call, local):
        fn = node.func.id if isinstance(node.func, ast.Name) else None
        if fn not in BUILTINS:
            self.fail(f"unknown function (allowed: {', '.join(BUILTINS)})", node)
        if node.keywords:
            self.fail("keyword arguments are not allowed", node)
        args = node.args
        if fn in ("any", "all"):
            gen = args[0] if len(args) == 1 else None
            if not isinstance(gen, ast.GeneratorExp) or len(gen.generators) != 1:
                self.fail(f"write {fn}(<condition> for i in intruders)", node)
            comp = gen.generators[0]
            if not (isinstance(comp.target, ast.Name) and isinstance(comp.iter, ast.Name)
                    and comp.iter.id == "intruders") or comp.is_async:
                self.fail(f"write {fn}(<condition> for i in intruders)", node)
            if local or comp.target.id in self.scope.parameters or comp.target.id in self.scope.features:
                self.fail("the loop variable must be a fresh name, and loops cannot nest", node)
            inner = {comp.target.id: INTRUDER}
            for cond in comp.ifs:
                if self.type_of(cond, inner) != BOOL:
                    self.fail("the 'if' of a loop needs a condition", cond)
            if self.type_of(gen.elt, inner) != BOOL:
                self.fail(f"{fn}() needs a condition", gen.elt)
            return BOOL
        if fn == "len":
            if len(args) != 1 or self.type_of(args[0], local) != INTRUDERS:
                self.fail("write len(intruders)", node)
            return NUM
        types = [self.type_of(a, local) for a in args]
        if fn == "coin":
            if types != [STR, STR]:
                self.fail("coin takes two ids, e.g. coin(ownship.id, intruders[0].id)", node)
            return BOOL
        if fn in ("abs", "known") and len(args) != 1 or fn in ("min", "max") and len(args) < 2:
            self.fail(f"wrong number of arguments to {fn}()", node)
        if any(t != NUM for t in types):
            self.fail(f"{fn}() takes numbers", node)
        return BOOL if fn == "known" else NUM
