"""Safe arithmetic expressions in ``x`` (axial coordinate, m) and ``t`` (time, s).

Expressions are parsed with :func:`ast.parse` and checked against a whitelist;
nothing is ever passed to ``eval``/``exec``.  The checked tree is evaluated
by :meth:`Expr.evaluate` with the mathematical functions taken from a
namespace ``lib`` (``numpy``, ``math`` or ``ufl`` all work), so the same
expression can give a float, a numpy array or a UFL expression.

This module also defines :class:`SceneError`, the single error type of the
scene layer (it lives here because this module has no dependencies).
"""

from __future__ import annotations

import ast
import math
from dataclasses import dataclass, field
from typing import Any

__all__ = ["SceneError", "Expr", "parse_expression", "FUNCTIONS", "NAMES"]

_NO_VALUE = object()


def show(value: Any) -> str:
    """One-line, TOML-friendly ``repr`` of a user value (numpy items unwrapped)."""
    if hasattr(value, "tolist") and not isinstance(value, (str, bytes)):
        value = value.tolist()  # numpy arrays and numpy scalars
    if isinstance(value, (list, tuple)):
        text = "[" + ", ".join(show(v) for v in value) + "]"
    else:
        text = repr(value)
    text = " ".join(text.split())
    return text if len(text) <= 160 else text[:157] + "..."


def join_path(prefix: str, path: str) -> str:
    """Join field paths: ``join_path('bodies[1]', 'length') == 'bodies[1].length'``."""
    if not prefix:
        return path
    if not path:
        return prefix
    return prefix + path if path.startswith("[") else f"{prefix}.{path}"


class SceneError(ValueError):
    """Invalid scene input.

    The message is one line, ``"<path> = <value>: <what is allowed>"`` (or
    ``"<path>: <reason>"`` when there is no value to show).  The parts are
    kept in the attributes ``path``, ``reason`` and ``value``.
    """

    def __init__(self, path: str, reason: str, value: Any = _NO_VALUE):
        self.path, self.reason, self.value = path, reason, value
        head = path or "scene"
        if value is not _NO_VALUE:
            head += f" = {show(value)}"
        super().__init__(" ".join(f"{head}: {reason}".split()))

    def prefixed(self, prefix: str) -> "SceneError":
        """The same error with ``prefix`` put in front of its path."""
        return SceneError(join_path(prefix, self.path), self.reason, self.value)

    def __reduce__(self):
        return (SceneError, (self.path, self.reason, self.value))


#: Whitelisted functions: expression name -> attribute names tried on ``lib``
#: in order (``None`` means the Python builtin ``abs``, which numpy arrays and
#: UFL expressions both support).
FUNCTIONS: dict[str, tuple[str, ...] | None] = {
    "sin": ("sin",),
    "cos": ("cos",),
    "tan": ("tan",),
    "exp": ("exp",),
    "log": ("ln", "log"),  # ufl.ln, numpy.log, math.log
    "sqrt": ("sqrt",),
    "tanh": ("tanh",),
    "abs": None,
}
#: Whitelisted names.
NAMES = ("x", "t", "pi")

_BINOPS = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/", ast.Pow: "**"}
_ALLOWED = (
    "allowed: numbers, x, t, pi, + - * / **, unary -, "
    + " ".join(FUNCTIONS)
)
_MAX_LEN = 1000


@dataclass(frozen=True)
class Expr:
    """A checked expression.  Build it with :func:`parse_expression`.

    ``text`` is the source, ``depends_on_t`` / ``depends_on_x`` tell whether
    ``t`` / ``x`` occur in it.
    """

    text: str
    tree: ast.expr = field(repr=False, compare=False)
    depends_on_t: bool = field(default=False, compare=False)
    depends_on_x: bool = field(default=False, compare=False)

    def evaluate(self, x: Any, t: Any, lib: Any = None) -> Any:
        """Value of the expression for axial coordinate ``x`` (m), time ``t`` (s).

        ``x`` and ``t`` may be floats, numpy arrays or UFL expressions; the
        functions come from ``lib`` (default ``numpy``).  A constant
        expression returns a plain float.
        """
        if lib is None:
            import numpy as lib
        return _eval(self.tree, x, t, lib)


