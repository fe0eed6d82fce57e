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
signature, and the names of the objects asked for); a module that is not loaded yet goes through
FFCx as before, and so does everything when FFCx's lookup is not the one this was written for
(``ffcx.codegeneration.jit.get_cached_module(module_name, object_names, cache_dir, timeout)``,
as in FFCx 0.11, DOLFINx 0.11's). The forms are compiled and identified exactly as before: only the repeated
finding and loading is skipped.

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
"""

from __future__ import annotations

import functools
import inspect
import os
import tempfile
from pathlib import Path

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
            found = lookup(module_name, object_names, cache_dir, timeout)
            if found[0] is None:  # not compiled yet: FFCx compiles it (and loads it itself)
                return found
            loaded[key] = found
        return found

    get_cached_module._dolfmb_memory = loaded
    ffcx_jit.get_cached_module = get_cached_module
    return True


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
    directory = _vanishing_directory()
    try:
        directory.mkdir(parents=True, exist_ok=True)
        handle, temporary = tempfile.mkstemp(dir=directory, prefix=".tmp-")
    except OSError:  # a read-only cache: the answer is kept for this process only
        return
    try:
        with os.fdopen(handle, "w") as file:
            file.write("vanishes" if vanishes else "nonvanishing")
        os.replace(temporary, directory / signature)  # whole or not at all, for a process reading it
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
