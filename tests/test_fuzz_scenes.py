"""Issue 9, item 4: a fuzz test of scene loading through the command line.

The generator
-------------
Four seed scenes are read at test time: the three demo scenes
(``demos/two_link_arm.toml``, ``demos/spinup.toml``,
``demos/controlled_slew.toml``) and the README's "Full example" (the first
```` ```toml ```` block after the "### Full example" heading of README.md).
From them :func:`generate_cases` builds a fixed list of broken scenes with a
``random.Random(SEED)`` (``SEED = 20240909``), so the list - and the test ids
``fuzz-NNN`` - are the same on every run and every machine. Each case is a
mutation of one seed scene, written out as TOML text by the small serialiser
:func:`dumps` (every top-level value inline, so any value can go anywhere) or,
for malformed TOML, as raw text/bytes:

* a deleted key (any key at any depth, chosen at random);
* a value of the wrong type: string for number, table for list, list for
  table, bool for number;
* non-finite (``nan``, ``inf``, ``-inf`` written as TOML literals), huge
  (``1e308``, ``10**400`` written as an integer literal, 5000-digit integers),
  tiny (``1e-320``), zero and negative values;
* bad attitudes (non-orthogonal, singular, reflected, wrong-shaped matrices)
  and joint axes (zero vector, wrong length, non-finite, wrong count);
* duplicate body names, too many / too few hinges, vectors of the wrong
  length (angles, rates, torques, initial displacements, load components);
* arrays nested 200 (and 5000) deep;
* unicode (and control characters) in names, keys and body references;
* malformed TOML: truncated text, unbalanced brackets, duplicated tables,
  invalid UTF-8, an empty file;
* hostile load expressions: ``__import__('os')``, ``().__class__``, ``1/0``,
  ``x**x**...`` 300 deep, ``exp(1e5)``, very long strings, lambdas, names.

Random "mix" cases then combine 1-3 of these at random until there are at
least :data:`N_CASES` cases in all.

What is asserted
----------------
Every case goes through ``dolfmb info`` in process (``dolfmb.cli.main``),
inside ``except BaseException`` (so nothing escapes unnoticed) and under a
``signal.alarm`` guard against hangs. The outcome must be either accepted
(exit 0, no traceback on stderr) or rejected with exit code 2 and exactly one
stderr line, which starts with ``dolfmb: error:``. Each call must take less
than :data:`INFO_LIMIT` seconds.

A sample of :data:`N_RUNS` accepted dict mutations (chosen with the same
seed), cut to 3 time steps (of the default dt if dt was deleted) and 2 cells
per flexible body, goes through
``dolfmb run -o OUT.npz --no-progress``: exit 0, or exactly one
``dolfmb: error:`` line with exit code 2 or 3.
"""

from __future__ import annotations

import contextlib
import copy
import io
import math
import pathlib
import random
import re
import signal
import time
import tomllib

import pytest

from dolfmb.cli import main
from dolfmb.scene import Solver

ROOT = pathlib.Path(__file__).resolve().parent.parent
SEED = 20240909
N_CASES = 360
N_RUNS = 8
INFO_LIMIT = 5.0  # s per `dolfmb info`
RUN_LIMIT = 120.0  # s per short `dolfmb run` (the first one compiles the forms)
ALARM = 30  # s: the hang guard around one `info` call


# ---------------------------------------------------------------- seed scenes


def _readme_scene() -> str:
    text = (ROOT / "README.md").read_text()
    start = text.index("### Full example")
    match = re.search(r"```toml\n(.*?)```", text[start:], re.DOTALL)
    assert match, "README.md: no ```toml block after '### Full example'"
    return match.group(1)


def seed_scenes() -> dict[str, dict]:
    scenes = {}
    for name in ("two_link_arm", "spinup", "controlled_slew"):
        scenes[name] = tomllib.loads((ROOT / "demos" / f"{name}.toml").read_text())
    scenes["readme"] = tomllib.loads(_readme_scene())
    return scenes


# ---------------------------------------------------------------- TOML writer


