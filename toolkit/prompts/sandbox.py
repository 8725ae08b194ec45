"""The template sandbox: plain data in, bounded work, no file outside the templates folder.

Templates come from files a user may not have written (a dataset's manifest names them), so
rendering one must not run code, read files or exhaust the machine. Four walls:

* **Plain immutable data.** `freeze` turns what a template receives into read-only mappings
  (`MappingProxyType`), tuples, numbers and strings: never a pydantic model, whose methods
  (`parse_raw`, `parse_file`) unpickle and read files. No attribute that holds a callable is
  reachable (`ownship.keys`, `'x'.format` and `intruders.count` are refused as unsafe); the
  only callables are `describe`, macros, `range`, `dict`, `namespace`, `joiner` and
  `loop.cycle`/`loop.changed`.
* **Containment.** `ContainedLoader` serves only regular files whose real path (symlinks
  followed) lies inside the templates folder, at most `MAX_TEMPLATE_BYTES` each and
  `MAX_TEMPLATES_BYTES` together; `../x`,
  absolute names and symlinks out of the folder are refused with the file named.
  `check_includes` reads every `include`/`import`/`extends` before anything renders: names
  must be literal strings and the graph acyclic, so no template includes itself.
* **Bounded values.** Every value a template makes (by an operator, a filter, a call, a
  literal, `~`) holds at most `MAX_VALUE` characters of text (containers measured by the
  size of their text form), integers at most `MAX_INT_BITS` bits; the amplifying operations
  (`*`, `**`, `%`, and the filters `join`, `center`, `indent`, `replace`, `format`) are
  checked *before* they run, so `'x' * 200000000` and `7 ** (10 ** 9)` fail at once.
* **Bounded work.** One render may spend `MAX_WORK` steps: each loop iteration, macro call
  and template render costs the size of its body (nodes plus literal characters), each
  printed value its length; macro, block and recursive-loop calls nest at most `MAX_DEPTH`
  deep; a rendered message is at most `MAX_OUTPUT` characters. `DEADLINE_S` of wall-clock
  time per render is a backstop for steps that are slow without being many.

Every breach raises `RenderLimitError` (a Jinja `TemplateRuntimeError`) from inside the
template, so the renderer reports it with the template file and line.
"""

from __future__ import annotations

import contextvars
import dataclasses
import os
import re
import time
import types
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable

import jinja2
from jinja2 import nodes
from jinja2.filters import FILTERS
from jinja2.runtime import BlockReference, LoopContext, Macro, Namespace
from jinja2.sandbox import ImmutableSandboxedEnvironment, SecurityError, safe_range
from jinja2.utils import Joiner, pass_context
from jinja2.visitor import NodeTransformer
from markupsafe import Markup
from pydantic import BaseModel

from toolkit.spec.source import SpecError

MAX_OUTPUT = 65_536          # characters in one rendered message
MAX_VALUE = 65_536           # characters of text in any value a template makes
MAX_INT_BITS = 4_096         # bits of any integer a template makes
MAX_WORK = 1_000_000         # steps per render (see the module docstring)
MAX_DEPTH = 32               # nested macro / block / recursive-loop calls
MAX_TEMPLATE_BYTES = 65_536  # bytes of one template file (Jinja compiles ~50 KB/s on a busy core)
MAX_TEMPLATES_BYTES = 262_144  # bytes of all the templates one renderer loads
MAX_ROUND_DIGITS = 1_000     # |precision| of the round filter (round(5, -10**9) would hang)
DEADLINE_S = 5.0             # wall-clock seconds per render (backstop)


class RenderLimitError(jinja2.TemplateRuntimeError):
    """A template exceeded one of the sandbox's bounds."""


# -- plain immutable data ---------------------------------------------------------------

_SCALARS = (str, int, float, bool, type(None))


