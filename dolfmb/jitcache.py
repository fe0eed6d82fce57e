"""A process's memory of the JIT modules it has loaded.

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
"""

from __future__ import annotations

import functools
import inspect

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