class Raw(str):
    """A TOML value written verbatim (e.g. an integer literal of 400 digits)."""


_BARE = re.compile(r"[A-Za-z0-9_-]+")


def _string(s: str) -> str:
    out = []
    for ch in s:
        if ch in '"\\':
            out.append("\\" + ch)
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _key(k: str) -> str:
    return k if _BARE.fullmatch(k) else _string(k)


def _value(v) -> str:
    if isinstance(v, Raw):
        return str(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return _string(v)
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def dumps(d: dict) -> str:
    """TOML text of ``d``: every top-level value inline (``base = {...}``, ``bodies = [{...}]``)."""
    return "".join(f"{_key(k)} = {_value(v)}\n" for k, v in d.items())


def _deep(n: int, leaf=0.0):
    v = [leaf]
    for _ in range(n - 1):
        v = [v]
    return v


def _deep_text(n: int) -> Raw:
    return Raw("[" * n + "0" + "]" * n)


# ---------------------------------------------------------------- mutations


def _paths(d, prefix=()):
    """Every (path) to a value inside ``d`` (tables and lists included)."""
    items = d.items() if isinstance(d, dict) else enumerate(d) if isinstance(d, list) else ()
    for k, v in items:
        yield prefix + (k,)
        yield from _paths(v, prefix + (k,))


def _get(d, path):
    for k in path:
        d = d[k]
    return d


def _set(d, path, value):
    _get(d, path[:-1])[path[-1]] = value


def _delete(d, path):
    parent = _get(d, path[:-1])
    del parent[path[-1]]


def _show(path) -> str:
    out = ""
    for k in path:
        out += f"[{k}]" if isinstance(k, int) else (("." if out else "") + str(k))
    return out


WRONG_VALUES = [
    ("a string", "abc"),
    ("a numeric string", "1.0"),
    ("a table", {"value": 1.0}),
    ("an empty table", {}),
    ("a list", [1.0, 2.0]),
    ("an empty list", []),
    ("true", True),
    ("false", False),
    ("nan", float("nan")),
    ("inf", float("inf")),
    ("-inf", float("-inf")),
    ("1e308", 1e308),
    ("-1e308", -1e308),
    ("10**400 (integer literal)", Raw(str(10**400))),
    ("-10**400 (integer literal)", Raw("-" + str(10**400))),
    ("a 5000-digit integer", Raw("9" * 5000)),
    ("1e-320", 1e-320),
    ("-1e-320", -1e-320),
    ("0", 0),
    ("0.0", 0.0),
    ("-1", -1),
    ("-1.5", -1.5),
    ("2**63", Raw(str(2**63 - 1))),
    ("an array nested 200 deep", _deep_text(200)),
    ("a unicode string", "λ-β😀"),
    ("a date", Raw("1979-05-27T07:32:00Z")),
]

BAD_MATRICES = [
    ("non-orthogonal", [[1, 0, 0], [0, 2, 0], [0, 0, 1]]),
    ("sheared", [[1, 0.5, 0], [0, 1, 0], [0, 0, 1]]),
    ("singular", [[0, 0, 0], [0, 0, 0], [0, 0, 0]]),
    ("reflection", [[-1, 0, 0], [0, 1, 0], [0, 0, 1]]),
    ("2x3", [[1, 0, 0], [0, 1, 0]]),
    ("3x2", [[1, 0], [0, 1], [0, 0]]),
    ("ragged", [[1, 0, 0], [0, 1], [0, 0, 1]]),
    ("flat list", [1, 0, 0, 0, 1, 0, 0, 0, 1]),
    ("nan entry", [[float("nan"), 0, 0], [0, 1, 0], [0, 0, 1]]),
    ("inf entry", [[1, 0, 0], [0, float("inf"), 0], [0, 0, 1]]),
    ("string entries", [["1", "0", "0"], [0, 1, 0], [0, 0, 1]]),
    ("nearly orthogonal", [[1, 1e-3, 0], [0, 1, 0], [0, 0, 1]]),
]

BAD_AXES = [
    ("zero axis", [[0, 0, 0]]),
    ("tiny axis", [[0, 0, 1e-320]]),
    ("length-2 axis", [[0, 1]]),
    ("length-4 axis", [[0, 0, 1, 0]]),
    ("empty axes", []),
    ("axis not nested", [0, 0, 1]),
    ("nan axis", [[0, 0, float("nan")]]),
    ("inf axis", [[0, float("inf"), 1]]),
    ("huge axis", [[1e308, 1e308, 1e308]]),
    ("four axes", [[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]]),
    ("string axis", [["0", "0", "1"]]),
    ("table axis", [{"x": 0, "y": 0, "z": 1}]),
    ("bool axis", [[False, False, True]]),
    ("axis nested 200 deep", [_deep_text(200)]),
]

HOSTILE_EXPRESSIONS = [
    "__import__('os')",
    "__import__('os').system('true')",
    "().__class__",
    "().__class__.__bases__[0].__subclasses__()",
    "1/0",
    "x/0",
    "1/(x-x)",
    "**".join(["x"] * 300),
    "**".join(["2"] * 300),
    "exp(1e5)",
    "exp(exp(exp(x)))",
    "10**10**10",
    "9**9**9**9",
    "log(-1)",
    "log(0)",
    "sqrt(-1)",
    "(" * 300 + "x" + ")" * 300,
    "-" * 5000 + "x",
    "+".join(["x"] * 20000),
    "x" * 100000,
    "1" * 5000,
    "1e999",
    "nan",
    "inf",
    "lambda: 0",
    "t if x else t",
    "x < t",
    "open('/etc/passwd')",
    "eval('1')",
    "sin",
    "sin()",
    "sin(x, t)",
    "x.real",
    "[x]",
    "{x: t}",
    "x; t",
    "x\nimport os",
    "",
    "   ",
    "x +",
    "λ * x",
    "\x00",
    "x" + "\u202e" + "t",
    "sin(" * 150 + "x" + ")" * 150,
    "f'{x}'",
    "b'x'",
    "1j",
    "x @ t",
    "x // t",
    "x % t",
    "True",
    "None",
    "...",
]

UNICODE_NAMES = ["λ", "беам", "梁", "😀", "a\u0301", "\u200b", "a\nb", "a\tb", "\x00", "\u202eevil",
                 "x" * 10000, "", " ", "a" + "\ud7ff", "\"quoted\"", "back\\slash"]


def _flexible_index(scene):
    for i, b in enumerate(scene.get("bodies", [])):
        if b.get("kind") == "flexible":
            return i
    return None


def _joint_paths(scene):
    """Paths of the joints (base, hinges[k]) that have ``axes``."""
    out = []
    if "axes" in scene.get("base", {}):
        out.append(("base",))
    for i, h in enumerate(scene.get("hinges", [])):
        if "axes" in h:
            out.append(("hinges", i))
    return out


def _vector_paths(scene):
    """Paths of list values (not of tables) anywhere in the scene."""
    return [p for p in _paths(scene) if isinstance(_get(scene, p), list)
            and not any(isinstance(x, dict) for x in _get(scene, p))]


def _numeric_paths(scene):
    return [p for p in _paths(scene) if isinstance(_get(scene, p), (int, float))
            and not isinstance(_get(scene, p), bool)]


def targeted(rng: random.Random, name: str, base: dict) -> list[tuple[str, object]]:
    """The systematic mutations of one seed scene: (description, dict or str or bytes)."""
    out: list[tuple[str, object]] = []

    def mutated(desc, fn):
        s = copy.deepcopy(base)
        fn(s)
        out.append((f"{name}: {desc}", s))

    # deleted keys: every top-level key, every key of the base and of a sampled body/hinge/load
    all_paths = [p for p in _paths(base) if isinstance(p[-1], str)]
    for p in [p for p in all_paths if len(p) == 1] + rng.sample([p for p in all_paths if len(p) > 1],
                                                                 min(6, len(all_paths))):
        mutated(f"delete {_show(p)}", lambda s, p=p: _delete(s, p))
    # wrong values at numeric leaves
    numeric = _numeric_paths(base)
    for label, value in WRONG_VALUES:
        p = rng.choice(numeric)
        mutated(f"{_show(p)} = {label}", lambda s, p=p, v=value: _set(s, p, copy.deepcopy(v)))
    # wrong values at a table and at a list
    tables = [p for p in _paths(base) if isinstance(_get(base, p), dict)]
    lists = _vector_paths(base)
    for label, value in [("a list", [1, 2, 3]), ("a string", "table"), ("a number", 1.0), ("true", True)]:
        p = rng.choice(tables)
        mutated(f"table {_show(p)} = {label}", lambda s, p=p, v=value: _set(s, p, copy.deepcopy(v)))
    for label, value in [("a table", {"a": 1}), ("a string", "[0, 0, 1]"), ("a number", 0.0), ("false", False)]:
        p = rng.choice(lists)
        mutated(f"list {_show(p)} = {label}", lambda s, p=p, v=value: _set(s, p, copy.deepcopy(v)))
    for label, value in [("a table", {"kind": "flexible"}), ("a list of lists", [[1]]), ("a string", "bodies")]:
        mutated(f"bodies = {label}", lambda s, v=value: s.__setitem__("bodies", copy.deepcopy(v)))
    mutated("base = a list of tables", lambda s: s.__setitem__("base", [s["base"]]))
    mutated("solver = a list of tables", lambda s: s.__setitem__("solver", [s["solver"]]))
    # bad attitudes
    for label, m in BAD_MATRICES:
        mutated(f"base.attitude {label}", lambda s, m=m: s["base"].__setitem__("attitude", copy.deepcopy(m)))
    for i, b in enumerate(base.get("bodies", [])):
        if b.get("kind") == "rigid":
            for label, m in rng.sample(BAD_MATRICES, 4) + [("negative definite", [[-1, 0, 0], [0, -1, 0],
                                                                                   [0, 0, -1]]),
                                                           ("asymmetric", [[1, 0.5, 0], [0, 1, 0], [0, 0, 1]]),
                                                           ("triangle violated", [[1, 0, 0], [0, 1, 0],
                                                                                  [0, 0, 5]])]:
                mutated(f"bodies[{i}].inertia {label}",
                        lambda s, i=i, m=m: s["bodies"][i].__setitem__("inertia", copy.deepcopy(m)))
    # bad axes
    for jp in _joint_paths(base):
        for label, a in BAD_AXES:
            mutated(f"{_show(jp)}.axes {label}",
                    lambda s, jp=jp, a=a: _get(s, jp).__setitem__("axes", copy.deepcopy(a)))
    if base.get("base", {}).get("kind") == "prescribed":
        for label, a in BAD_AXES:
            v = a[0] if a and isinstance(a[0], list) else a
            mutated(f"base.attitude_axis {label}",
                    lambda s, v=v: s["base"].__setitem__("attitude_axis", copy.deepcopy(v)))
    # duplicate body names
    bodies = base.get("bodies", [])
    if len(bodies) >= 2:
        mutated("duplicate body name (bodies[1] = bodies[0])",
                lambda s: s["bodies"][1].__setitem__("name", s["bodies"][0]["name"]))
    mutated("duplicate body (bodies[0] appended, with a hinge)",
            lambda s: (s["bodies"].append(copy.deepcopy(s["bodies"][0])),
                       s.setdefault("hinges", []).append({"kind": "fixed"})))
    # wrong counts
    mutated("one hinge too many", lambda s: s.setdefault("hinges", []).append({"kind": "fixed"}))
    if base.get("hinges"):
        mutated("one hinge too few", lambda s: s["hinges"].pop())
        mutated("no hinges", lambda s: s.__delitem__("hinges"))
    mutated("no bodies", lambda s: s.__setitem__("bodies", []))
    mutated("last body removed", lambda s: s["bodies"].pop())
    for p in rng.sample(lists, min(4, len(lists))):
        mutated(f"{_show(p)} one entry longer", lambda s, p=p: _get(s, p).append(0.0))
        mutated(f"{_show(p)} one entry shorter", lambda s, p=p: _get(s, p).pop() if _get(s, p) else None)
    fi = _flexible_index(base)
    if fi is not None:
        for n in (0, 4, 6, 10):
            mutated(f"bodies[{fi}].initial_displacement of length {n}",
                    lambda s, n=n: s["bodies"][fi].__setitem__("initial_displacement", [0.01] * n))
    # deep nesting
    p = rng.choice(lists)
    mutated(f"{_show(p)} nested 200 deep", lambda s, p=p: _set(s, p, _deep_text(200)))
    mutated(f"{_show(p)} nested 5000 deep", lambda s, p=p: _set(s, p, _deep_text(5000)))
    mutated("a table nested 200 deep under base", lambda s: s["base"].__setitem__(
        "extra", Raw("{a = " * 200 + "1" + "}" * 200)))
    # unicode in names and keys
    def rename(s, u):  # the loads and sensors that named the body follow it
        old = s["bodies"][0].get("name")
        s["bodies"][0]["name"] = u
        for item in s.get("loads", []) + s.get("sensors", []):
            if item.get("body") == old:
                item["body"] = u

    for u in rng.sample(UNICODE_NAMES, 6):
        mutated(f"bodies[0].name = {u[:20]!r} (references renamed)", lambda s, u=u: rename(s, u))
    mutated("unicode key in bodies[0]", lambda s: s["bodies"][0].__setitem__("длина", 1.0))
    mutated("unicode top-level key", lambda s: s.__setitem__("名前", "x"))
    mutated("control-character key", lambda s: s["solver"].__setitem__("dt\x00", 1.0))
    mutated("unicode name", lambda s: s.__setitem__("name", "λ 😀 \u202e"))
    mutated("unknown body kind", lambda s: s["bodies"][0].__setitem__("kind", "flexibel"))
    mutated("unknown base kind", lambda s: s["base"].__setitem__("kind", "revolüte"))
    # hostile expressions in loads
    if fi is not None:
        bname = base["bodies"][fi].get("name", "")
        for expr in HOSTILE_EXPRESSIONS:
            mutated(f"load force {expr[:40]!r}... ({len(expr)} chars)", lambda s, e=expr: s.setdefault(
                "loads", []).append({"body": bname, "force": [0, e, 0], "torque": [0, 0, 0]}))
        mutated("load on an unknown (unicode) body", lambda s: s.setdefault("loads", []).append(
            {"body": "λ", "force": [0, 1, 0]}))
        mutated("load force of length 2", lambda s: s.setdefault("loads", []).append(
            {"body": bname, "force": [0, 1]}))
        mutated("load force a table", lambda s: s.setdefault("loads", []).append(
            {"body": bname, "force": {"x": 1}}))
    # malformed TOML text
    text = dumps(base)
    for frac in (0.1, 0.37, 0.5, 0.77, 0.99):
        out.append((f"{name}: truncated at {frac:.0%}", text[: int(len(text) * frac)]))
    out.append((f"{name}: unbalanced '['", text.replace("[", "[[", 1)))
    out.append((f"{name}: unbalanced ']'", text.replace("]", "", 1)))
    out.append((f"{name}: unbalanced '{{'", text.replace("}", "", 1)))
    out.append((f"{name}: extra ']]]' line", text + "]]]\n"))
    out.append((f"{name}: '[[bodies' header", text + "[[bodies\n"))
    out.append((f"{name}: duplicate table", text + "[solver]\n[solver]\n"))
    out.append((f"{name}: duplicate key", text + "name = 'again'\n"))
    out.append((f"{name}: invalid UTF-8", text.encode() + b"\xff\xfe name = 1\n"))
    out.append((f"{name}: UTF-8 BOM", "\ufeff" + text))
    out.append((f"{name}: NUL byte", text[:20] + "\x00" + text[20:]))
    return out


def _random_mutation(rng: random.Random, s: dict) -> str:
    """Apply one random mutation to ``s`` in place; its description."""
    kind = rng.choice(["delete", "wrong", "wrong", "swap", "scale", "append", "expr"])
    paths = list(_paths(s))
    if not paths:
        return "nothing to mutate"
    p = rng.choice(paths)
    if kind == "delete":
        _delete(s, p)
        return f"delete {_show(p)}"
    if kind == "wrong":
        label, value = rng.choice(WRONG_VALUES)
        _set(s, p, copy.deepcopy(value))
        return f"{_show(p)} = {label}"
    if kind == "swap":
        q = rng.choice(paths)
        try:
            v = copy.deepcopy(_get(s, q))
            _set(s, p, v)
        except (KeyError, IndexError, TypeError):
            return "swap failed"
        return f"{_show(p)} = value of {_show(q)}"
    if kind == "scale":
        numeric = _numeric_paths(s)
        if not numeric:
            return "no numbers"
        p = rng.choice(numeric)
        f = rng.choice([-1, 1e-300, 1e300, 0, 1e10, -1e-10])
        try:
            _set(s, p, _get(s, p) * f)
        except OverflowError:
            _set(s, p, float("inf"))
        return f"{_show(p)} *= {f}"
    if kind == "append":
        lists = _vector_paths(s)
        if not lists:
            return "no lists"
        p = rng.choice(lists)
        _get(s, p).append(rng.choice([0, 1.0, "x", True, [0]]))
        return f"{_show(p)} appended"
    bodies = s.get("bodies")
    name = bodies[0].get("name", "") if isinstance(bodies, list) and bodies and isinstance(bodies[0], dict) else ""
    e = rng.choice(HOSTILE_EXPRESSIONS)
    loads = s.setdefault("loads", [])
    if isinstance(loads, list):
        loads.append({"body": name, "force": [e, 0, 0]})
    return f"load force {e[:30]!r}"


def generate_cases() -> list[tuple[str, object]]:
    rng = random.Random(SEED)
    seeds = seed_scenes()
    cases: list[tuple[str, object]] = []
    for name, base in seeds.items():
        cases.extend(targeted(rng, name, base))
    cases.append(("empty file", ""))
    cases.append(("only a comment", "# nothing\n"))
    cases.append(("a lone '['", "["))
    cases.append(("binary junk", bytes(range(256))))
    names = sorted(seeds)
    i = 0
    while len(cases) < N_CASES:
        name = rng.choice(names)
        s = copy.deepcopy(seeds[name])
        descs = [_random_mutation(rng, s) for _ in range(rng.randint(1, 3))]
        cases.append((f"{name}: mix {i}: " + "; ".join(descs), s))
        i += 1
    return cases


CASES = generate_cases()

# Cases known to expose a fault in dolfmb (index -> reason); marked xfail(strict=True).
KNOWN_FAULTS: dict[int, str] = {}


# ---------------------------------------------------------------- running


class _Hang(BaseException):
    """Raised by the alarm: a BaseException so that no ``except Exception`` in dolfmb swallows it."""


def _alarm(signum, frame):
    raise _Hang()


def _write(path: pathlib.Path, scene) -> None:
    if isinstance(scene, bytes):
        path.write_bytes(scene)
    elif isinstance(scene, str):
        path.write_bytes(scene.encode("utf-8", "surrogatepass"))
    else:
        path.write_bytes(dumps(scene).encode("utf-8", "surrogatepass"))


def _call(argv, capsys, desc, limit, alarm) -> tuple[int, str, str, float]:
    capsys.readouterr()
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(alarm)
    start = time.perf_counter()
    try:
        code = main(argv)
    except _Hang:
        pytest.fail(f"{desc}: hung (more than {alarm} s)")
    except BaseException as exc:  # noqa: BLE001 - nothing may escape main()
        _, err = capsys.readouterr()
        pytest.fail(f"{desc}: {type(exc).__name__} escaped main(): {exc!r:.300}\nstderr: {err[:2000]}")
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    elapsed = time.perf_counter() - start
    out, err = capsys.readouterr()
    assert elapsed < limit, f"{desc}: took {elapsed:.2f} s (limit {limit} s)"
    return code, out, err, elapsed


def _check_outcome(desc, code, err, allowed_error_codes):
    assert "Traceback" not in err, f"{desc}: traceback on stderr:\n{err[:3000]}"
    if code == 0:
        return
    assert code in allowed_error_codes, f"{desc}: exit code {code}, stderr:\n{err[:3000]}"
    lines = err.splitlines()
    assert len(lines) == 1, f"{desc}: {len(lines)} stderr lines (expected 1):\n{err[:3000]}"
    assert lines[0].startswith("dolfmb: error:"), f"{desc}: {lines[0][:500]}"


def _params():
    for i, (desc, _) in enumerate(CASES):
        marks = [pytest.mark.xfail(strict=True, reason=KNOWN_FAULTS[i])] if i in KNOWN_FAULTS else []
        yield pytest.param(i, id=f"fuzz-{i:03d}", marks=marks)


def test_generator_is_big_and_fixed():
    assert len(CASES) >= 300
    assert [d for d, _ in generate_cases()] == [d for d, _ in CASES]  # the seed fixes the list


@pytest.mark.parametrize("index", list(_params()))
def test_info_fuzz(index, tmp_path, capsys):
    desc, scene = CASES[index]
    path = tmp_path / "scene.toml"
    _write(path, scene)
    code, _out, err, _ = _call(["info", str(path)], capsys, desc, INFO_LIMIT, ALARM)
    _check_outcome(desc, code, err, (2,))


def _cut(scene: dict) -> dict:
    """3 time steps and 2 cells per flexible body."""
    s = copy.deepcopy(scene)
    if "solver" not in s:  # deleted: the defaults, but only 3 of their steps
        s["solver"] = {}
    solver = s["solver"]
    if isinstance(solver, dict):
        dt = solver.get("dt", Solver.dt)
        if isinstance(dt, (int, float)) and not isinstance(dt, bool) and math.isfinite(dt) and dt > 0:
            solver["t_end"] = 3 * dt
            solver["output_every"] = 1
    for b in s.get("bodies", []) if isinstance(s.get("bodies"), list) else []:
        if isinstance(b, dict) and b.get("kind") == "flexible":
            b["cells"] = 2
    return s


@pytest.fixture(scope="module")
def run_picks(tmp_path_factory):
    """The first :data:`N_RUNS` dict mutations that ``dolfmb info`` accepts, in an order shuffled by the seed."""
    tmp = tmp_path_factory.mktemp("probe")
    order = [i for i, (_, scene) in enumerate(CASES) if isinstance(scene, dict)]
    random.Random(SEED + 1).shuffle(order)
    picks = []
    for i in order:
        path = tmp / f"case{i}.toml"
        _write(path, CASES[i][1])
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            if main(["info", str(path)]) == 0:
                picks.append(i)
        if len(picks) == N_RUNS:
            break
    assert picks, "no accepted mutation to run"
    return picks


@pytest.mark.parametrize("slot", range(N_RUNS))
def test_run_fuzz(slot, run_picks, tmp_path, capsys):
    if slot >= len(run_picks):
        pytest.skip("fewer accepted mutations than run slots")
    index = run_picks[slot]
    desc, scene = CASES[index]
    desc = f"run of case fuzz-{index:03d} ({desc}), cut to 3 steps"
    path = tmp_path / "scene.toml"
    _write(path, _cut(scene))
    code, _out, err, _elapsed = _call(["run", str(path), "-o", str(tmp_path / "out.npz"), "--no-progress"],
                                    capsys, desc, RUN_LIMIT, int(RUN_LIMIT) + 30)
    warnings_or_error = [line for line in err.splitlines() if not line.startswith("dolfmb: warning:")]
    _check_outcome(desc, code, "\n".join(warnings_or_error) if code == 0 else err, (2, 3))
    if code == 0:
        assert (tmp_path / "out.npz").exists(), desc