def freeze(value: Any) -> Any:
    """Plain immutable data: mappings -> read-only mappings, sequences -> tuples, pydantic
    models and dataclasses -> their fields; numbers and strings as their exact built-in types
    (a subclass could carry methods). Anything else is refused: a template never receives an
    object it could call."""
    kind = type(value)
    if kind in _SCALARS:
        return value
    if kind is dict or isinstance(value, Mapping):
        return types.MappingProxyType({_key(k): freeze(v) for k, v in value.items()})
    if kind is list or kind is tuple or isinstance(value, (list, tuple)):
        return tuple(freeze(v) for v in value)
    if isinstance(value, BaseModel):
        return freeze(value.model_dump())
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return freeze(dataclasses.asdict(value))
    for plain in (bool, int, float, str):  # a subclass (numpy.float64, an enum): its plain value
        if isinstance(value, plain):
            return plain.__str__(value) if plain is str else plain(value)
    raise TypeError(f"templates receive plain data (mappings, sequences, numbers, strings), "
                    f"not {type(value).__name__}")


def _key(key: Any) -> Any:
    return key if type(key) in _SCALARS else freeze(key)


def _plain_json(value: Any) -> Any:
    """`tojson` of a frozen mapping: the mapping's items (json has no read-only mappings)."""
    if isinstance(value, types.MappingProxyType):
        return dict(value)
    raise TypeError(f"Object of type {type(value).__name__} is not JSON serializable")


# -- the per-render budget --------------------------------------------------------------

class Budget:
    """Steps spent, call nesting and the deadline of one render."""

    __slots__ = ("work", "depth", "deadline")

    def __init__(self) -> None:
        self.work, self.depth, self.deadline = 0, 0, time.monotonic() + DEADLINE_S

    def charge(self, steps: int) -> None:
        self.work += steps
        if self.work > MAX_WORK:
            raise RenderLimitError(f"the template does too much work (over {MAX_WORK:,} steps in one render: "
                                   f"loops, macro calls, includes and printed text)")
        if time.monotonic() > self.deadline:
            raise RenderLimitError(f"rendering took over {DEADLINE_S:g} s")

    @contextmanager
    def nested(self) -> Iterator[None]:
        self.depth += 1
        try:
            if self.depth > MAX_DEPTH:
                raise RenderLimitError(f"macro, block or loop calls nest over {MAX_DEPTH} deep "
                                       f"(a recursion without end?)")
            yield
        finally:
            self.depth -= 1

    def weight(self, value: Any, limit: int = MAX_VALUE) -> int:
        """The size of `value`'s text form, roughly (every reference counted, as `str` would),
        computed only as far as `limit`; each container visited costs a step."""
        total, stack, visited = 0, [value], 0
        while stack and total <= limit:
            v = stack.pop()
            if isinstance(v, str):
                total += len(v) + 2
                continue
            visited += 1
            if isinstance(v, bool) or v is None:
                total += 5
            elif isinstance(v, int):
                total += v.bit_length() // 3 + 2
            elif isinstance(v, float):
                total += 24
            elif isinstance(v, Namespace):  # its attributes live in a private dict (jinja 3.1)
                attrs = object.__getattribute__(v, "__dict__").get("_Namespace__attrs", {})
                total += 2 + 4 * len(attrs)
                if total <= limit:
                    stack.extend(attrs.values())
            elif isinstance(v, Mapping):
                total += 2 + 4 * len(v)
                if total <= limit:
                    stack.extend(v.keys())
                    stack.extend(v.values())
            elif isinstance(v, (list, tuple, set, frozenset)):
                total += 2 + 2 * len(v)
                if total <= limit:
                    stack.extend(v)
            else:  # range, undefined, macro, loop, joiner: short text forms
                total += 16
        self.charge(visited)
        return total

    def bounded(self, value: Any) -> Any:
        """`value`, refused when it is too large to keep (see `MAX_VALUE`, `MAX_INT_BITS`)."""
        kind = type(value)
        if kind is str:
            if len(value) > MAX_VALUE:
                raise RenderLimitError(f"value too large (over {MAX_VALUE:,} characters)")
            return value
        if kind is float or kind is bool or value is None:
            return value
        if isinstance(value, int):
            if value.bit_length() > MAX_INT_BITS:
                raise RenderLimitError(f"integer too large (over {MAX_INT_BITS} bits)")
            return value
        if isinstance(value, str):
            size = len(value)
        elif isinstance(value, (Mapping, list, tuple, set, frozenset, Namespace)):
            size = self.weight(value)
        else:
            return value
        if size > MAX_VALUE:
            raise RenderLimitError(f"value too large (over {MAX_VALUE:,} characters)")
        return value


