"""What a process, and the disk beside the JIT cache, remember of compiled forms.

Loaded modules
--------------

DOLFINx compiles a form through FFCx, which names the C module by the form's signature and, when
the module is in its disk cache already, loads it again on every ``dolfinx.fem.form`` call: it
makes a new ``importlib`` finder over the cache directory, whose listing is read afresh (one
``os.listdir`` of a directory that holds every module ever compiled: ~6 ms for the ~10^4 files of
a cache that has run the test suite), and executes the extension module again. A run builds ~25
forms, so a second ``simulate`` in one process (a sweep, the tests, a notebook) spent ~0.15 s of
its ~0.5 s build finding modules it had loaded already.

:func:`remember_loaded_modules` wraps FFCx's lookup so that a module found once in this process
is returned from memory (keyed by the cache directory, the module's name, which is its
signature, and the names of the objects asked for), and a module compiled before (FFCx's ready
marker beside it) is loaded from its file by name, without listing the directory (11 ms a module
for the 16k files of this machine's cache, ~0.3 s of a whole-chain run's first build). A module
that is not compiled yet, or under way, goes through FFCx as before, and so does everything when
FFCx's lookup is not the one this was written for (``ffcx.codegeneration.jit.get_cached_module(
module_name, object_names, cache_dir, timeout)``, as in FFCx 0.11, DOLFINx 0.11's). The forms are
compiled and identified exactly as before: only the finding and loading is shorter.

Forms that vanish
-----------------
A Jacobian block of a body's forms may vanish identically (a row that does not depend on a field),
and dolfmb leaves those out. Finding that out means expanding the block's derivatives in UFL, which
cost more than the rest of a warm build (~0.2 s of a body-local run's Jacobian forms, ~1 s of a
whole-chain run's). :func:`nonvanishing` hands FFCx the block with its derivatives unexpanded (FFCx
expands them when it compiles, as for any derivative form) and keeps the answer by the block's UFL
signature, which fixes the form and thus the answer: in this process, and in a directory beside the
JIT cache (``dolfmb-vanishing-<UFL version>`` in DOLFINx's ``cache_dir``, one small file per
signature, written atomically; a directory that cannot be written is only not used), so that the next
process finds it too.

Derivative forms bound again
----------------------------
A run's Jacobian blocks are derivatives of its residual forms. :func:`compiled_derivative` keeps each
block compiled (``dolfinx.fem.compile_form``) by what fixes it: the residual form's signature, the
positions among the residual's coefficients of the variables it is differentiated by, the number of
constants it adds, the kind of derivative (:func:`derivation`: the name of the method that builds it
and a hash of its source) and the JIT options. The next run of the same layout in this process
(another scene's data, another mesh: the forms carry data as coefficients and constants) binds the
compiled block to its own functions and constants by their positions in UFL's count order, which is
the order the signature numbers them in (the C++ form that ``dolfinx.fem.create_form`` makes,
without its walk through the UFL form for that order). It builds no derivative and computes no
signature of one (the loaded arm's nine blocks: 15 ms instead of ~0.1 s).

A new process finds the same in a record in the JIT cache directory (``dolfmb-derivatives-<hash of
the records' code, UFL, FFCx and DOLFINx versions, scalar type>`` in DOLFINx's ``cache_dir``; a
small JSON file per key, whose name also hashes what else names FFCx's modules: its options, the
JIT options, the interpreter's ABI and C flags; written atomically; an unwritable directory is only
not used): the compiled module's and form object's names, the places of the coefficients and
constants, or that the block vanishes. The module is loaded from the JIT cache by its name; a
record that cannot be read or does not fit, or whose module is not there or does not load, is
derived and written again. Under MPI the ranks bind only if every rank has the block (in memory or
on disk), else all compile it (DOLFINx's JIT is collective). That was most of a process's first
build (the golden hub 0.37 -> 0.13 s, the free chain 0.9 -> 0.3 s).

Expressions
-----------
FFCx (0.11) names an expression's module by a signature that numbers the expression's coefficients,
constants and meshes, but not the labels of its variables (``ufl.variable``, as in the section
resultants' ``ufl.diff`` by the strains, or the base speeds of the momenta): their process-wide
counts entered the name. A process's first build finds its modules again (the counts repeat), but a
later one whose variables had other counts than any run before compiled its expressions again
(~0.1-0.3 s each with the C compiler; a whole-chain run has two to four) and left more modules in
the cache (16k files in the one of this machine, which has run the test suite many times). :func:`expression` hands FFCx the expression with its variable derivatives
applied and its variables replaced by what they stand for: the same values, a stable name.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import inspect
import json
import os
import sysconfig
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import ufl
import ufl.algorithms

_PARAMETERS = ["module_name", "object_names", "cache_dir", "timeout"]


def remember_loaded_modules() -> bool:
    """Make FFCx's lookup of cached JIT modules remember what it loaded in this process (once; a
    no-op on an FFCx whose lookup has another signature). True if the memory is in place."""
    try:
        import ffcx.codegeneration.jit as ffcx_jit
    except ImportError:
        return False
    lookup = getattr(ffcx_jit, "get_cached_module", None)
    if lookup is None:
        return False
    if getattr(lookup, "_dolfmb_memory", None) is not None:
        return True
    if list(inspect.signature(lookup).parameters) != _PARAMETERS:
        return False
    loaded: dict[tuple, tuple] = {}

    @functools.wraps(lookup)
    def get_cached_module(module_name, object_names, cache_dir, timeout):
        key = (str(cache_dir), module_name, tuple(object_names))
        found = loaded.get(key)
        if found is None:
            found = _compiled_module(module_name, object_names, Path(cache_dir))
        if found is None:
            found = lookup(module_name, object_names, cache_dir, timeout)
            if found[0] is None:  # not compiled yet: FFCx compiles it (and loads it itself)
                return found
        loaded[key] = found
        return found

    get_cached_module._dolfmb_memory = loaded
    ffcx_jit.get_cached_module = get_cached_module
    return True


def _compiled_module(module_name: str, object_names, cache_dir: Path) -> tuple | None:
    """The objects and the module of a compiled JIT module, loaded from its file in FFCx's cache
    directory, or None unless FFCx has marked it ready there (``<module>.c.cached``, written after the
    compiler has finished) and its extension file is there: FFCx's own lookup then, which waits for a
    compilation under way and compiles what is not there."""
    import importlib.machinery
    import importlib.util

    if not (cache_dir / f"{module_name}.c.cached").exists():
        return None
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:  # in the order FFCx's finder tries them
        path = cache_dir / f"{module_name}{suffix}"
        if path.is_file():
            loader = importlib.machinery.ExtensionFileLoader(module_name, str(path))
            module = importlib.util.module_from_spec(importlib.util.spec_from_file_location(module_name, path,
                                                                                            loader=loader))
            loader.exec_module(module)
            return [getattr(module.lib, name) for name in object_names], module
    return None


#: whether a form with derivatives vanishes identically, by its UFL signature (this process)
_VANISHES: dict[str, bool] = {}
_ANSWERS = {"vanishes": True, "nonvanishing": False}


def _vanishing_directory() -> Path:
    import dolfinx.jit

    return Path(dolfinx.jit.get_options()["cache_dir"]) / f"dolfmb-vanishing-{ufl.__version__}"


def _recorded(signature: str) -> bool | None:
    try:
        return _ANSWERS.get((_vanishing_directory() / signature).read_text())
    except OSError:
        return None


def _record(signature: str, vanishes: bool) -> None:
    _write_record(_vanishing_directory(), signature, "vanishes" if vanishes else "nonvanishing")


def _write_record(directory: Path, name: str, text: str) -> None:
    """``text`` into ``directory / name``, whole or not at all for a process reading it; nothing where
    the directory cannot be written (a read-only cache: the answer is kept for this process only)."""
    try:
        directory.mkdir(parents=True, exist_ok=True)
        handle, temporary = tempfile.mkstemp(dir=directory, prefix=".tmp-")
    except OSError:
        return
    try:
        with os.fdopen(handle, "w") as file:
            file.write(text)
        os.replace(temporary, directory / name)
    except OSError:
        Path(temporary).unlink(missing_ok=True)


def nonvanishing(form: ufl.Form) -> ufl.Form | None:
    """``form``, whose derivatives are left for FFCx to expand when it compiles, or None if it vanishes
    identically; the answer is remembered by the form's signature (see the module docstring)."""
    signature = form.signature()
    vanishes = _VANISHES.get(signature)
    if vanishes is None:
        vanishes = _recorded(signature)
        if vanishes is None:
            vanishes = ufl.algorithms.expand_derivatives(form).empty()
            _record(signature, vanishes)
        _VANISHES[signature] = vanishes
    return None if vanishes else form