def parse_expression(text: str, path: str = "") -> Expr:
    """Parse and check ``text``; raise :class:`SceneError` at ``path`` if it is not allowed."""
    if not isinstance(text, str):
        raise SceneError(path, "must be an expression string", text)
    if len(text) > _MAX_LEN:
        raise SceneError(path, f"expression longer than {_MAX_LEN} characters", text)
    try:
        tree = ast.parse(text.strip(), mode="eval").body
    except SyntaxError as exc:
        raise SceneError(path, f"invalid expression syntax ({exc.msg}); {_ALLOWED}", text) from None
    names: set[str] = set()
    _check(tree, text.strip(), path, names)
    return Expr(text, tree, "t" in names, "x" in names)


def _check(node: ast.AST, text: str, path: str, names: set[str]) -> None:
    def bad(what: str) -> SceneError:
        return SceneError(path, f"{what} not allowed; {_ALLOWED}", text)

    if isinstance(node, ast.Constant):
        if isinstance(node.value, bool) or not isinstance(node.value, (int, float)):
            raise bad(f"constant {node.value!r}")
    elif isinstance(node, ast.Name):
        if node.id not in NAMES:
            raise bad(f"name {node.id!r}")
        names.add(node.id)
    elif isinstance(node, ast.BinOp):
        if type(node.op) not in _BINOPS:
            raise bad(f"operator {type(node.op).__name__}")
        _check(node.left, text, path, names)
        _check(node.right, text, path, names)
    elif isinstance(node, ast.UnaryOp):
        if not isinstance(node.op, (ast.USub, ast.UAdd)):
            raise bad(f"operator {type(node.op).__name__}")
        _check(node.operand, text, path, names)
    elif isinstance(node, ast.Call):
        name = node.func.id if isinstance(node.func, ast.Name) else None
        if name not in FUNCTIONS:
            segment = ast.get_source_segment(text, node.func) or type(node.func).__name__
            raise bad(f"call of {segment!r}")
        if node.keywords or len(node.args) != 1:
            raise SceneError(path, f"{name}() takes exactly one argument", text)
        _check(node.args[0], text, path, names)
    else:
        segment = ast.get_source_segment(text, node) or ""
        raise bad(f"{type(node).__name__} {segment!r}".strip())


def _eval(node: ast.expr, x: Any, t: Any, lib: Any) -> Any:
    if isinstance(node, ast.Constant):
        return float(node.value)
    if isinstance(node, ast.Name):
        return {"x": x, "t": t, "pi": math.pi}[node.id]
    if isinstance(node, ast.UnaryOp):
        value = _eval(node.operand, x, t, lib)
        return -value if isinstance(node.op, ast.USub) else value
    if isinstance(node, ast.BinOp):
        a, b = _eval(node.left, x, t, lib), _eval(node.right, x, t, lib)
        op = type(node.op)
        if op is ast.Add:
            return a + b
        if op is ast.Sub:
            return a - b
        if op is ast.Mult:
            return a * b
        if op is ast.Div:
            return a / b
        return a**b
    if isinstance(node, ast.Call):
        return _function(node.func.id, lib)(_eval(node.args[0], x, t, lib))
    raise TypeError(f"unchecked node {type(node).__name__}")  # unreachable


def _function(name: str, lib: Any):
    attrs = FUNCTIONS[name]
    if attrs is None:
        return abs
    for attr in attrs:
        fn = getattr(lib, attr, None)
        if fn is not None:
            return fn
    raise AttributeError(f"{getattr(lib, '__name__', lib)!s} has no {' or '.join(attrs)}")