_ACTIVE: contextvars.ContextVar[Budget] = contextvars.ContextVar("template_budget")


def active() -> Budget:
    try:
        return _ACTIVE.get()
    except LookupError:
        raise RuntimeError("a sandboxed template was rendered outside `render`") from None


def render(template: jinja2.Template, **variables: Any) -> str:
    """Render `template` under a fresh budget; the text, at most `MAX_OUTPUT` characters."""
    token = _ACTIVE.set(Budget())
    try:
        text = template.render(**variables)
        if len(text) > MAX_OUTPUT:
            raise RenderLimitError(f"the rendered message is over {MAX_OUTPUT:,} characters ({len(text):,})")
        return text
    finally:
        _ACTIVE.reset(token)


# -- instrumentation inserted into every template (see _Instrument) -------------------

@pass_context
def _charge(context, steps: int) -> bool:
    active().charge(steps)
    return True


def _printable(value: Any) -> Any:
    """A function's text holds its memory address, which differs between runs: refuse it."""
    if callable(value) and not isinstance(value, jinja2.Undefined):
        raise RenderLimitError(f"a {type(value).__name__} cannot be turned into text (call it?)")
    return value


@pass_context
def _concat(context, *values: Any) -> str:
    """`a ~ b`: the parts' text, refused before it is built when it would be too large."""
    budget = active()
    for v in values:
        budget.bounded(_printable(v))
    return budget.bounded("".join(str(v) for v in values))


@pass_context
def _literal(context, value: Any) -> Any:
    """A list, tuple or dict literal: `[ns.l, ns.l]` in a loop doubles its text each time."""
    return active().bounded(value)


_INSTRUMENTS = {fn: f"sandbox:{fn.__name__.lstrip('_')}" for fn in (_charge, _concat, _literal)}


def _call(fn: Callable, args: list[nodes.Expr], lineno: int) -> nodes.Filter:
    """A call of the instrumentation `fn`, compiled as a filter (a direct call, faster than a
    sandboxed one) under a name no template can spell."""
    call = nodes.Filter(args[0], _INSTRUMENTS[fn], args[1:], [], None, None)
    call.set_lineno(lineno)
    return call


def _cost(body: list[nodes.Node]) -> int:
    """Steps one run of `body` costs: its nodes plus its literal characters."""
    steps = 1
    for stmt in body:
        for n in (stmt, *stmt.find_all(nodes.Node)):
            steps += 1 + (len(n.data) if isinstance(n, nodes.TemplateData) else 0)
    return steps