@dataclasses.dataclass(frozen=True)
class _Derived:
    """A compiled derivative form, and for each coefficient and constant its kernel takes (in the
    kernel's order) the position of the one it stands for among the residual's coefficients then the
    variables, or among the residual's constants then the extra ones."""

    compiled: object  # dolfinx.fem.CompiledForm
    coefficients: tuple[int, ...]
    constants: tuple[int, ...]


#: compiled derivative forms (None: vanishes identically) by residual signature, kind, variables, options
_DERIVED: dict[tuple, _Derived | None] = {}


@functools.cache
def derivation(method: Callable, label: str = "", helpers: tuple[Callable, ...] = ()) -> tuple[str, str | None]:
    """The kind of a derivative built by ``method`` (a system's ``jacobian_block``; ``label`` tells
    its kinds apart; ``helpers``: the functions it builds it with) for :func:`compiled_derivative`: its
    name and a hash of its source and theirs, so that a record on disk made by other code is not taken
    for it (None where a source cannot be read: then the derivative is kept in this process only)."""
    try:
        source = hashlib.sha1("".join(inspect.getsource(f) for f in (method, *helpers)).encode()).hexdigest()
    except (OSError, TypeError):
        source = None
    return f"{method.__module__}.{method.__qualname__} {label}".strip(), source


