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
import copy
import math
from dataclasses import dataclass, field
from typing import Any

__all__ = ["SceneError", "Expr", "parse_expression", "FUNCTIONS", "NAMES", "MAX_DEPTH", "SAMPLES"]

_NO_VALUE = object()
_SHOW_MAX = 160


def show(value: Any) -> str:
    """One-line, TOML-friendly ``repr`` of a user value (numpy items unwrapped).

    Safe for any value: self-containing lists show as ``[...]``, integers
    beyond 2**64 approximately (``~1e+400``), and long values are cut at 160
    characters.
    """
    text = " ".join(_show(value, set()).split())
    return text if len(text) <= _SHOW_MAX else text[:_SHOW_MAX - 3] + "..."


def _show(value: Any, active: set[int]) -> str:
    if hasattr(value, "tolist") and not isinstance(value, (str, bytes)):
        try:
            value = value.tolist()  # numpy arrays and numpy scalars
        except Exception:
            pass
    if isinstance(value, (list, tuple)):
        if id(value) in active or len(active) >= 8:  # a list holding itself, or deep nesting
            return "[...]"
        active.add(id(value))
        try:
            pieces, size = [], 0
            for item in value:
                if size > _SHOW_MAX:
                    pieces.append("...")
                    break
                pieces.append(_show(item, active))
                size += len(pieces[-1]) + 2
        finally:
            active.discard(id(value))
        return "[" + ", ".join(pieces) + "]"
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 64:
        return big_int(value)  # beyond 1.8e19: approximately
    try:
        return repr(value)
    except Exception:  # e.g. a dict holding an integer of more than 4300 digits, or nested very deep
        return f"<{type(value).__name__}>"


def big_int(value: int) -> str:
    """``~1e+400`` for a huge integer (``repr`` of one over 4300 digits is not even allowed)."""
    k = math.log10(abs(value))
    exponent = int(k)
    mantissa = 10 ** (k - exponent)
    if round(mantissa, 5) >= 10:
        mantissa, exponent = 1.0, exponent + 1
    return f"~{'-' if value < 0 else ''}{mantissa:.6g}e+{exponent}"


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
#: The deepest nesting of operators, signs and calls an expression may have.
MAX_DEPTH = 64
#: Grid (x points, t points, ends included) on which :meth:`Expr.check_finite` samples an expression.
SAMPLES = (33, 65)
_FLOAT_MAX = 1.7976931348623157e308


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

    def shifted(self, offset: float) -> "Expr":
        """The expression with ``x`` replaced by ``x + offset`` (m): the same load on a part of the body
        that starts at ``offset`` (sub-structuring, :mod:`dolfmb.segments`)."""
        if not self.depends_on_x or offset == 0.0:
            return self

        class _Shift(ast.NodeTransformer):
            def visit_Name(self, node):
                if node.id != "x":
                    return node
                return ast.BinOp(left=ast.Name(id="x", ctx=ast.Load()), op=ast.Add(), right=ast.Constant(float(offset)))

        tree = _Shift().visit(copy.deepcopy(self.tree))
        return Expr(text=f"{self.text} at x + {offset:g}", tree=tree, depends_on_t=self.depends_on_t,
                    depends_on_x=True)

    def check_finite(self, path: str, length: float, t_end: float) -> None:
        """Raise :class:`SceneError` at ``path`` unless the value is a finite real number on
        x in [0, length] (m) and t in [0, t_end] (s).

        Sampled with numpy on a grid of ``SAMPLES`` points (x by t, ends
        included); constant parts are computed as the solver computes them
        (Python floats), so ``1/0``, ``0**-1``, ``1e308**2`` fail here too.
        """
        import numpy as np

        nx, nt = SAMPLES
        x = np.linspace(0.0, length, nx)[:, None]
        t = np.linspace(0.0, t_end, nt)[None, :]
        domain = (f"an expression must be a finite real number for x in [0, {length:g}] m and "
                  f"t in [0, {t_end:g}] s (checked on {nx} x {nt} points)")
        try:
            with np.errstate(all="ignore"):
                value = np.asarray(_eval(self.tree, x, t, np))
        except (ArithmeticError, ValueError, TypeError) as exc:
            reason = {ZeroDivisionError: "division by zero", OverflowError: "overflow"}.get(type(exc), str(exc))
            raise SceneError(path, f"cannot be evaluated ({reason}); {domain}", self.text) from None
        if np.iscomplexobj(value) or value.dtype == object:
            raise SceneError(path, f"is not a real number (a negative number to a fractional power?); {domain}",
                             self.text)
        bad = ~np.isfinite(np.broadcast_to(value, (nx, nt)))
        if bad.any():
            i, j = np.argwhere(bad)[0]
            v = float(np.broadcast_to(value, (nx, nt))[i, j])
            at = [f"x = {x[i, 0]:g} m"] * self.depends_on_x + [f"t = {t[0, j]:g} s"] * self.depends_on_t
            where = f" at {', '.join(at)}" if at else ""
            raise SceneError(path, f"evaluates to {v!r}{where}; {domain}", self.text)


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
    except (RecursionError, MemoryError):
        raise SceneError(path, f"expression nested too deeply (at most {MAX_DEPTH} levels)", text) from None
    except ValueError as exc:  # e.g. null bytes in older Pythons
        raise SceneError(path, f"invalid expression ({exc}); {_ALLOWED}", text) from None
    names: set[str] = set()
    _check(tree, text.strip(), path, names)
    return Expr(text, tree, "t" in names, "x" in names)


def _check(node: ast.AST, text: str, path: str, names: set[str], depth: int = 0) -> None:
    def bad(what: str) -> SceneError:
        return SceneError(path, f"{what} not allowed; {_ALLOWED}", text)

    if depth > MAX_DEPTH:
        raise SceneError(path, f"expression nested more than {MAX_DEPTH} levels deep (each operator, sign or "
                         "function call is a level, e.g. a chain a+b+c+... one per +; group terms with "
                         "parentheses)", text)
    depth += 1
    if isinstance(node, ast.Constant):
        if isinstance(node.value, bool) or not isinstance(node.value, (int, float)):
            raise bad(f"constant {node.value!r}")
        segment = ast.get_source_segment(text, node) or show(node.value)
        if len(segment) > 24:
            segment = big_int(node.value) if isinstance(node.value, int) else segment[:21] + "..."
        if not (abs(node.value) <= _FLOAT_MAX):  # inf (1e309), nan, integers beyond the float range
            raise SceneError(path, f"constant {segment} is not a finite number (magnitude at most "
                             f"{_FLOAT_MAX:.4g})", text)
    elif isinstance(node, ast.Name):
        if node.id not in NAMES:
            raise bad(f"name {node.id!r}")
        names.add(node.id)
    elif isinstance(node, ast.BinOp):
        if type(node.op) not in _BINOPS:
            raise bad(f"operator {type(node.op).__name__}")
        _check(node.left, text, path, names, depth)
        _check(node.right, text, path, names, depth)
    elif isinstance(node, ast.UnaryOp):
        if not isinstance(node.op, (ast.USub, ast.UAdd)):
            raise bad(f"operator {type(node.op).__name__}")
        _check(node.operand, text, path, names, depth)
    elif isinstance(node, ast.Call):
        name = node.func.id if isinstance(node.func, ast.Name) else None
        if name not in FUNCTIONS:
            segment = ast.get_source_segment(text, node.func) or type(node.func).__name__
            raise bad(f"call of {segment!r}")
        if node.keywords or len(node.args) != 1:
            raise SceneError(path, f"{name}() takes exactly one argument", text)
        _check(node.args[0], text, path, names, depth)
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