class _Instrument(NodeTransformer):
    """Rewrites a parsed template so that its work and values are metered: a charge at the start
    of every loop iteration (and loop filter test), macro, call block, block and template body;
    `~` and container literals through bounded functions."""

    def _charged(self, body: list[nodes.Node], lineno: int) -> list[nodes.Node]:
        return [nodes.ExprStmt(_call(_charge, [nodes.Const(_cost(body))], lineno), lineno=lineno), *body]

    def visit_Template(self, node: nodes.Template) -> nodes.Template:
        node = self.generic_visit(node)
        node.body = self._charged(node.body, 1)
        return node

    def visit_For(self, node: nodes.For) -> nodes.For:
        node = self.generic_visit(node)
        node.body = self._charged(node.body, node.lineno)
        if node.test is not None:
            node.test = nodes.And(_call(_charge, [nodes.Const(_cost([node.test]))], node.lineno), node.test,
                                  lineno=node.lineno)
        return node

    def _body_charged(self, node):
        node = self.generic_visit(node)
        node.body = self._charged(node.body, node.lineno)
        return node

    visit_Macro = visit_CallBlock = visit_Block = _body_charged

    def visit_Concat(self, node: nodes.Concat) -> nodes.Filter:
        node = self.generic_visit(node)
        return _call(_concat, list(node.nodes), node.lineno)

    def _bounded_literal(self, node):
        node = self.generic_visit(node)
        if isinstance(node, nodes.Tuple) and node.ctx != "load":  # an assignment or loop target
            return node
        return _call(_literal, [node], node.lineno)

    visit_List = visit_Tuple = visit_Dict = _bounded_literal


# -- filters ----------------------------------------------------------------------------

_PRINTF = re.compile(r"%(?:\([^)]*\))?[-#0 +]*(\*|\d+)?(?:\.(\*|\d+))?")


def _check_printf(fmt: Any) -> None:
    """`'%09999999d' % 1` builds a 10 MB string: refuse widths and precisions over MAX_VALUE."""
    if not isinstance(fmt, str):
        return
    for width, precision in _PRINTF.findall(fmt):
        for n in (width, precision):
            if n == "*":
                raise RenderLimitError("'*' widths are not allowed in % formatting")
            if n and (len(n) > 7 or int(n) > MAX_VALUE):
                raise RenderLimitError(f"format width {n} is over {MAX_VALUE:,}")


def _too_large(size: int, what: str) -> None:
    if size > MAX_VALUE:
        raise RenderLimitError(f"{what} would be over {MAX_VALUE:,} characters")


def _check_join(value, d="", attribute=None):
    _too_large(len(value) * len(str(d)), "the joined text")


def _check_center(value, width=80):
    if isinstance(width, int):
        _too_large(width, "the centred text")


def _check_indent(s, width=4, first=False, blank=False):
    pad = width if isinstance(width, str) else " " * min(int(width), MAX_VALUE + 1)
    _too_large((str(s).count("\n") + 1) * len(pad), "the indented text")


def _check_replace(s, old, new, count=None):
    s, old = str(s), str(old)
    hits = s.count(old) if old else len(s) + 1
    if isinstance(count, int) and count >= 0:
        hits = min(hits, count)
    _too_large(len(s) + hits * len(str(new)), "the replaced text")


def _check_format(value, *args, **kwargs):
    _check_printf(str(value))


def _check_round(value, precision=0, method="common"):
    if isinstance(precision, int) and abs(precision) > MAX_ROUND_DIGITS:
        raise RenderLimitError(f"round precision over {MAX_ROUND_DIGITS}")


# Filters a template may use. Left out: random (not deterministic), batch and slice (fill
# counts), wordwrap, urlize, urlencode, pprint, xmlattr, striptags, filesizeformat, the
# escaping ones (autoescape is off). The value and the result of every filter are bounded;
# the amplifying ones are checked before they run.
_FILTERS: dict[str, Callable | None] = {
    "abs": None, "attr": None, "capitalize": None, "count": None, "d": None, "default": None,
    "dictsort": None, "first": None, "float": None, "groupby": None, "int": None, "items": None,
    "last": None, "length": None, "list": None, "lower": None, "map": None, "max": None,
    "min": None, "reject": None, "rejectattr": None, "reverse": None, "select": None,
    "selectattr": None, "sort": None, "string": None, "sum": None, "title": None, "tojson": None,
    "trim": None, "truncate": None, "unique": None, "upper": None, "wordcount": None,
    "join": _check_join, "center": _check_center, "indent": _check_indent, "replace": _check_replace,
    "format": _check_format, "round": _check_round,
}