def compiled_derivative(residual: ufl.Form, variables: Sequence[ufl.Coefficient], kind: tuple[str, str | None],
                        derive: Callable[[], ufl.Form], spaces: Sequence, extra_constants: Sequence = (),
                        jit_options: dict | None = None):
    """The ``dolfinx.fem.Form`` of ``derive()``, a derivative of ``residual`` by ``variables`` (coefficients
    of ``residual``, or not in it) built in the way ``kind`` (:func:`derivation`) names, whose constants
    are the residual's and ``extra_constants``; None if it vanishes identically. ``spaces`` are its
    arguments' function spaces (test, trial). ``derive`` is called only when no run of this process,
    and no record in the JIT cache directory, has compiled the same derivative (see the module
    docstring)."""
    import dolfinx.fem
    from mpi4py import MPI

    coefficients, constants = (*residual.coefficients(), *variables), (*residual.constants(), *extra_constants)
    position = {}
    for k, c in enumerate(coefficients):
        position.setdefault(c, k)
    options = tuple(sorted((k, repr(v)) for k, v in (jit_options or {}).items()))
    key = (residual.signature(), kind, tuple(position[v] for v in variables), len(extra_constants), options)
    comm = spaces[0].mesh.comm
    known = key in _DERIVED
    record = _derivative_record(key, jit_options) if not known and kind[1] is not None and _record_code() else None
    if not known:
        found = _recorded_derivative(record, jit_options, len(coefficients), len(constants))
        if found is not _NO_RECORD:
            _DERIVED[key], known = found, True
    # every rank binds, or every rank compiles (DOLFINx's JIT is collective), whatever each has built
    # before (a rank's build on its own communicator) and found on disk
    if comm.size > 1:
        known = comm.allreduce(known, op=MPI.LAND)
    if not known:
        form = nonvanishing(derive())
        derived = None
        if form is not None:
            compiled = dolfinx.fem.compile_form(comm, form, jit_options=jit_options)
            ufcx_form, originals = compiled.ufcx_form, form.coefficients()  # UFL's count order, as FFCx's
            places = {c: k for k, c in enumerate(constants)}
            derived = _Derived(dataclasses.replace(compiled, ufl_form=None),  # not the first build's functions
                               tuple(position[originals[ufcx_form.original_coefficient_positions[i]]]
                                     for i in range(ufcx_form.num_coefficients)),
                               tuple(places[c] for c in form.constants()))
        if record is not None:  # (a rank that had it in memory wrote it when it compiled it)
            _write_record(*record, _describe(derived))
        _DERIVED[key] = derived
    derived = _DERIVED[key]
    return None if derived is None else _bind(derived, residual, spaces, coefficients, constants)