_EAGER = frozenset({str, Markup, int, float, bool, type(None), tuple, list, dict, types.MappingProxyType, range})


def _materialised(budget: Budget, value: Any) -> Any:
    """A lazy result (`map`, `select`, `items`) as a tuple, its size checked as it is drawn."""
    if type(value) in _EAGER or not isinstance(value, Iterator):
        return value
    out, size = [], 0
    for item in value:
        budget.charge(1)
        size += budget.weight(item) + 2
        if size > MAX_VALUE:
            raise RenderLimitError(f"value too large (over {MAX_VALUE:,} characters)")
        out.append(item)
    return tuple(out)


_LEAD = {None: lambda context: (), jinja2.utils._PassArg.context: lambda context: (context,),
         jinja2.utils._PassArg.eval_context: lambda context: (context.eval_ctx,),
         jinja2.utils._PassArg.environment: lambda context: (context.environment,)}


def bounded_filter(fn: Callable, precheck: Callable | None = None, of_text: bool = True) -> Callable:
    """`fn` as a filter whose value, arguments and result are bounded (and whose value is no
    function when it may become text, `of_text`). It takes the context (so Jinja never folds
    it at compile time, outside any budget) and passes on what `fn` asks for."""
    lead = _LEAD[jinja2.utils._PassArg.from_obj(fn)]

    @pass_context
    def bounded(context, value, *args, **kwargs):
        budget = active()
        budget.charge(1)
        if type(value) is not str:
            value = _materialised(budget, _printable(value) if of_text else value)
        if precheck is not None:
            precheck(value, *args, **kwargs)
        result = fn(*lead(context), value, *args, **kwargs)
        return budget.bounded(result if type(result) is str else _materialised(budget, result))

    bounded.__name__ = getattr(fn, "__name__", "filter")
    return bounded


# -- the loader -------------------------------------------------------------------------

class ContainedLoader(jinja2.BaseLoader):
    """Serves the regular files whose real path is inside `folder`; errors name the file."""

    def __init__(self, folder: str | os.PathLike):
        self.folder = Path(folder)
        self.real = self.folder.resolve()

    def path(self, name: str) -> Path:
        """The file of template `name`, refused when it is not inside the folder."""
        parts = name.split("/")
        shown = self.folder / name
        if name.startswith("/") or "\\" in name or "\0" in name or any(p in ("", ".", "..") for p in parts):
            raise SpecError(f"template name {name!r} is not a plain path inside the templates folder {self.folder}",
                            shown)
        try:
            real = (self.folder / name).resolve(strict=True)
        except FileNotFoundError:
            raise jinja2.TemplateNotFound(name) from None
        except (OSError, RuntimeError) as exc:  # a symlink loop, a permission error
            raise SpecError(f"cannot read the template: {exc.strerror or exc}", shown) from None
        if not real.is_relative_to(self.real):
            raise SpecError(f"resolves outside the templates folder {self.folder} (to {real})", shown)
        if not real.is_file():
            raise SpecError("not a regular file", shown)
        return real

    def get_source(self, environment, template):
        real, shown = self.path(template), self.folder / template
        with open(real, "rb") as f:
            data = f.read(MAX_TEMPLATE_BYTES + 1)
        if len(data) > MAX_TEMPLATE_BYTES:
            raise SpecError(f"template over {MAX_TEMPLATE_BYTES:,} bytes", shown)
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise SpecError(f"not UTF-8 text (byte {exc.start})", shown) from None
        return text, str(shown), lambda: True

    def files(self) -> list[Path]:
        """Every non-hidden regular file inside the folder (symlinks out of it skipped), sorted."""
        out = []
        for root, dirs, names in os.walk(self.folder):
            dirs[:] = sorted(d for d in dirs if not d.startswith("."))
            for n in names:
                p = Path(root) / n
                if not n.startswith(".") and p.is_file() and p.resolve().is_relative_to(self.real):
                    out.append(p)
        return sorted(out)


# -- the environment --------------------------------------------------------------------

_INTERCEPTED = frozenset({"+", "-", "*", "/", "//", "%", "**"})
_LOOP_METHODS = frozenset({"cycle", "changed"})


def _check_binop(operator: str, left: Any, right: Any, budget: Budget) -> None:
    """Refuse, before computing it, an operation whose result would exceed the bounds."""
    if operator == "**" and isinstance(left, int) and isinstance(right, int) and right > 0 and abs(left) > 1:
        if right > MAX_INT_BITS or left.bit_length() * right > MAX_INT_BITS + right:
            raise RenderLimitError(f"integer too large (over {MAX_INT_BITS} bits)")
    elif operator == "*":
        if isinstance(left, int) and isinstance(right, int):
            if left.bit_length() + right.bit_length() > MAX_INT_BITS + 1:
                raise RenderLimitError(f"integer too large (over {MAX_INT_BITS} bits)")
            return
        seq, n = (left, right) if isinstance(right, int) else (right, left)
        if isinstance(n, int) and isinstance(seq, (str, list, tuple)) and n > 0:
            size = len(seq) if isinstance(seq, str) else budget.weight(seq)
            if n > MAX_VALUE or size * n > MAX_VALUE:
                raise RenderLimitError(f"value too large (over {MAX_VALUE:,} characters)")
    elif operator == "%" and isinstance(left, str):
        _check_printf(left)


class Sandbox(ImmutableSandboxedEnvironment):
    """Jinja's immutable sandbox with the walls of this module; `callables` are the only
    objects besides macros, blocks and loops that a template may call."""

    intercepted_binops = _INTERCEPTED

    def __init__(self, folder: str | os.PathLike, callables: Mapping[str, Callable], data: Mapping[str, Any]):
        super().__init__(loader=ContainedLoader(folder), undefined=jinja2.StrictUndefined, autoescape=False,
                         trim_blocks=True, lstrip_blocks=True, keep_trailing_newline=False,
                         auto_reload=False,  # read once: an edit mid-build cannot change later samples
                         finalize=self._finalize)
        self.globals = {"range": safe_range, "dict": dict, "namespace": Namespace, "joiner": Joiner,
                        **callables, **{k: freeze(v) for k, v in data.items()}}
        self.filters = {name: bounded_filter(FILTERS[name], check, of_text=name != "attr")
                        for name, check in _FILTERS.items()}
        self.filters.update({name: fn for fn, name in _INSTRUMENTS.items()})
        self.policies["json.dumps_kwargs"] = {"sort_keys": True, "default": _plain_json}
        self._callables = (safe_range, dict, Namespace, Joiner, *callables.values())

    def _parse(self, source, name, filename):
        tree = _Instrument().visit(super()._parse(source, name, filename))
        tree.set_environment(self)
        return tree

    @staticmethod
    @pass_context
    def _finalize(context, value: Any) -> str:
        """Every printed value: bounded, its length charged."""
        budget = active()
        text = budget.bounded(value) if type(value) is str else str(budget.bounded(_printable(value)))
        budget.charge(len(text))
        return text

    def is_safe_attribute(self, obj: Any, attr: str, value: Any) -> bool:
        """No attribute that holds a callable, except an imported template's macros and
        `loop.cycle`/`loop.changed`."""
        if callable(value) and not (isinstance(value, Macro) or (isinstance(obj, LoopContext) and attr in _LOOP_METHODS)):
            return False
        return super().is_safe_attribute(obj, attr, value)

    def getattr(self, obj: Any, attribute: str) -> Any:
        """A field of plain data first (`ownship.speed_mps`, even for a field named like a
        mapping method), then a safe attribute, else undefined."""
        if type(obj) is types.MappingProxyType and attribute in obj:
            return obj[attribute]
        try:
            value = getattr(obj, attribute)
        except AttributeError:
            return self._item(obj, attribute)
        if self.is_safe_attribute(obj, attribute, value):
            return value
        return self.unsafe_undefined(obj, attribute)

    def getitem(self, obj: Any, argument: Any) -> Any:
        item = self._item(obj, argument)
        if isinstance(item, jinja2.Undefined) and isinstance(argument, str) and not isinstance(obj, type):
            return self.getattr(obj, argument)
        return item

    def _item(self, obj: Any, key: Any) -> Any:
        """`obj[key]`, or undefined; never a class's `__class_getitem__` (`dict['x']` is a type)."""
        if not isinstance(obj, type):
            try:
                return obj[key]
            except (TypeError, LookupError):
                pass
        return self.undefined(obj=obj, name=key)

    def call_binop(self, context, operator: str, left: Any, right: Any) -> Any:
        budget = active()
        budget.charge(1)
        _check_binop(operator, left, right, budget)
        return budget.bounded(self.binop_table[operator](left, right))

    def call(__self, __context, __obj, *args, **kwargs):  # noqa: N805 (jinja's signature)
        budget = active()
        budget.charge(1)
        if isinstance(__obj, jinja2.Undefined):
            return __context.call(__obj, *args, **kwargs)  # raises the undefined error
        if isinstance(__obj, (Macro, BlockReference, LoopContext)):
            with budget.nested():
                return budget.bounded(__context.call(__obj, *args, **kwargs))
        allowed = (any(__obj is c for c in __self._callables) or isinstance(__obj, Joiner)
                   or (isinstance(__obj, types.MethodType) and isinstance(__obj.__self__, LoopContext)
                       and __obj.__name__ in _LOOP_METHODS))
        if not allowed:
            raise SecurityError(f"{type(__obj).__name__} object is not callable in a template")
        return budget.bounded(__context.call(__obj, *args, **kwargs))