#: "no record to go by" (a record may say that the derivative vanishes: None)
_NO_RECORD = object()


@functools.cache
def _record_code() -> str | None:
    """A hash of the code that writes, reads and binds the derivative records, so that a record of
    other code is not taken; None where that code cannot be read (then there are no records)."""
    try:
        source = "".join(inspect.getsource(f) for f in (compiled_derivative, _describe, _recorded_derivative, _bind,
                                                        _integration_domains))
    except (OSError, TypeError):
        return None
    return hashlib.sha1(source.encode()).hexdigest()[:16]


def _derivative_record(key: tuple, jit_options: dict | None) -> tuple[Path, str]:
    """Where the record of a compiled derivative is: its directory in DOLFINx's JIT cache directory
    (named by a hash of the code of the records, the versions of UFL, FFCx and DOLFINx and the scalar
    type) and its file name (a hash of the key and of what else names FFCx's modules)."""
    import dolfinx
    import dolfinx.jit
    import ffcx

    versions = f"ufl{ufl.__version__}-ffcx{ffcx.__version__}-dolfinx{dolfinx.__version__}-{dolfinx.default_scalar_type.__name__}"
    options = dolfinx.jit.get_options(jit_options)
    directory = Path(options["cache_dir"]) / f"dolfmb-derivatives-{_record_code()}-{versions}"
    # what else names FFCx's modules: its options (with those of its configuration files), the JIT
    # options, the interpreter's ABI and C flags; a record of another set is not taken for this one
    compiler = (sorted((k, repr(v)) for k, v in ffcx.get_options({"scalar_type": dolfinx.default_scalar_type}).items()),
                sorted((k, repr(v)) for k, v in options.items()),
                sysconfig.get_config_var("SOABI"), sysconfig.get_config_var("CFLAGS"))
    return directory, hashlib.sha1(repr((key, compiler)).encode()).hexdigest()


def _describe(derived: _Derived | None) -> str:
    """The record of a compiled derivative: its module and form object, where its coefficients and
    constants sit, its scalar type; or that it vanishes."""
    if derived is None:
        return json.dumps({"vanishes": True})
    compiled = derived.compiled
    lib, ffi = compiled.module.lib, compiled.module.ffi
    address = ffi.addressof(compiled.ufcx_form)
    (name,) = [n for n in dir(lib) if isinstance(getattr(lib, n), ffi.CData)
               and ffi.typeof(getattr(lib, n)) == ffi.typeof(compiled.ufcx_form) and ffi.addressof(getattr(lib, n)) == address]
    return json.dumps({"module": compiled.module.__name__, "form": name, "coefficients": derived.coefficients,
                       "constants": derived.constants, "scalar_type": np.dtype(compiled.dtype).name})