# -- the include graph ------------------------------------------------------------------

_REFERENCES = (nodes.Include, nodes.Import, nodes.FromImport, nodes.Extends)


def check_includes(env: Sandbox, names: tuple[str, ...], parse: Callable[[str], nodes.Template]) -> None:
    """Every template reachable from `names` by include, import or extends: literal names, inside
    the folder, no cycle. `parse(name)` parses one (its errors name the file)."""
    loader: ContainedLoader = env.loader
    done: set[str] = set()
    total = 0

    def visit(name: str, path: tuple[str, ...]) -> None:
        nonlocal total
        if name in done:
            return
        total += loader.path(name).stat().st_size
        if total > MAX_TEMPLATES_BYTES:
            raise SpecError(f"the templates reachable from {', '.join(names)} are over {MAX_TEMPLATES_BYTES:,} "
                            f"bytes together", loader.folder / name)
        for ref in parse(name).find_all(_REFERENCES):
            where = loader.folder / name
            target = ref.template
            if not (isinstance(target, nodes.Const) and isinstance(target.value, str)):
                raise SpecError("include, import and extends take a literal template name (so that the "
                                "templates can be checked before rendering)", where, ref.lineno)
            try:
                loader.path(target.value)
            except jinja2.TemplateNotFound:
                if getattr(ref, "ignore_missing", False):
                    continue
                raise SpecError(f"template {target.value!r} not found", where, ref.lineno) from None
            except SpecError as exc:
                raise SpecError(f"{target.value!r}: {exc.message}", where, ref.lineno) from None
            if target.value in path:
                cycle = " -> ".join((*path[path.index(target.value):], target.value))
                raise SpecError(f"templates include themselves ({cycle})", where, ref.lineno)
            visit(target.value, (*path, target.value))
        done.add(name)

    for name in names:
        visit(name, (name,))


__all__ = ["ContainedLoader", "MAX_DEPTH", "MAX_INT_BITS", "MAX_OUTPUT", "MAX_VALUE", "MAX_WORK", "RenderLimitError",
           "Sandbox", "bounded_filter", "check_includes", "freeze", "render"]