def _recorded_derivative(record: tuple[Path, str] | None, jit_options: dict | None, n_coefficients: int,
                         n_constants: int):
    """The compiled derivative a record describes (None: it vanishes), its module loaded from the JIT
    cache; _NO_RECORD without a record, with one that cannot be read or does not fit (its places
    beyond the ``n_coefficients`` coefficients and ``n_constants`` constants there are, or not one per
    coefficient and constant of the kernel), or whose module is not there or cannot be loaded."""
    import dolfinx.jit
    from dolfinx.fem.forms import CompiledForm

    if record is None:
        return _NO_RECORD
    directory, name = record
    try:
        data = json.loads((directory / name).read_text())
        if data == {"vanishes": True}:
            return None
        module_name, form_name = str(data["module"]), str(data["form"])
        coefficients, constants = tuple(map(int, data["coefficients"])), tuple(map(int, data["constants"]))
        scalar_type = np.dtype(data["scalar_type"]).type
    except (OSError, ValueError, KeyError, TypeError):  # none, cut short
        return _NO_RECORD
    if not all(0 <= k < n for places, n in ((coefficients, n_coefficients), (constants, n_constants)) for k in places):
        return _NO_RECORD
    try:
        found = _compiled_module(module_name, [form_name], Path(dolfinx.jit.get_options(jit_options)["cache_dir"]))
    except (AttributeError, ImportError, OSError):  # no such form in it, a module that does not load
        return _NO_RECORD
    if found is None:
        return _NO_RECORD
    (ufcx_form,), module = found
    if (ufcx_form.num_coefficients, ufcx_form.num_constants) != (len(coefficients), len(constants)):
        return _NO_RECORD
    return _Derived(CompiledForm(None, ufcx_form, module, None, scalar_type), coefficients, constants)


def _bind(derived: _Derived, residual: ufl.Form, spaces: Sequence, coefficients: Sequence, constants: Sequence):
    """The compiled form of ``derived`` over ``spaces`` with these coefficients and constants: what
    ``dolfinx.fem.create_form`` (DOLFINx 0.11) builds, without its walk through the UFL form for the
    coefficients' order, which ``derived`` keeps."""
    import dolfinx.fem
    from dolfinx.fem.forms import form_cpp_creator

    compiled = derived.compiled
    module, ufcx_form = compiled.module, compiled.ufcx_form
    cpp_form = form_cpp_creator(compiled.dtype)(
        module.ffi.cast("uintptr_t", module.ffi.addressof(ufcx_form)), [V._cpp_object for V in spaces],
        {f"w{i}": coefficients[k]._cpp_object for i, k in enumerate(derived.coefficients)},
        {f"c{i}": constants[k]._cpp_object for i, k in enumerate(derived.constants)},
        _integration_domains(residual, ufcx_form), [], residual.ufl_domain().ufl_cargo())
    return dolfinx.fem.Form(cpp_form, ufcx_form, compiled.code, module)


def _integration_domains(residual: ufl.Form, ufcx_form) -> dict:
    """The entities each integral of a compiled derivative of ``residual`` runs over: the residual's
    subdomain data for the integrals' ids, as ``dolfinx.fem.form`` finds them."""
    from dolfinx.fem import IntegralType
    from dolfinx.fem.forms import get_integration_domains

    (data,) = residual.subdomain_data().values()
    offsets = ufcx_form.form_integral_offsets
    domains = {}
    for name, subdomains in data.items():
        kind = IntegralType[name]
        ids = [ufcx_form.form_integral_ids[j] for j in range(offsets[kind.value], offsets[kind.value + 1])]
        domains[kind] = get_integration_domains(kind, subdomains[0], ids)
    return domains


def expression(expr: ufl.core.expr.Expr, points):
    """``dolfinx.fem.Expression(expr, points)`` with ``expr``'s variables resolved, so that its module's
    name does not depend on how many variables the process has made (see the module docstring)."""
    import dolfinx.fem

    return dolfinx.fem.Expression(ufl.algorithms.strip_variables(ufl.algorithms.expand_derivatives(expr)), points)
